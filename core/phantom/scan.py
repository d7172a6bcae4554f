"""Simulated structured-light partial scans of a phantom finger (left and right side views).

Visible points on a regular grid of the scanner's image plane, noise along the view ray, holes, grazing dropout;
optional harder conditions (:class:`ScanConditions`): larger roll, large holes, more noise, a small non-rigid change.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import InputError
from core.pointcloud import PointCloud
from core.pose import Pose
from core.phantom.surface import FingerSurface

__all__ = ["ScanTruth", "SimulatedScan", "scan_pose", "simulate_scan", "splat_samples", "SplatResult",
           "SCAN_SIDES", "ScanConditions", "DEFAULT_SCAN_CONDITIONS", "HARD_SCAN_CONDITIONS",
           "smooth_displacement"]

#: Scan names and the sign of their roll (left: +roll, the finger's -x side faces the scanner).
SCAN_SIDES = {"scan-left": +1, "scan-right": -1}


@dataclass(frozen=True)
class ScanConditions:
    """Acquisition conditions of one simulated scan (ranges are drawn per scan from its generator).

    The defaults are the normal conditions; they reproduce the scans of earlier versions byte for
    byte (the extra draws of a non-rigid change happen only when it is switched on).

    Attributes
    ----------
    roll_deg : (low, high) magnitude of the roll toward the scan's side, degrees (35-45). Larger
        rolls turn the two side views apart and shrink their overlap.
    noise_mm : (low, high) standard deviation of the noise along the view ray, mm (0.002-0.005).
    holes : (low, high) number of elliptical holes, inclusive (2-5).
    hole_radius_mm : (low, high) major semi-axis of a hole, mm (0.3-1.2).
    deformation_mm : peak magnitude of a smooth non-rigid displacement of the finger in this scan,
        mm (0: the scan is an exact rigid copy of the true surface). See :func:`smooth_displacement`.
    deformation_wavelength_mm : wavelength of that displacement field, mm.
    """

    roll_deg: tuple[float, float] = (35.0, 45.0)
    noise_mm: tuple[float, float] = (0.002, 0.005)
    holes: tuple[int, int] = (2, 5)
    hole_radius_mm: tuple[float, float] = (0.3, 1.2)
    deformation_mm: float = 0.0
    deformation_wavelength_mm: float = 16.0

    def __post_init__(self) -> None:
        for name in ("roll_deg", "noise_mm", "holes", "hole_radius_mm"):
            lo, hi = getattr(self, name)
            if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo <= hi):
                raise InputError(f"ScanConditions.{name} must be a (low, high) range with 0 <= low <= high, "
                                 f"got {getattr(self, name)!r}")
        if not 0 <= self.roll_deg[1] < 90:
            raise InputError(f"ScanConditions.roll_deg must stay below 90 degrees, got {self.roll_deg!r}")
        if not (np.isfinite(self.deformation_mm) and 0 <= self.deformation_mm <= 1.0):
            raise InputError(f"ScanConditions.deformation_mm must be in [0, 1] mm, got {self.deformation_mm!r}")
        if not (np.isfinite(self.deformation_wavelength_mm) and self.deformation_wavelength_mm > 0):
            raise InputError("ScanConditions.deformation_wavelength_mm must be a positive length, "
                             f"got {self.deformation_wavelength_mm!r}")


#: The normal conditions (the generator's default output).
DEFAULT_SCAN_CONDITIONS = ScanConditions()

#: The hard conditions of ``fpstation eval fusion --hard`` (with ``weak_relief``, see docs/phantom.md):
#: both views rolled 54-60 degrees (20-30 % overlap), 3-6 holes of 1.2-2.5 mm; the right scan
#: 5x noisier (0.015-0.025 mm) and moved by a smooth non-rigid displacement of 0.03 mm peak.
HARD_SCAN_CONDITIONS = {
    "scan-left": ScanConditions(roll_deg=(54.0, 60.0), holes=(3, 6), hole_radius_mm=(1.2, 2.5)),
    "scan-right": ScanConditions(roll_deg=(54.0, 60.0), noise_mm=(0.015, 0.025), holes=(3, 6),
                                 hole_radius_mm=(1.2, 2.5), deformation_mm=0.03),
}


@dataclass(frozen=True, eq=False)
class SplatResult:
    """Covered pixels of a z-buffered splat of surface samples (see :func:`splat_samples`).

    Attributes
    ----------
    shape : (H, W) of the grid.
    pixels : (K,) int64 flat indices (row * W + col) of the covered pixels, increasing.
    index : (K,) int64 index of the winning sample per covered pixel.
    u, w : (K,) float64 skin coordinates at the pixel centres, first-order extrapolated from the
        winning samples, mm; ``u - u_sample[index]`` is the step taken.
    depth : (K,) depth of the winning samples (larger = nearer), mm.
    """

    shape: tuple
    pixels: np.ndarray
    index: np.ndarray
    u: np.ndarray
    w: np.ndarray
    depth: np.ndarray

    @property
    def covered(self) -> np.ndarray:
        """(H, W) bool, a sample covers the pixel."""
        out = np.zeros(self.shape[0] * self.shape[1], bool)
        out[self.pixels] = True
        return out.reshape(self.shape)

    def to_image(self, values: np.ndarray, fill=np.nan, dtype=np.float64) -> np.ndarray:
        """Scatter per-covered-pixel ``values`` (K, ...) into an (H, W, ...) array filled with ``fill``."""
        values = np.asarray(values)
        out = np.full((self.shape[0] * self.shape[1],) + values.shape[1:], fill, dtype)
        out[self.pixels] = values
        return out.reshape(tuple(self.shape) + values.shape[1:])

    def lookup(self, col: np.ndarray, row: np.ndarray) -> np.ndarray:
        """Position in :attr:`pixels` of integer pixels (col, row), -1 where not covered or outside."""
        h, wd = self.shape
        col, row = np.asarray(col, np.int64), np.asarray(row, np.int64)
        inb = (col >= 0) & (col < wd) & (row >= 0) & (row < h)
        flat = np.where(inb, row * wd + col, -1)
        pos = np.searchsorted(self.pixels, flat)
        pos = np.clip(pos, 0, max(len(self.pixels) - 1, 0))
        hit = inb & (len(self.pixels) > 0)
        if len(self.pixels):
            hit &= self.pixels[pos] == flat
        return np.where(hit, pos, -1)


def splat_samples(col: np.ndarray, row: np.ndarray, depth: np.ndarray, jac: np.ndarray,
                  u: np.ndarray, w: np.ndarray, shape: tuple[int, int], radius_px: float, *,
                  depth_tol: float, max_step_mm: float) -> SplatResult:
    """Z-buffered splatting of surface samples into an image grid, with affine (u, w) per pixel.

    Every sample covers the pixels whose centres are within ``radius_px`` of its projection. A
    pixel keeps the nearest-to-the-sensor sample; among samples within ``depth_tol`` of each
    other (the same sheet of surface) the one projecting closest to the pixel centre wins. The
    pixel's (u, w) is the sample's plus ``J^-1 (centre - projection)``, ``J = d(col, row)/d(u, w)``
    (the step is clipped to ``max_step_mm``). Works on the samples' bounding box; loops over the
    few splat offsets only.

    Parameters
    ----------
    col, row : (N,) projections of the samples, pixels (pixel centres at integers).
    depth : (N,) depth toward the sensor (larger = nearer), mm.
    jac : (N, 2, 2) ``d(col, row) / d(u, w)`` per sample, pixels per mm.
    u, w : (N,) skin coordinates of the samples, mm.
    shape : (H, W) of the grid.
    radius_px : splat radius, pixels (about 0.8 x the projected sample pitch).
    depth_tol : depth margin that a farther-off sample must beat to take over a pixel, mm.
    max_step_mm : clip of the extrapolation step in (u, w), mm.

    Returns
    -------
    SplatResult
    """
    h, wd = int(shape[0]), int(shape[1])
    k = int(np.ceil(radius_px))
    empty = SplatResult((h, wd), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros(0))
    if len(col) == 0:
        return empty
    ic, ir = np.rint(col).astype(np.int64), np.rint(row).astype(np.int64)
    c0, c1 = max(int(ic.min()) - k, 0), min(int(ic.max()) + k, wd - 1)
    r0, r1 = max(int(ir.min()) - k, 0), min(int(ir.max()) + k, h - 1)
    if c1 < c0 or r1 < r0:
        return empty
    bw, bh = c1 - c0 + 1, r1 - r0 + 1
    order = np.argsort(depth, kind="stable")            # far first: within a pass, nearest writes last
    ic, ir, cs, rs, ds = ic[order] - c0, ir[order] - r0, col[order] - c0, row[order] - r0, depth[order]
    clipped = bool(ic.min() < k or ir.min() < k or ic.max() + k >= bw or ir.max() + k >= bh)
    zbuf = np.full(bh * bw, -np.inf)
    win = np.full(bh * bw, -1, np.int64)
    reach = (radius_px + 0.5) ** 2
    offs = [(dx, dy) for dy in range(-k, k + 1) for dx in range(-k, k + 1) if dx * dx + dy * dy <= reach]
    offs.sort(key=lambda o: o[0] * o[0] + o[1] * o[1])
    r2 = radius_px * radius_px
    fc, fr = (cs - ic).astype(np.float32), (rs - ir).astype(np.float32)   # in [-0.5, 0.5]
    base = ir * bw + ic
    for dx, dy in offs:
        sure = (abs(dx) + 0.5) ** 2 + (abs(dy) + 0.5) ** 2 <= r2          # inside whatever the fraction
        ok = None if sure else (dx - fc) ** 2 + (dy - fr) ** 2 <= r2
        if clipped:
            inb = (ic + dx >= 0) & (ic + dx < bw) & (ir + dy >= 0) & (ir + dy < bh)
            ok = inb if ok is None else ok & inb
        sel = np.arange(len(ic)) if ok is None else np.flatnonzero(ok)
        pix = base[sel] + (dy * bw + dx)
        take = ds[sel] > zbuf[pix] + depth_tol
        sel, pix = sel[take], pix[take]
        zbuf[pix] = ds[sel]
        win[pix] = sel
    bpix = np.flatnonzero(win >= 0)
    loc = win[bpix]
    gidx = order[loc]
    pc, pr = bpix % bw, bpix // bw
    dc = pc - cs[loc]
    dr = pr - rs[loc]
    j = jac[gidx]
    det = j[:, 0, 0] * j[:, 1, 1] - j[:, 0, 1] * j[:, 1, 0]
    det = np.where(np.abs(det) < 1e-9, 1e-9, det)
    du = (j[:, 1, 1] * dc - j[:, 0, 1] * dr) / det
    dw = (-j[:, 1, 0] * dc + j[:, 0, 0] * dr) / det
    step = np.hypot(du, dw)
    scale = np.minimum(1.0, max_step_mm / np.maximum(step, 1e-12))
    pixels = (pr + r0) * wd + (pc + c0)
    return SplatResult((h, wd), pixels, gidx, u[gidx] + du * scale, w[gidx] + dw * scale, depth[gidx])


@dataclass(frozen=True, eq=False)
class ScanTruth:
    """Per-point truth of a simulated scan (kept in memory, not written with the cloud).

    Attributes
    ----------
    u, w : (N,) skin coordinates of each point, mm.
    relief_mm : (N,) true ridge relief at the point, mm.
    points_finger : (N, 3) noise-free positions in the finger frame, mm
        (``pose.apply(points_finger + displacement_mm)`` equals the cloud up to the noise along z).
    displacement_mm : (N, 3) non-rigid displacement of each point in the finger frame, mm, or None
        when the scan is a rigid copy of the true surface (the default conditions).
    """

    u: np.ndarray
    w: np.ndarray
    relief_mm: np.ndarray
    points_finger: np.ndarray
    displacement_mm: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class SimulatedScan:
    """One simulated structured-light partial scan.

    Attributes
    ----------
    name : ``"scan-left"`` or ``"scan-right"``.
    cloud : PointCloud in the scanner frame (mm), points only; the scanner looks along -z.
    pose : true Pose finger -> scanner.
    truth : ScanTruth, aligned with ``cloud.points``.
    spacing_mm : grid pitch in the scanner's image plane, mm.
    noise_mm : standard deviation of the noise along the view ray (z), mm.
    """

    name: str
    cloud: PointCloud
    pose: Pose
    truth: ScanTruth
    spacing_mm: float
    noise_mm: float


def scan_pose(side: int, rng: np.random.Generator, *, roll_deg: tuple[float, float] = (35.0, 45.0)) -> Pose:
    """Random finger -> scanner pose of a side view.

    ``side = +1`` (left view): roll +35..45 deg (``roll_deg``), so the finger's -x side faces the
    scanner; ``side = -1`` (right view): roll -35..45 deg. Plus pitch and yaw within +-6 deg and a
    translation of a few mm about a 100 mm working distance (finger at z ~ -100 mm).
    """
    if side not in (1, -1):
        raise InputError(f"side must be +1 (left) or -1 (right), got {side!r}")
    roll = side * rng.uniform(float(roll_deg[0]), float(roll_deg[1]))
    pitch = rng.uniform(-6.0, 6.0)
    yaw = rng.uniform(-6.0, 6.0)
    t = (rng.uniform(-4.0, 4.0), rng.uniform(-4.0, 4.0), -rng.uniform(95.0, 105.0))
    return Pose.from_euler_deg(roll, pitch, yaw, translation=t)


def _orthographic_jacobian(rot: np.ndarray, t_u: np.ndarray, t_w: np.ndarray, pix_mm: float) -> np.ndarray:
    """(N, 2, 2) d(col, row)/d(u, w) for col = x / pix, row = -y / pix in the sensor frame."""
    gu = t_u @ rot.T
    gw = t_w @ rot.T
    jac = np.empty((len(gu), 2, 2))
    jac[:, 0, 0] = gu[:, 0] / pix_mm
    jac[:, 0, 1] = gw[:, 0] / pix_mm
    jac[:, 1, 0] = -gu[:, 1] / pix_mm
    jac[:, 1, 1] = -gw[:, 1] / pix_mm
    return jac


def simulate_scan(surface: FingerSurface, rng: np.random.Generator, *, name: str = "scan-left",
                  spacing_mm: float = 0.04, noise_mm: float | None = None, pose: Pose | None = None,
                  holes: bool = True, grazing_deg: tuple[float, float] = (70.0, 84.0),
                  conditions: ScanConditions = DEFAULT_SCAN_CONDITIONS) -> SimulatedScan:
    """Simulate one structured-light partial scan of the surface.

    The scanner is orthographic, looking along -z of its frame, with a regular grid of pitch
    ``spacing_mm`` in its image plane (col = x / pitch, row = -y / pitch). Front-facing surface
    samples (pitch 2.5 x the grid) are z-buffered onto the grid (so self-occlusion is right);
    each covered pixel's skin coordinates are refined by one Newton step so that the true
    surface point projects onto the pixel centre. Points whose base normal is between
    ``grazing_deg[0]`` and ``grazing_deg[1]`` from the view axis are dropped with a probability
    rising linearly to 1 (and all beyond); 2-5 elliptical holes of 0.3-1.2 mm are cut; Gaussian
    noise is added along z. ``conditions`` changes these ranges and can move the finger by a
    smooth non-rigid displacement (:func:`smooth_displacement`) before the noise.

    Parameters
    ----------
    surface : FingerSurface.
    rng : numpy Generator (deterministic given its state).
    name : ``"scan-left"`` (roll > 0) or ``"scan-right"`` (roll < 0).
    spacing_mm : grid pitch, mm.
    noise_mm : noise standard deviation along z, mm; default random in ``conditions.noise_mm``
        ([0.002, 0.005]).
    pose : finger -> scanner pose; default :func:`scan_pose` with ``conditions.roll_deg``.
    holes : cut random holes (``conditions.holes`` of ``conditions.hole_radius_mm``).
    grazing_deg : (start, end) of the grazing dropout, degrees from the view axis.
    conditions : ScanConditions (default: the normal ones, :data:`DEFAULT_SCAN_CONDITIONS`).

    Returns
    -------
    SimulatedScan
    """
    if name not in SCAN_SIDES:
        raise InputError(f"scan name must be one of {sorted(SCAN_SIDES)}, got {name!r}")
    if not (np.isfinite(spacing_mm) and 0.005 <= spacing_mm <= 1.0):
        raise InputError(f"spacing_mm must be in [0.005, 1] mm, got {spacing_mm!r}")
    if not isinstance(conditions, ScanConditions):
        raise InputError(f"conditions must be a ScanConditions, got {type(conditions).__name__}")
    side = SCAN_SIDES[name]
    pose = scan_pose(side, rng, roll_deg=conditions.roll_deg) if pose is None else pose
    noise = float(rng.uniform(*conditions.noise_mm)) if noise_mm is None else float(noise_mm)
    rot = pose.rotation
    roll = pose.euler[0]

    coarse = 2.5 * spacing_mm
    smp = surface.sample(coarse, theta_range=(-roll - 1.95, -roll + 1.95))
    p = pose.apply(smp.points)
    n_z = smp.normals @ rot[2]
    front = n_z > 0.0
    p, su, sw = p[front], smp.u[front], smp.w[front]
    jac = _orthographic_jacobian(rot, smp.t_u[front], smp.t_w[front], spacing_mm)
    margin = 3 * spacing_mm
    x0, y0 = p[:, 0].min() - margin, p[:, 1].max() + margin
    wd = int(np.ceil((p[:, 0].max() + margin - x0) / spacing_mm)) + 1
    ht = int(np.ceil((y0 - (p[:, 1].min() - margin)) / spacing_mm)) + 1
    col = (p[:, 0] - x0) / spacing_mm
    row = (y0 - p[:, 1]) / spacing_mm
    spl = splat_samples(col, row, p[:, 2], jac, su, sw, (ht, wd), 2.0,
                        depth_tol=4 * coarse, max_step_mm=1.5 * coarse)
    pix = spl.pixels
    u, w = spl.u, spl.w
    jw = jac[spl.index]
    pc, pr = (pix % wd).astype(float), (pix // wd).astype(float)
    for _ in range(2):   # Newton steps: the true point onto the pixel centre
        ps = pose.apply(surface.point_at(u, w))
        dc = pc - (ps[:, 0] - x0) / spacing_mm
        dr = pr - (y0 - ps[:, 1]) / spacing_mm
        det = jw[:, 0, 0] * jw[:, 1, 1] - jw[:, 0, 1] * jw[:, 1, 0]
        det = np.where(np.abs(det) < 1e-9, 1e-9, det)
        du = (jw[:, 1, 1] * dc - jw[:, 0, 1] * dr) / det
        dw = (-jw[:, 1, 0] * dc + jw[:, 0, 0] * dr) / det
        step = np.hypot(du, dw)
        sc = np.minimum(1.0, coarse / np.maximum(step, 1e-12))
        u, w = u + du * sc, w + dw * sc
    fr = surface.frame(u, w)
    h = surface.relief(u, w)
    pf = fr.points + h[:, None] * fr.normals
    ps = pose.apply(pf)
    resid = np.hypot(pc - (ps[:, 0] - x0) / spacing_mm, pr - (y0 - ps[:, 1]) / spacing_mm)
    cos_view = fr.normals @ rot[2]
    c_hi, c_lo = np.cos(np.radians(grazing_deg[0])), np.cos(np.radians(grazing_deg[1]))
    keep_p = np.clip((cos_view - c_lo) / (c_hi - c_lo), 0.0, 1.0)
    keep = (resid < 0.5) & surface.on_surface(u, w) & (rng.random(len(u)) < keep_p)
    if holes:
        cand = np.flatnonzero(keep)
        n_holes = int(rng.integers(conditions.holes[0], conditions.holes[1] + 1))
        centres = ps[cand[rng.integers(0, len(cand), n_holes)], :2] if len(cand) else np.zeros((0, 2))
        for c in centres:   # a handful of holes
            r_major = rng.uniform(*conditions.hole_radius_mm)
            r_minor = r_major * rng.uniform(0.5, 1.0)
            ang = rng.uniform(0.0, np.pi)
            d = ps[:, :2] - c
            a1 = d[:, 0] * np.cos(ang) + d[:, 1] * np.sin(ang)
            a2 = -d[:, 0] * np.sin(ang) + d[:, 1] * np.cos(ang)
            keep &= (a1 / r_major) ** 2 + (a2 / r_minor) ** 2 > 1.0
    ps, pf, u, w, h = ps[keep], pf[keep], u[keep], w[keep], h[keep]
    noisy = ps.copy()
    noisy[:, 2] += rng.normal(0.0, noise, len(ps))
    displacement = None
    if conditions.deformation_mm > 0:
        displacement = smooth_displacement(pf, rng, conditions.deformation_mm,
                                           conditions.deformation_wavelength_mm)
        noisy += pose.apply_to_vectors(displacement)
    return SimulatedScan(name, PointCloud(noisy), pose, ScanTruth(u, w, h, pf, displacement),
                         float(spacing_mm), noise)


def smooth_displacement(points: np.ndarray, rng: np.random.Generator, peak_mm: float,
                        wavelength_mm: float = 16.0, modes: int = 6) -> np.ndarray:
    """A smooth random displacement field, the soft tissue moving between two captures.

    A sum of ``modes`` plane waves ``a_k sin(2 pi f_k . p + phi_k)`` with random directions f_k
    (|f_k| = 1 / wavelength) and random vector amplitudes a_k, scaled so that the largest
    displacement over ``points`` is ``peak_mm``. Over a finger (15-22 mm) a 16 mm wavelength bends
    the surface by about one wave: no rigid motion can undo it.

    Parameters
    ----------
    points : (N, 3) finger-frame points, mm.
    rng : numpy Generator (4 * modes + ... draws).
    peak_mm : largest displacement magnitude, mm.
    wavelength_mm : wavelength of the plane waves, mm.
    modes : number of plane waves.

    Returns
    -------
    (N, 3) float64 displacement, mm.
    """
    pts = np.asarray(points, float).reshape(-1, 3)
    dirs = rng.normal(size=(modes, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    amps = rng.normal(size=(modes, 3))
    phase = rng.uniform(0.0, 2 * np.pi, modes)
    field = np.sin(pts @ dirs.T * (2 * np.pi / wavelength_mm) + phase) @ amps      # (N, 3)
    peak = float(np.sqrt((field ** 2).sum(axis=1)).max()) if len(pts) else 0.0
    return field * (peak_mm / peak) if peak > 0 else field
