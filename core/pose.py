"""Rigid (optionally scaled) poses of a finger, with the project's one Euler-angle convention.

Convention (also in docs/pose.md). The *finger frame*: +y along the finger's long axis toward
the fingertip, +z out of the finger pad (away from the nail), +x = y x z. The *sensor frame*:
the sensor (scanner, camera, platen) looks along -z, so a finger in the identity pose shows
its pad to the sensor with the tip pointing up the image. A pose maps finger-frame points to
the sensor frame: ``p_sensor = scale * R @ p_finger + t`` with

    R = Rz(yaw) @ Rx(pitch) @ Ry(roll)

- roll: about the finger's long axis (y), applied first; positive roll turns the pad toward +x;
- pitch: about x; positive pitch tilts the tip toward the sensor (+z);
- yaw: about z, in the sensor plane; positive yaw turns the tip toward -x (counter-clockwise as
  the sensor sees it).

Angles are radians inside the code; ``*_deg`` helpers exist for interfaces people read.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.errors import InputError


def rot_x(angle: float) -> np.ndarray:
    """Rotation matrix about +x by ``angle`` radians (right-handed)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    """Rotation matrix about +y by ``angle`` radians (right-handed)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    """Rotation matrix about +z by ``angle`` radians (right-handed)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``R = Rz(yaw) @ Rx(pitch) @ Ry(roll)`` (radians); see the module docstring."""
    return rot_z(yaw) @ rot_x(pitch) @ rot_y(roll)


def euler_from_rotation(rotation: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rotation_from_euler`: ``(roll, pitch, yaw)`` in radians.

    Pitch is returned in [-pi/2, pi/2]; roll and yaw in (-pi, pi]. At pitch = +-pi/2 (the finger
    pointing straight at the sensor) roll and yaw are not separable and roll is set to 0.
    """
    r = np.asarray(rotation, dtype=np.float64)
    pitch = float(np.arcsin(np.clip(r[2, 1], -1.0, 1.0)))
    if abs(r[2, 1]) > 1.0 - 1e-12:
        return 0.0, pitch, float(np.arctan2(r[1, 0], r[0, 0]))
    roll = float(np.arctan2(-r[2, 0], r[2, 2]))
    yaw = float(np.arctan2(-r[0, 1], r[1, 1]))
    return roll, pitch, yaw


@dataclass(frozen=True)
class Pose:
    """A similarity transform finger frame -> sensor frame: ``p' = scale * R @ p + t``.

    Attributes
    ----------
    rotation : (3, 3) float64, proper rotation.
    translation : (3,) float64, millimetres.
    scale : float, 1.0 for rigid poses (scaled orthographic models use another value).
    """

    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    scale: float = 1.0

    def __post_init__(self) -> None:
        rot = np.asarray(self.rotation, dtype=np.float64)
        tr = np.asarray(self.translation, dtype=np.float64).reshape(-1)
        if rot.shape != (3, 3) or tr.shape != (3,):
            raise InputError(f"a pose needs a 3x3 rotation and a 3-vector, got {rot.shape} and {tr.shape}")
        if not (np.all(np.isfinite(rot)) and np.all(np.isfinite(tr)) and np.isfinite(self.scale)):
            raise InputError("a pose has non-finite entries")
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise InputError("a pose rotation must be orthonormal with determinant +1")
        if self.scale <= 0:
            raise InputError(f"a pose scale must be positive, got {self.scale}")
        object.__setattr__(self, "rotation", rot)
        object.__setattr__(self, "translation", tr)
        object.__setattr__(self, "scale", float(self.scale))

    @classmethod
    def from_euler(cls, roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0,
                   translation=(0.0, 0.0, 0.0), scale: float = 1.0) -> "Pose":
        """Pose from finger Euler angles in radians (see module docstring)."""
        return cls(rotation_from_euler(roll, pitch, yaw), np.asarray(translation, float), scale)

    @classmethod
    def from_euler_deg(cls, roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0,
                       translation=(0.0, 0.0, 0.0), scale: float = 1.0) -> "Pose":
        """Pose from finger Euler angles in degrees."""
        return cls.from_euler(np.radians(roll), np.radians(pitch), np.radians(yaw), translation, scale)

    @property
    def euler(self) -> tuple[float, float, float]:
        """``(roll, pitch, yaw)`` in radians."""
        return euler_from_rotation(self.rotation)

    @property
    def euler_deg(self) -> tuple[float, float, float]:
        """``(roll, pitch, yaw)`` in degrees."""
        return tuple(float(np.degrees(a)) for a in self.euler)  # type: ignore[return-value]

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform (N, 3) points from the finger frame to the sensor frame."""
        pts = np.asarray(points, dtype=np.float64)
        return self.scale * pts @ self.rotation.T + self.translation

    def apply_to_vectors(self, vectors: np.ndarray) -> np.ndarray:
        """Rotate (N, 3) direction vectors (normals); no translation or scale."""
        return np.asarray(vectors, dtype=np.float64) @ self.rotation.T

    def inverse(self) -> "Pose":
        rt = self.rotation.T
        return Pose(rt, -(rt @ self.translation) / self.scale, 1.0 / self.scale)

    def __matmul__(self, other: "Pose") -> "Pose":
        """``(a @ b).apply(p) == a.apply(b.apply(p))``."""
        return Pose(self.rotation @ other.rotation,
                    self.scale * self.rotation @ other.translation + self.translation,
                    self.scale * other.scale)

    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous matrix."""
        m = np.eye(4)
        m[:3, :3] = self.scale * self.rotation
        m[:3, 3] = self.translation
        return m

    def to_dict(self) -> dict:
        """JSON-ready form; the Euler angles in degrees are for people, the matrix is the truth."""
        roll, pitch, yaw = self.euler_deg
        return {
            "rotation": self.rotation.tolist(),
            "translation_mm": self.translation.tolist(),
            "scale": self.scale,
            "roll_deg": roll, "pitch_deg": pitch, "yaw_deg": yaw,
        }

    @classmethod
    def from_dict(cls, data: dict) -> "Pose":
        return cls(np.asarray(data["rotation"], float), np.asarray(data["translation_mm"], float),
                   float(data.get("scale", 1.0)))
