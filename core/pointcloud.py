"""The PointCloud type: points in millimetres with optional normals and per-point attributes.

A scanner capture is one PointCloud; the constructor validates shape and finiteness.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.errors import PointCloudError

#: A cloud whose bounding box diagonal is below this (in the unit it claims to be mm) is
#: almost certainly in metres (a finger is ~15-30 mm across).
METRES_SUSPECT_DIAGONAL_MM = 1.0


@dataclass
class PointCloud:
    """Points (N, 3) float64 in millimetres, optional unit normals and per-point attributes.

    Attributes
    ----------
    points : (N, 3) float64, millimetres, all finite.
    normals : (N, 3) float64 or None.
    attributes : mapping name -> array whose first dimension is N (e.g. ``depth`` (N,),
        ``colour`` (N, 3) uint8, ``source`` (N,) int).
    """

    points: np.ndarray
    normals: np.ndarray | None = None
    attributes: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise PointCloudError(f"points must have shape (N, 3), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            bad = int(np.count_nonzero(~np.all(np.isfinite(pts), axis=1)))
            raise PointCloudError(f"{bad} of {len(pts)} points have NaN or infinite coordinates")
        self.points = pts
        if self.normals is not None:
            nrm = np.asarray(self.normals, dtype=np.float64)
            if nrm.shape != pts.shape:
                raise PointCloudError(f"normals shape {nrm.shape} does not match points {pts.shape}")
            self.normals = nrm
        attrs = {}
        for name, values in dict(self.attributes).items():
            arr = np.asarray(values)
            if arr.shape[:1] != (len(pts),):
                raise PointCloudError(
                    f"attribute {name!r} has {arr.shape[:1]} entries for {len(pts)} points")
            attrs[name] = arr
        self.attributes = attrs

    def __len__(self) -> int:
        return len(self.points)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(min corner, max corner) in mm; raises on an empty cloud."""
        self.require_points(1)
        return self.points.min(axis=0), self.points.max(axis=0)

    def require_points(self, minimum: int = 1, what: str = "this step") -> "PointCloud":
        """Raise :class:`PointCloudError` unless the cloud has at least ``minimum`` points."""
        if len(self.points) < minimum:
            raise PointCloudError(f"{what} needs at least {minimum} points, the cloud has {len(self.points)}")
        return self

    def check_millimetres(self) -> "PointCloud":
        """Raise if the cloud's extent says it is in metres rather than millimetres."""
        lo, hi = self.bounds
        diag = float(np.linalg.norm(hi - lo))
        if len(self) > 1 and 0 < diag < METRES_SUSPECT_DIAGONAL_MM:
            raise PointCloudError(
                f"the cloud spans only {diag:.4g} units; a finger spans 15-30 mm, so it is probably "
                "in metres: multiply the coordinates by 1000")
        return self

    def subset(self, index) -> "PointCloud":
        """A new cloud with the points (and normals, attributes) selected by ``index``."""
        return PointCloud(self.points[index],
                          None if self.normals is None else self.normals[index],
                          {k: v[index] for k, v in self.attributes.items()})

    def transformed(self, pose) -> "PointCloud":
        """The cloud moved by a :class:`core.pose.Pose` (normals rotated)."""
        return PointCloud(pose.apply(self.points),
                          None if self.normals is None else pose.apply_to_vectors(self.normals),
                          dict(self.attributes))
