"""Simulated smartphone photos of a phantom finger: pinhole camera, shaded relief, blur, noise, JPEG.

Per-pixel skin coordinates come from a z-buffered splat of coarse samples; the ridge shading is analytic per pixel.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.errors import InputError
from core.minutia import direction_from_vector
from core.pose import Pose
from core.phantom.scan import splat_samples
from core.phantom.surface import FingerSurface

__all__ = ["SimulatedPhoto", "CV_FROM_SENSOR", "camera_matrix", "photo_pose", "simulate_photo",
           "project", "PHOTO_VIEWS"]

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
                   jpeg_quality: int = 90, pose: Pose | None = None) -> SimulatedPhoto:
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

    Returns
    -------
    SimulatedPhoto
    """
    width, height = int(size[0]), int(size[1])
    if width < 64 or height < 64:
        raise InputError(f"photo size must be at least 64 x 64, got {size!r}")
    ff = float(rng.uniform(1.2, 1.5)) if focal_factor is None else float(focal_factor)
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
    hu, hw = (soft * g.astype(f32) for g in surface.relief_gradient(u, w))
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
    albedo = ((f32(0.9) + f32(0.1) * prof) * (f32(1.0) + f32(0.04) * blotch))[:, None] * tone
    shade = albedo * (ambient + kd * diffuse)[:, None] + f32(255.0) * ks * spec[:, None]

    img = _background(rng, height, width).reshape(-1, 3)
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
    t = cv2.GaussianBlur(t.reshape(height, width), (0, 0), sigma1)[..., None]
    img = (1.0 - t) * cv2.GaussianBlur(img, (0, 0), sigma0) + t * cv2.GaussianBlur(img, (0, 0), sigma1)
    img += np.float32(rng.uniform(1.5, 4.0)) * rng.standard_normal(img.shape, dtype=np.float32)
    rgb = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    okj, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    if not okj:
        raise InputError("JPEG encoding failed")
    jpeg = buf.tobytes()
    rgb = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)

    P = K @ CV_FROM_SENSOR @ np.hstack([rot, trans[:, None]])
    m = surface.minutiae_3d()
    if len(m):
        mpx, depth = project(P, m.positions)
        ic, ir = np.rint(mpx[:, 0]).astype(np.int64), np.rint(mpx[:, 1]).astype(np.int64)
        inb = (depth > 0) & (ic >= 0) & (ic < width) & (ir >= 0) & (ir < height)
        facing = np.sum((m.normals @ rot.T) * pose.apply(m.positions), axis=1) < 0
        vis = inb & facing
        pos = spl.lookup(ic, ir)
        hit = pos >= 0
        near = np.zeros(len(m), bool)
        near[hit] = np.hypot(spl.u[pos[hit]] - m.u[hit], spl.w[pos[hit]] - m.w[hit]) < 0.3
        vis &= near
        ahead, _ = project(P, m.positions + 0.05 * m.directions)
        mdir = direction_from_vector(ahead[:, 0] - mpx[:, 0], ahead[:, 1] - mpx[:, 1])
    else:
        mpx, vis, mdir = np.zeros((0, 2)), np.zeros(0, bool), np.zeros(0)
    uw = np.full((height * width, 2), np.nan, np.float32)
    uw[pix, 0], uw[pix, 1] = u, w
    return SimulatedPhoto(name, rgb, jpeg, K, pose, P, mpx, vis, mask, mdir, uw.reshape(height, width, 2))
