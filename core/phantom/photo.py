"""Simulated smartphone photos of a phantom finger: pinhole camera, shaded relief, blur, noise, JPEG.

Per-pixel skin coordinates come from a z-buffered splat of coarse samples; the ridge shading is analytic per pixel.
Optional :class:`PhotoConditions` make the photos as hard as real ones (docs/phantom.md, "Photo conditions").
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from core.errors import InputError
from core.minutia import direction_from_vector
from core.pose import Pose
from core.phantom.scan import splat_samples
from core.phantom.surface import FingerSurface

__all__ = ["SimulatedPhoto", "CV_FROM_SENSOR", "camera_matrix", "photo_pose", "simulate_photo",
           "project", "PHOTO_VIEWS", "PhotoConditions", "HARD_PHOTOS", "HARD_ALL_PHOTOS", "WIDE_LENS_PHOTOS", "APPEARANCE",
           "distort_pixels"]

#: The OpenCV camera frame (x right, y down, looking along +z) from the project's sensor frame
#: (x right, y up, looking along -z): ``p_cv = CV_FROM_SENSOR @ p_sensor``. A proper rotation.
CV_FROM_SENSOR = np.diag([1.0, -1.0, -1.0])
#: Roll ranges (degrees) of the three views; "left" shows the finger's -x side like scan-left.
PHOTO_VIEWS = {"photo-frontal": (-5.0, 5.0), "photo-left": (12.0, 20.0), "photo-right": (-20.0, -12.0)}
_SKIN_TONES = np.array([[224, 176, 152], [205, 145, 115], [176, 118, 86], [132, 88, 62], [96, 64, 46]], float)


@dataclass(frozen=True, eq=False)
class SimulatedPhoto:
    """One simulated phone photo with its truth.

    Attributes
    ----------
    name : ``"photo-frontal"``, ``"photo-left"`` or ``"photo-right"``.
    rgb : (H, W, 3) uint8, the decoded JPEG (what a reader of ``jpeg`` gets).
    jpeg : the JPEG file's bytes.
    K : (3, 3) intrinsics (pixels; principal point at the image centre, pixel centres at integers).
    pose : Pose finger -> camera in the project's sensor frame (camera looking along -z, y up).
    P : (3, 4) ``K @ CV_FROM_SENSOR @ [R | t]``: projects finger-frame points to pixels
        (col, row) with OpenCV conventions; its RQ decomposition gives a positive-diagonal K.
    minutiae_px : (M, 2) float64 (col, row) of the true 3D minutiae projected by P.
    minutiae_visible : (M,) bool: in front of the camera, inside the image, base normal facing
        the camera and not occluded.
    mask : (H, W) bool, pixels showing the modelled finger surface.
    minutiae_direction : (M,) radians, the 3D directions projected into the image
        (core.minutia convention).
    uw : (H, W, 2) float32 skin coordinates (u, w) mm seen at each pixel centre (first order
        from the z-buffered samples), NaN off the finger.
    dist_coeffs : (5,) OpenCV radial-tangential distortion (k1, k2, p1, p2, k3) of the lens; zeros
        for the default pinhole photos. With distortion, ``minutiae_px``, ``mask`` and ``uw`` are
        those of the distorted image, and ``P`` is the pinhole part of the camera (a point
        projects to ``distort_pixels(project(P, X), K, dist_coeffs)``).
    conditions : the :class:`PhotoConditions` used, or None (the default photo).
    """

    name: str
    rgb: np.ndarray
    jpeg: bytes
    K: np.ndarray
    pose: Pose
    P: np.ndarray
    minutiae_px: np.ndarray
    minutiae_visible: np.ndarray
    mask: np.ndarray
    minutiae_direction: np.ndarray
    uw: np.ndarray
    dist_coeffs: np.ndarray = field(default_factory=lambda: np.zeros(5))
    conditions: "PhotoConditions | None" = None


@dataclass(frozen=True)
class PhotoConditions:
    """Imaging conditions that make a simulated photo harder (all off by default).

    Ranges ``(lo, hi)`` are drawn uniformly per photo from a generator derived from the photo's
    own (so the pose, light and skin of a photo stay those of the default photo of the seed,
    except where a condition changes them: ``focal_factor`` moves the camera).

    Attributes
    ----------
    ridge_contrast : (lo, hi) factor on the ridges' albedo modulation and shading slope (1 = default;
        0.3-0.5: faint ridges, as on dry or light skin).
    defocus_px : (lo, hi) extra Gaussian defocus sigma, pixels at a 1600 px long side.
    motion_blur_px : (lo, hi) length of a linear motion-blur kernel in a random direction, pixels
        at a 1600 px long side.
    highlights : (lo, hi) number of oily specular patches (broad, saturating highlights).
    creases : (lo, hi) number of skin creases (grooves across the ridges, mostly transverse).
    clutter : cluttered background (objects, edges, stripes, text) instead of a smooth one.
    focal_factor : (lo, hi) fx / max(W, H) replacing the default 1.2-1.5: 0.7-0.9 is a phone's wide
        lens, which must come close to the finger (strong perspective).
    jpeg_quality : JPEG quality replacing the ``jpeg_quality`` argument, or None.
    radial_k1, radial_k2 : (lo, hi) OpenCV radial distortion coefficients (barrel: k1 < 0).
    probability : each appearance condition (:data:`APPEARANCE`: contrast, defocus, motion
        blur, highlights, creases, clutter) is present in a photo with this probability; the
        camera's (focal length, distortion, JPEG quality) always are.
    """

    ridge_contrast: tuple[float, float] = (1.0, 1.0)
    defocus_px: tuple[float, float] = (0.0, 0.0)
    motion_blur_px: tuple[float, float] = (0.0, 0.0)
    highlights: tuple[int, int] = (0, 0)
    creases: tuple[int, int] = (0, 0)
    clutter: bool = False
    focal_factor: tuple[float, float] | None = None
    jpeg_quality: int | None = None
    radial_k1: tuple[float, float] = (0.0, 0.0)
    radial_k2: tuple[float, float] = (0.0, 0.0)
    probability: float = 1.0

    def __post_init__(self) -> None:
        def rng_ok(name, low=0.0):
            lo, hi = getattr(self, name)
            if not (np.isfinite(lo) and np.isfinite(hi) and low <= lo <= hi):
                bound = "low <= high" if low == -np.inf else f"{low:g} <= low <= high"
                raise InputError(f"PhotoConditions.{name} must be a finite (low, high) range with "
                                 f"{bound}, got {getattr(self, name)!r}")

        for name in ("ridge_contrast", "defocus_px", "motion_blur_px", "highlights", "creases"):
            rng_ok(name)
        for name in ("radial_k1", "radial_k2"):
            rng_ok(name, -np.inf)
        if self.focal_factor is not None:
            rng_ok("focal_factor", 1e-3)
        if self.jpeg_quality is not None and not 1 <= self.jpeg_quality <= 100:
            raise InputError(f"PhotoConditions.jpeg_quality must be 1-100 or None, got {self.jpeg_quality!r}")
        if not 0.0 <= self.probability <= 1.0:
            raise InputError(f"PhotoConditions.probability must be in [0, 1], got {self.probability!r}")

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


#: The conditions of the finger's appearance, each present with ``PhotoConditions.probability``.
APPEARANCE = ("ridge_contrast", "defocus_px", "motion_blur_px", "highlights", "creases", "clutter")

#: Photos as hard as real ones: every photo from a wide lens close to the finger (strong
#: perspective) with its barrel distortion, at JPEG quality 60; and each with about half of
#: these troubles, at their bad end: faint ridges, defocus, motion blur, oily highlights,
#: creases, a cluttered background (a real photo rarely has all six at once).
HARD_PHOTOS = PhotoConditions(ridge_contrast=(0.35, 0.6), defocus_px=(0.3, 1.0),
                              motion_blur_px=(2.0, 6.0), highlights=(1, 3), creases=(2, 5),
                              clutter=True, focal_factor=(0.75, 0.95), jpeg_quality=60,
                              radial_k1=(-0.12, -0.05), radial_k2=(0.0, 0.03), probability=0.5)
#: All six troubles in every photo (the worst case; reported beside HARD_PHOTOS).
HARD_ALL_PHOTOS = replace(HARD_PHOTOS, probability=1.0)
#: Only the camera that is not a pinhole: HARD_PHOTOS' wide lens close to the finger with its
#: barrel distortion, default appearance and JPEG quality (the model the DLT estimates broken,
#: nothing else).
WIDE_LENS_PHOTOS = PhotoConditions(focal_factor=HARD_PHOTOS.focal_factor, radial_k1=HARD_PHOTOS.radial_k1,
                                   radial_k2=HARD_PHOTOS.radial_k2)


def _condition_rng(rng: np.random.Generator) -> np.random.Generator:
    """A generator for the conditions, derived from ``rng``'s seed without drawing from it."""
    seq = getattr(rng.bit_generator, "seed_seq", None)
    if isinstance(seq, np.random.SeedSequence):
        return np.random.default_rng(np.random.SeedSequence(seq.entropy, spawn_key=(*seq.spawn_key, 7919)))
    return np.random.default_rng(12345)


def _draw(rng: np.random.Generator, rng_range, integer: bool = False):
    lo, hi = rng_range
    if integer:
        return int(rng.integers(int(lo), int(hi) + 1))
    return float(lo) if lo == hi else float(rng.uniform(lo, hi))


def distort_pixels(px: np.ndarray, K: np.ndarray, dist_coeffs: np.ndarray) -> np.ndarray:
    """Pinhole pixels (N, 2) -> pixels of the distorted image (OpenCV radial-tangential model)."""
    px = np.asarray(px, float)
    k1, k2, p1, p2, k3 = (list(np.asarray(dist_coeffs, float)) + [0.0] * 5)[:5]
    x = (px[:, 0] - K[0, 2]) / K[0, 0]
    y = (px[:, 1] - K[1, 2]) / K[1, 1]
    r2 = x * x + y * y
    radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd * K[0, 0] + K[0, 2], yd * K[1, 1] + K[1, 2]], axis=1)


def _undistort_grid(K: np.ndarray, dist_coeffs: np.ndarray, size: tuple[int, int]):
    """For every pixel of the distorted image, its pinhole (undistorted) pixel: two (H, W) float32 maps."""
    width, height = size
    cols, rows = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    k1, k2, _, _, k3 = (list(np.asarray(dist_coeffs, float)) + [0.0] * 5)[:5]
    xd = (cols - K[0, 2]) / K[0, 0]
    yd = (rows - K[1, 2]) / K[1, 1]
    x, y = xd.copy(), yd.copy()
    for _ in range(12):            # fixed point of x = x_d / radial(|x|) (radial terms only)
        r2 = x * x + y * y
        radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3
        x, y = xd / radial, yd / radial
    und = np.stack([x * K[0, 0] + K[0, 2], y * K[1, 1] + K[1, 2]], axis=-1)
    und = und.reshape(height, width, 2).astype(np.float32)
    return und[..., 0], und[..., 1]


def camera_matrix(width: int, height: int, focal_px: float) -> np.ndarray:
    """(3, 3) pinhole intrinsics with square pixels and the principal point at the image centre."""
    return np.array([[focal_px, 0.0, 0.5 * (width - 1)], [0.0, focal_px, 0.5 * (height - 1)], [0.0, 0.0, 1.0]])


def project(P: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 3) points with a (3, 4) camera matrix: (N, 2) pixels (col, row) and (N,) depth."""
    ph = np.asarray(points, float) @ P[:, :3].T + P[:, 3]
    return ph[:, :2] / ph[:, 2:3], ph[:, 2]


def photo_pose(name: str, rng: np.random.Generator, *, K: np.ndarray, size: tuple[int, int],
               finger_width_mm: float, y_base_mm: float, y_tip_mm: float) -> Pose:
    """Random finger -> camera pose of a view.

    Roll per :data:`PHOTO_VIEWS`, pitch and yaw within +-6 / +-5 deg; the finger 45-65 % of the
    image width wide and horizontally near the centre; the base section of the modelled segment
    projects below the bottom edge (so the cut end of the model is out of the picture, as the
    rest of a real finger would be) while the tip stays inside (the camera backs off if needed).
    """
    if name not in PHOTO_VIEWS:
        raise InputError(f"photo name must be one of {sorted(PHOTO_VIEWS)}, got {name!r}")
    width, height = size
    lo, hi = PHOTO_VIEWS[name]
    roll, pitch, yaw = rng.uniform(lo, hi), rng.uniform(-6.0, 6.0), rng.uniform(-5.0, 5.0)
    rot = Pose.from_euler_deg(roll, pitch, yaw).rotation
    f, cx, cy = K[0, 0], K[0, 2], K[1, 2]
    frac = rng.uniform(0.45, 0.65)
    col = cx + rng.uniform(-0.05, 0.05) * width
    margin = rng.uniform(0.05, 0.3)
    dist = f * finger_width_mm / (frac * width)
    for _ in range(20):     # back off until the tip is in the picture
        width_px = f * finger_width_mm / dist
        row_b = height - 1 + margin * width_px
        pb = rot[:, 1] * y_base_mm
        depth_b = dist - pb[2]
        y_t = (cy - row_b) * depth_b / f - pb[1]
        x_t = (col - cx) * dist / f
        t = np.array([x_t, y_t, -dist])
        pt = rot[:, 1] * y_tip_mm + t
        row_t = cy - f * pt[1] / -pt[2]
        if row_t >= 0.06 * height:
            break
        dist *= 1.08
    return Pose(rot, t)


def _background(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """A plausible background: a two-colour gradient with soft blotches (float32 RGB, H x W x 3)."""
    c0 = rng.uniform(20, 120, 3)
    c1 = np.clip(c0 + rng.uniform(-40, 60, 3), 0, 255)
    ang = rng.uniform(0, 2 * np.pi)
    sh, sw = max(height // 32, 4), max(width // 32, 4)
    yy, xx = np.mgrid[0:sh, 0:sw].astype(np.float32)
    s = np.cos(ang) * xx / sw + np.sin(ang) * yy / sh
    s = (s - s.min()) / max(float(np.ptp(s)), 1e-6)
    lum = cv2.GaussianBlur(rng.normal(0, 1, (sh, sw)).astype(np.float32), (0, 0), 1.5)
    tint = rng.uniform(-0.15, 0.15, 3)
    small = c0 + (c1 - c0) * s[..., None] + 14.0 * lum[..., None] * (1.0 + tint)
    return cv2.resize(small.astype(np.float32), (width, height), interpolation=cv2.INTER_CUBIC)


def simulate_photo(surface: FingerSurface, rng: np.random.Generator, *, name: str = "photo-frontal",
                   size: tuple[int, int] = (1200, 1600), focal_factor: float | None = None,
                   jpeg_quality: int = 90, pose: Pose | None = None,
                   conditions: PhotoConditions | None = None) -> SimulatedPhoto:
    """Simulate one smartphone photo of the finger.

    Coarse surface samples (about 2.5 px apart) are projected and z-buffered; each finger pixel
    gets first-order skin coordinates, from which the ridge profile and the relief gradient are
    sampled analytically; the shading normal is the base normal tilted by 45-85 % of the relief
    gradient (subsurface scattering softens the ridges' shading),
    lit by a key light (Lambert + Blinn-Phong) and ambient light, with a random skin tone and
    valleys slightly darker. Then a background, defocus blur growing with the distance from a
    random focus distance near the finger's (depth of field), noise and JPEG at fixed quality
    (deterministic bytes).

    Parameters
    ----------
    surface : FingerSurface.
    rng : numpy Generator.
    name : view name (:data:`PHOTO_VIEWS`).
    size : (W, H) pixels (portrait 1200 x 1600 by default, the tip up).
    focal_factor : fx / max(W, H); default random in [1.2, 1.5].
    jpeg_quality : JPEG quality (fixed for determinism).
    pose : finger -> camera pose; default :func:`photo_pose`.
    conditions : optional :class:`PhotoConditions` (keyword only; None gives the default photo,
        byte for byte as before the option existed).

    Returns
    -------
    SimulatedPhoto
    """
    width, height = int(size[0]), int(size[1])
    if width < 64 or height < 64:
        raise InputError(f"photo size must be at least 64 x 64, got {size!r}")
    ff = float(rng.uniform(1.2, 1.5)) if focal_factor is None else float(focal_factor)
    cond, crng, on = conditions, None, {}
    if cond is not None:
        crng = _condition_rng(rng)
        # which appearance conditions this photo has (each with cond.probability)
        on = dict(zip(APPEARANCE, crng.random(len(APPEARANCE)) < cond.probability))
        if cond.focal_factor is not None and focal_factor is None:
            ff = _draw(crng, cond.focal_factor)
        if cond.jpeg_quality is not None:
            jpeg_quality = int(cond.jpeg_quality)
    K = camera_matrix(width, height, ff * max(width, height))
    shape = surface.shape
    if pose is None:
        pose = photo_pose(name, rng, K=K, size=(width, height), finger_width_mm=shape.width_mm,
                          y_base_mm=shape.y_base, y_tip_mm=shape.y_tip)
    rot, trans = pose.rotation, pose.translation
    f = K[0, 0]
    dist = -float(trans[2])
    if dist <= 0:
        raise InputError("the finger must be in front of the camera (negative z in the sensor frame)")
    coarse = 2.5 * dist / f
    roll = pose.euler[0]
    smp = surface.sample(coarse, theta_range=(-roll - 2.0, -roll + 2.0))
    p = pose.apply(smp.points)
    n_s = smp.normals @ rot.T
    front = np.sum(n_s * p, axis=1) < 0          # normal facing the camera at the origin
    idx = np.flatnonzero(front)
    p, n_s = p[idx], n_s[idx]
    tu_s, tw_s = smp.t_u[idx] @ rot.T, smp.t_w[idx] @ rot.T
    zc = -p[:, 2]
    col = f * p[:, 0] / zc + K[0, 2]
    row = -f * p[:, 1] / zc + K[1, 2]
    # d(col, row)/d(sensor xyz), then by the tangents
    jx = np.stack([f / zc, np.zeros_like(zc), f * p[:, 0] / zc ** 2], axis=1)
    jy = np.stack([np.zeros_like(zc), -f / zc, -f * p[:, 1] / zc ** 2], axis=1)
    jac = np.empty((len(idx), 2, 2))
    jac[:, 0, 0], jac[:, 0, 1] = np.sum(jx * tu_s, 1), np.sum(jx * tw_s, 1)
    jac[:, 1, 0], jac[:, 1, 1] = np.sum(jy * tu_s, 1), np.sum(jy * tw_s, 1)
    spl = splat_samples(col, row, -zc, jac, smp.u[idx], smp.w[idx], (height, width), 2.1,
                        depth_tol=4 * coarse, max_step_mm=1.5 * coarse)
    pix, wi, u, w = spl.pixels, spl.index, spl.u, spl.w
    ok = surface.on_surface(u, w)
    pix, wi, u, w = pix[ok], wi[ok], u[ok], w[ok]

    # shading per pixel (float32): base normal tilted by the relief gradient, key + ambient light
    f32 = np.float32
    prof = surface.ridge_profile(u, w).astype(f32)
    # skin scatters light under the surface, which softens the relief's shading: the normal is
    # tilted by only part of the geometric slope
    soft = f32(rng.uniform(0.45, 0.85))
    contrast = f32(1.0)
    if cond is not None:
        contrast = f32(_draw(crng, cond.ridge_contrast)) if on["ridge_contrast"] else f32(1.0)
        soft = soft * contrast
    hu, hw = (soft * g.astype(f32) for g in surface.relief_gradient(u, w))
    crease_dark = None
    if cond is not None and cond.creases[1] > 0 and on["creases"]:
        prof, hu, hw, crease_dark = _creases(surface, crng, _draw(crng, cond.creases, True), u, w, prof, hu, hw)
    n = n_s.astype(f32)[wi] - hu[:, None] * tu_s.astype(f32)[wi] - hw[:, None] * tw_s.astype(f32)[wi]
    n /= np.sqrt(np.einsum("ij,ij->i", n, n))[:, None]
    view = -p.astype(f32)[wi]
    view /= np.sqrt(np.einsum("ij,ij->i", view, view))[:, None]
    light = np.array([rng.uniform(-0.6, 0.6), rng.uniform(0.1, 0.7), 1.0])
    light = (light / np.linalg.norm(light)).astype(f32)
    half = view + light
    half /= np.sqrt(np.einsum("ij,ij->i", half, half))[:, None]
    diffuse = np.maximum(n @ light, 0.0)
    shininess = f32(rng.uniform(18.0, 40.0))
    spec = np.maximum(np.einsum("ij,ij->i", n, half), 0.0) ** shininess
    tone = (_SKIN_TONES[rng.integers(0, len(_SKIN_TONES))] * rng.uniform(0.92, 1.08, 3)).astype(f32)
    ambient, kd, ks = (f32(v) for v in (rng.uniform(0.25, 0.4), rng.uniform(0.6, 0.8), rng.uniform(0.15, 0.35)))
    blotch = cv2.resize(rng.normal(0.0, 1.0, (max(height // 48, 2), max(width // 48, 2))).astype(f32),
                        (width, height), interpolation=cv2.INTER_CUBIC).ravel()[pix]
    if cond is None:
        albedo = ((f32(0.9) + f32(0.1) * prof) * (f32(1.0) + f32(0.04) * blotch))[:, None] * tone
        shade = albedo * (ambient + kd * diffuse)[:, None] + f32(255.0) * ks * spec[:, None]
    else:
        albedo = ((f32(0.95) - f32(0.05) * contrast + f32(0.1) * contrast * prof)
                  * (f32(1.0) + f32(0.04) * blotch))
        if crease_dark is not None:
            albedo = albedo * crease_dark
        gloss = ks * spec
        n_hl = _draw(crng, cond.highlights, True) if on["highlights"] else 0
        if n_hl > 0:
            gloss = gloss + _highlights(surface, crng, n_hl, u, w, n, half)
        shade = albedo[:, None] * tone * (ambient + kd * diffuse)[:, None] + f32(255.0) * gloss[:, None]

    img = _background(rng, height, width).reshape(-1, 3)
    if cond is not None and cond.clutter and on["clutter"]:
        img = _clutter(crng, img.reshape(height, width, 3)).reshape(-1, 3)
    mask = np.zeros(height * width, bool)
    mask[pix] = True
    img[pix] = shade
    img = img.reshape(height, width, 3)
    mask = mask.reshape(height, width)
    # defocus: sharp at the focus distance, blurrier away from it (shallow macro depth of field)
    scale = max(max(width, height) / 1600.0, 0.75)
    sigma0 = rng.uniform(0.6, 1.2) * scale
    sigma1 = sigma0 + 2.5 * scale
    dist_px = -p[wi, 2]
    focus = float(np.median(dist_px)) + rng.uniform(-1.5, 1.5)
    blur_per_mm = rng.uniform(0.1, 0.35) * scale              # extra sigma (px) per mm out of focus
    t = np.ones(height * width, np.float32)
    t[pix] = np.clip(blur_per_mm * np.abs(dist_px - focus) / (sigma1 - sigma0), 0.0, 1.0)
    dist_coeffs = np.zeros(5)
    if cond is not None:
        sigma0 += (_draw(crng, cond.defocus_px) if on["defocus_px"] else 0.0) * scale
        sigma1 = sigma0 + 2.5 * scale
        k1, k2 = _draw(crng, cond.radial_k1), _draw(crng, cond.radial_k2)
        if k1 != 0.0 or k2 != 0.0:
            dist_coeffs = np.array([k1, k2, 0.0, 0.0, 0.0])
            mx, my = _undistort_grid(K, dist_coeffs, (width, height))
            img = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            t = cv2.remap(t.reshape(height, width), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            near_x, near_y = np.rint(mx).astype(np.int64), np.rint(my).astype(np.int64)
            inside = (near_x >= 0) & (near_x < width) & (near_y >= 0) & (near_y < height)
            src = np.where(inside, near_y * width + near_x, -1).ravel()
    t = cv2.GaussianBlur(t.reshape(height, width), (0, 0), sigma1)[..., None]
    img = (1.0 - t) * cv2.GaussianBlur(img, (0, 0), sigma0) + t * cv2.GaussianBlur(img, (0, 0), sigma1)
    if cond is not None:
        length = (_draw(crng, cond.motion_blur_px) if on["motion_blur_px"] else 0.0) * scale
        if length >= 1.0:
            img = cv2.filter2D(img, -1, _motion_kernel(length, crng.uniform(0.0, np.pi)),
                               borderType=cv2.BORDER_REFLECT)
    img += np.float32(rng.uniform(1.5, 4.0)) * rng.standard_normal(img.shape, dtype=np.float32)
    rgb = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    okj, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    if not okj:
        raise InputError("JPEG encoding failed")
    jpeg = buf.tobytes()
    rgb = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)

    P = K @ CV_FROM_SENSOR @ np.hstack([rot, trans[:, None]])
    m = surface.minutiae_3d()
    distorted = bool(np.any(dist_coeffs != 0))
    if len(m):
        mpx, depth = project(P, m.positions)
        ic, ir = np.rint(mpx[:, 0]).astype(np.int64), np.rint(mpx[:, 1]).astype(np.int64)
        inb = (depth > 0) & (ic >= 0) & (ic < width) & (ir >= 0) & (ir < height)
        if distorted:
            dpx = distort_pixels(mpx, K, dist_coeffs)
            inb &= (dpx[:, 0] >= 0) & (dpx[:, 0] <= width - 1) & (dpx[:, 1] >= 0) & (dpx[:, 1] <= height - 1)
        facing = np.sum((m.normals @ rot.T) * pose.apply(m.positions), axis=1) < 0
        vis = inb & facing
        pos = spl.lookup(ic, ir)
        hit = pos >= 0
        near = np.zeros(len(m), bool)
        near[hit] = np.hypot(spl.u[pos[hit]] - m.u[hit], spl.w[pos[hit]] - m.w[hit]) < 0.3
        vis &= near
        ahead, _ = project(P, m.positions + 0.05 * m.directions)
        if distorted:
            mpx, ahead = dpx, distort_pixels(ahead, K, dist_coeffs)
        mdir = direction_from_vector(ahead[:, 0] - mpx[:, 0], ahead[:, 1] - mpx[:, 1])
    else:
        mpx, vis, mdir = np.zeros((0, 2)), np.zeros(0, bool), np.zeros(0)
    uw = np.full((height * width, 2), np.nan, np.float32)
    uw[pix, 0], uw[pix, 1] = u, w
    if cond is None:
        return SimulatedPhoto(name, rgb, jpeg, K, pose, P, mpx, vis, mask, mdir, uw.reshape(height, width, 2))
    if distorted:
        ok_src = src >= 0
        mask_d = np.zeros(height * width, bool)
        mask_d[ok_src] = mask.ravel()[src[ok_src]]
        uw_d = np.full((height * width, 2), np.nan, np.float32)
        uw_d[ok_src] = uw[src[ok_src]]
        mask, uw = mask_d.reshape(height, width), uw_d
    return SimulatedPhoto(name, rgb, jpeg, K, pose, P, mpx, vis, mask, mdir, uw.reshape(height, width, 2),
                          dist_coeffs, cond)


# ------------------------------------------------------------------------------- hard conditions

def _creases(surface: FingerSurface, rng: np.random.Generator, count: int, u, w, prof, hu, hw):
    """Skin creases: grooves along lines of the skin plane, mostly across the finger (flexion
    creases), 0.1-0.3 mm wide, that interrupt the ridges, darken the skin and shade as a groove.

    Returns the new ridge profile, relief slopes and a per-pixel albedo factor (float32).
    """
    f32 = np.float32
    length = float(surface.length_w_mm)
    prof = prof.copy()
    dark = np.ones(len(u), f32)
    uu, ww = u.astype(f32), w.astype(f32)
    for _ in range(count):
        w0 = f32(rng.uniform(0.2, 0.95) * length)
        ang = f32(np.radians(rng.uniform(-25.0, 25.0) if rng.random() < 0.75 else rng.uniform(25.0, 155.0)))
        half_w = f32(rng.uniform(0.05, 0.15))
        depth = f32(rng.uniform(0.25, 0.5))
        # signed distance to the line through (0, w0) with direction (cos a, sin a) in (u, w)
        d = (ww - w0) * np.cos(ang) - uu * np.sin(ang)
        g = np.exp(-0.5 * (d / half_w) ** 2).astype(f32)
        prof = prof + (f32(0.5) - prof) * g
        dark *= f32(1.0) - depth * g
        # the groove's slope (its depth ~ 2 half widths) across the line
        slope = -d / half_w * g * f32(0.6)
        hu = hu * (f32(1.0) - g) - slope * (-np.sin(ang))
        hw = hw * (f32(1.0) - g) - slope * np.cos(ang)
    return prof, hu, hw, dark


def _highlights(surface: FingerSurface, rng: np.random.Generator, count: int, u, w, n, half):
    """Oily patches: broad, strong specular lobes (low shininess) over a few skin regions."""
    f32 = np.float32
    length = float(surface.length_w_mm)
    weight = np.zeros(len(u), f32)
    for _ in range(count):
        cu, cw = rng.uniform(-5.0, 5.0), rng.uniform(0.1, 0.8) * length
        r = rng.uniform(1.5, 4.0)
        weight += (np.exp(-0.5 * (((u - cu) ** 2 + (w - cw) ** 2) / r ** 2))).astype(f32)
    lobe = np.maximum(np.einsum("ij,ij->i", n, half), 0.0) ** f32(rng.uniform(4.0, 10.0))
    return f32(rng.uniform(0.8, 1.6)) * np.minimum(weight, 1.0) * lobe


def _clutter(rng: np.random.Generator, img: np.ndarray) -> np.ndarray:
    """Objects behind the finger: rectangles, discs, lines, stripe textures and text in random
    (some skin-like) colours, mildly out of focus; float32 RGB (H, W, 3)."""
    height, width = img.shape[:2]
    layer = np.clip(img, 0, 255).astype(np.uint8)
    scale = max(width, height) / 1600.0
    for _ in range(int(rng.integers(10, 20))):
        colour = tuple(float(c) for c in (_SKIN_TONES[rng.integers(0, len(_SKIN_TONES))] * rng.uniform(0.6, 1.1, 3)
                                          if rng.random() < 0.3 else rng.uniform(0, 255, 3)))
        kind = rng.integers(0, 5)
        x0, y0 = int(rng.uniform(0, width)), int(rng.uniform(0, height))
        size = int(rng.uniform(60, 500) * scale)
        if kind == 0:
            cv2.rectangle(layer, (x0, y0), (x0 + size, y0 + int(size * rng.uniform(0.3, 1.5))), colour, -1)
        elif kind == 1:
            cv2.circle(layer, (x0, y0), size // 2, colour, -1)
        elif kind == 2:
            for _ in range(int(rng.integers(3, 10))):
                x1, y1 = int(rng.uniform(0, width)), int(rng.uniform(0, height))
                cv2.line(layer, (x0, y0), (x1, y1), colour, max(1, int(rng.uniform(2, 12) * scale)))
        elif kind == 3:        # a stripe texture (fabric, blinds, keyboard): periodic, like ridges
            period = rng.uniform(8, 40) * scale
            ang = rng.uniform(0, np.pi)
            yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
            stripes = 0.5 + 0.5 * np.cos(2 * np.pi * (xx * np.cos(ang) + yy * np.sin(ang)) / period)
            ys, xs = slice(y0, min(y0 + size, height)), slice(x0, min(x0 + size, width))
            patch = stripes[:ys.stop - ys.start, :xs.stop - xs.start, None]
            mixed = layer[ys, xs] * (1 - 0.6 * patch) + 0.6 * patch * np.array(colour, np.float32)
            layer[ys, xs] = np.clip(mixed, 0, 255).astype(np.uint8)
        else:
            text = "".join(chr(int(c)) for c in rng.integers(65, 91, int(rng.integers(4, 12))))
            cv2.putText(layer, text, (x0, y0), cv2.FONT_HERSHEY_SIMPLEX, rng.uniform(1.0, 4.0) * scale,
                        colour, max(1, int(rng.uniform(2, 8) * scale)))
    return cv2.GaussianBlur(layer.astype(np.float32), (0, 0), rng.uniform(0.5, 2.5) * scale)


def _motion_kernel(length: float, angle: float) -> np.ndarray:
    """A normalised linear motion-blur kernel of ``length`` pixels at ``angle`` radians."""
    half = int(np.ceil(length / 2))
    k = np.zeros((2 * half + 1, 2 * half + 1), np.float32)
    c, s = np.cos(angle), np.sin(angle)
    for t in np.linspace(-length / 2, length / 2, int(np.ceil(length)) * 4 + 1):   # sub-pixel steps
        x, y = half + t * c, half + t * s
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - x0, y - y0
        for dx, dy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
            if 0 <= x0 + dx < k.shape[1] and 0 <= y0 + dy < k.shape[0]:
                k[y0 + dy, x0 + dx] += wgt
    return k / k.sum()
