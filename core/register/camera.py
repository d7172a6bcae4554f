"""The camera model of contactless 2D-3D registration (paper: eqs. KRt and E_g, the decomposition).

Normalised DLT (batched inside RANSAC), refinement of E_g with scipy.optimize.least_squares,
the RQ decomposition P = K [R | t] with sign correction, and the calibrated PnP variant.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import scipy.linalg
from scipy.optimize import least_squares

from core.errors import InputError
from core.register.scaled_ortho import rotation_error_deg  # noqa: F401  (cam.rotation_error_deg)

#: Fewest 2D-3D pairs that determine P (11 degrees of freedom, two equations a pair).
MIN_DLT_PAIRS = 6


@dataclass(frozen=True)
class Camera:
    """A finite projective camera ``P = K [R | t]`` (OpenCV pixel convention: x right, y down,
    looking along +z of the camera frame).

    Attributes
    ----------
    P : (3, 4) float64, scaled so that ``P[2, :3]`` has unit norm and points project with a
        positive depth.
    K : (3, 3) upper-triangular intrinsics, positive diagonal, ``K[2, 2] = 1`` (pixels).
    R : (3, 3) proper rotation, world (cloud) frame -> camera frame.
    t : (3,) translation, mm (the world origin in the camera frame).
    dist : (5,) OpenCV distortion (k1, k2, p1, p2, k3) applied after P (zeros: a pinhole).
    """

    P: np.ndarray
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))

    @property
    def focal_px(self) -> tuple[float, float]:
        """(f_x, f_y), pixels."""
        return float(self.K[0, 0]), float(self.K[1, 1])

    @property
    def centre(self) -> np.ndarray:
        """(3,) the camera centre in the world frame, mm."""
        return -self.R.T @ self.t

    @property
    def distorted(self) -> bool:
        return bool(np.any(self.dist != 0))

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) world points -> (N, 2) pixels (col, row) of the photo (with the lens
        distortion when ``dist`` is set) and (N,) depths along the optical axis (mm)."""
        px, depth = project(self.P, points)
        if self.distorted:
            px = distort(px, self.K, self.dist)
        return px, depth

    def to_dict(self) -> dict:
        """JSON-ready form (lists); angles are not given: R is the truth."""
        fx, fy = self.focal_px
        return {"P": self.P.tolist(), "K": self.K.tolist(), "R": self.R.tolist(),
                "t_mm": self.t.tolist(), "dist_coeffs": self.dist.tolist(), "fx_px": fx,
                "fy_px": fy, "skew_px": float(self.K[0, 1]), "cx_px": float(self.K[0, 2]),
                "cy_px": float(self.K[1, 2]), "centre_mm": self.centre.tolist()}


def distort(px: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Pinhole pixels (N, 2) -> distorted pixels, OpenCV's radial-tangential model."""
    px = np.asarray(px, float)
    k1, k2, p1, p2, k3 = (list(np.asarray(dist, float)) + [0.0] * 5)[:5]
    fx, fy, s, cx, cy = K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]
    y = (px[:, 1] - cy) / fy
    x = (px[:, 0] - cx - s * y) / fx
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([fx * xd + s * yd + cx, fy * yd + cy], axis=1)


def project(P: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (KRt): (N, 3) points -> (N, 2) pixels and (N,) ``p_3^T X + p_34`` (the depth when
    ``||p_3[:3]|| = 1``). Points at depth 0 give inf pixels."""
    ph = np.asarray(points, float) @ np.asarray(P, float)[:, :3].T + np.asarray(P, float)[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        return ph[:, :2] / ph[:, 2:3], ph[:, 2]


def _similarity_2d(x: np.ndarray) -> np.ndarray:
    """Hartley normalisation of (N, 2) points: centroid to 0, mean distance sqrt(2); (3, 3)."""
    c = x.mean(axis=0)
    d = np.mean(np.linalg.norm(x - c, axis=1))
    s = np.sqrt(2.0) / max(d, 1e-12)
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def _similarity_3d(x: np.ndarray) -> np.ndarray:
    """Normalisation of (N, 3) points: centroid to 0, mean distance sqrt(3); (4, 4)."""
    c = x.mean(axis=0)
    d = np.mean(np.linalg.norm(x - c, axis=1))
    s = np.sqrt(3.0) / max(d, 1e-12)
    t = np.eye(4)
    t[:3, :3] *= s
    t[:3, 3] = -s * c
    return t


def _dlt_rows(uv: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """The DLT design matrix: (..., N, 2) and (..., N, 3) -> (..., 2N, 12)."""
    xh = np.concatenate([xyz, np.ones(xyz.shape[:-1] + (1,))], axis=-1)          # (..., N, 4)
    z = np.zeros_like(xh)
    u, v = uv[..., 0:1], uv[..., 1:2]
    r1 = np.concatenate([xh, z, -u * xh], axis=-1)
    r2 = np.concatenate([z, xh, -v * xh], axis=-1)
    return np.stack([r1, r2], axis=-2).reshape(xyz.shape[:-2] + (-1, 12))


def _fix_sign(P: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Scale (..., 3, 4) cameras so that ``||p_3[:3]|| = 1`` and most points have positive depth."""
    P = P / np.linalg.norm(P[..., 2, :3], axis=-1)[..., None, None]
    depth = xyz @ np.swapaxes(P[..., 2:3, :3], -1, -2) + P[..., 2:3, 3:4]         # (..., N, 1)
    sign = np.where(np.median(depth[..., 0], axis=-1) < 0, -1.0, 1.0)
    return P * sign[..., None, None]


def dlt(uv: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Normalised DLT (Hartley and Zisserman, Alg. 7.1) of P from n >= 6 pairs.

    Parameters
    ----------
    uv : (N, 2) pixels (col, row); xyz : (N, 3) world points, mm.

    Returns
    -------
    (3, 4) P with ``||p_3[:3]|| = 1`` and positive depth for most points.
    """
    uv, xyz = np.asarray(uv, float), np.asarray(xyz, float)
    if len(uv) < MIN_DLT_PAIRS or len(uv) != len(xyz):
        raise InputError(f"the DLT needs at least {MIN_DLT_PAIRS} matching 2D-3D pairs, got "
                         f"{len(uv)} and {len(xyz)}")
    t2, t3 = _similarity_2d(uv), _similarity_3d(xyz)
    un = uv @ t2[:2, :2].T + t2[:2, 2]
    xn = xyz @ t3[:3, :3].T + t3[:3, 3]
    _, _, vt = np.linalg.svd(_dlt_rows(un, xn), full_matrices=False)
    pn = vt[-1].reshape(3, 4)
    return _fix_sign(np.linalg.solve(t2, pn) @ t3, xyz)


def dlt_batch(uv: np.ndarray, xyz: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """Normalised DLT of many minimal samples at once (the RANSAC hypotheses).

    Parameters
    ----------
    uv : (N, 2); xyz : (N, 3).
    samples : (S, k) int indices, k >= 6.

    Returns
    -------
    (S, 3, 4) cameras (sign and scale as :func:`dlt`); NaN for degenerate samples.
    """
    u, x = uv[samples], xyz[samples]                                         # (S, k, 2/3)
    cu = u.mean(axis=1, keepdims=True)
    su = np.sqrt(2.0) / np.maximum(np.linalg.norm(u - cu, axis=2).mean(axis=1), 1e-12)
    cx = x.mean(axis=1, keepdims=True)
    sx = np.sqrt(3.0) / np.maximum(np.linalg.norm(x - cx, axis=2).mean(axis=1), 1e-12)
    un = (u - cu) * su[:, None, None]
    xn = (x - cx) * sx[:, None, None]
    _, _, vt = np.linalg.svd(_dlt_rows(un, xn))
    pn = vt[:, -1].reshape(-1, 3, 4)
    # undo the normalisations: P = T2^-1 Pn T3
    s = len(samples)
    t2inv = np.zeros((s, 3, 3))
    t2inv[:, 0, 0] = t2inv[:, 1, 1] = 1.0 / su
    t2inv[:, :2, 2] = cu[:, 0]
    t2inv[:, 2, 2] = 1.0
    t3 = np.zeros((s, 4, 4))
    t3[:, 0, 0] = t3[:, 1, 1] = t3[:, 2, 2] = sx
    t3[:, :3, 3] = -sx[:, None] * cx[:, 0]
    t3[:, 3, 3] = 1.0
    P = t2inv @ pn @ t3
    with np.errstate(invalid="ignore", divide="ignore"):
        return _fix_sign(P, x)


def reprojection_errors(P: np.ndarray, uv: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Per-pair distances (pixels) between ``uv`` and the projections of ``xyz``; inf behind
    the camera. ``P`` may be (3, 4) -> (N,) or (S, 3, 4) -> (S, N)."""
    P = np.asarray(P, float)
    ph = xyz @ np.swapaxes(P[..., :3], -1, -2) + P[..., None, :, 3]              # (..., N, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = ph[..., :2] / ph[..., 2:3]
        err = np.linalg.norm(proj - uv, axis=-1)
    return np.where((ph[..., 2] > 0) & np.isfinite(err), err, np.inf)


@dataclass(frozen=True)
class RansacResult:
    """Best hypothesis of :func:`ransac_dlt`.

    Attributes
    ----------
    P : (3, 4) camera re-estimated on the inliers (normalised DLT), or None.
    inliers : (N,) bool.
    hypotheses : number of minimal samples tried.
    """

    P: np.ndarray | None
    inliers: np.ndarray
    hypotheses: int


def ransac_dlt(uv: np.ndarray, xyz: np.ndarray, threshold_px: float, *,
               rng: np.random.Generator | None = None, hypotheses: int = 600,
               weights: np.ndarray | None = None, plausible=None) -> RansacResult:
    """RANSAC over minimal 6-pair samples, all hypotheses solved and scored at once.

    Parameters
    ----------
    uv : (N, 2) pixels; xyz : (N, 3) mm.
    threshold_px : a pair is an inlier when its reprojection error is below this (pixels).
    rng : random generator (deterministic default seed 0).
    hypotheses : number of samples.
    weights : optional (N,) sampling weights (e.g. the matcher's confidence).
    plausible : optional ``f((S, 3, 4)) -> (S,) bool`` rejecting impossible cameras before scoring.

    Hypotheses with ``det H <= 0`` once their points have positive depth (mirror cameras) are
    discarded.

    Returns
    -------
    RansacResult (``P`` None when no sample gave 6 or more inliers).
    """
    uv, xyz = np.asarray(uv, float), np.asarray(xyz, float)
    n = len(uv)
    if n < MIN_DLT_PAIRS:
        return RansacResult(None, np.zeros(n, bool), 0)
    rng = np.random.default_rng(0) if rng is None else rng
    p = None
    if weights is not None:
        w = np.maximum(np.asarray(weights, float), 0) + 1e-9
        p = w / w.sum()
    # sample without replacement per hypothesis: the k smallest of random keys
    keys = rng.random((hypotheses, n))
    if p is not None:
        keys = -np.log(keys) / p                     # exponential races: weighted sampling
    samples = np.argpartition(keys, MIN_DLT_PAIRS - 1, axis=1)[:, :MIN_DLT_PAIRS]
    P = dlt_batch(uv, xyz, samples)
    good = np.all(np.isfinite(P.reshape(len(P), -1)), axis=1)
    # a real camera that sees its points in front has det H > 0 (det K > 0, det R = +1); near-
    # planar minutiae also admit the mirror image of the true camera (det H < 0), which fits
    # about as well
    good[good] &= np.linalg.det(P[good][:, :, :3]) > 0
    if plausible is not None:
        good[good] &= plausible(P[good])
    if not good.any():
        return RansacResult(None, np.zeros(n, bool), hypotheses)
    err = reprojection_errors(P[good], uv, xyz)                                    # (S', N)
    inl = err < threshold_px
    # score: inlier count, ties broken by the truncated squared error (MSAC)
    cost = np.minimum(err, threshold_px) ** 2
    best = int(np.lexsort((cost.sum(axis=1), -inl.sum(axis=1)))[0])
    inliers = inl[best]
    if inliers.sum() < MIN_DLT_PAIRS:
        return RansacResult(None, inliers, hypotheses)
    P1 = dlt(uv[inliers], xyz[inliers])
    inl1 = reprojection_errors(P1, uv, xyz) < threshold_px
    if np.linalg.det(P1[:, :3]) > 0 and inl1.sum() >= inliers.sum():
        return RansacResult(P1, inl1, hypotheses)
    return RansacResult(P[good][best], inliers, hypotheses)


def refine(P: np.ndarray, uv: np.ndarray, xyz: np.ndarray, *, loss: str = "linear",
           f_scale: float = 1.0) -> np.ndarray:
    """Minimise E_g (eq. Eg) over the 12 entries of P with ``scipy.optimize.least_squares``.

    The problem is solved in Hartley-normalised coordinates (well conditioned), starting from
    ``P``; the scale of P is free (the Jacobian's null direction), which the trust-region
    solver tolerates. ``loss``/``f_scale`` are least_squares' (``"soft_l1"`` tolerates a few
    remaining outliers).

    Returns
    -------
    (3, 4) P, scale and sign as :func:`dlt`.
    """
    uv, xyz = np.asarray(uv, float), np.asarray(xyz, float)
    t2, t3 = _similarity_2d(uv), _similarity_3d(xyz)
    un = uv @ t2[:2, :2].T + t2[:2, 2]
    xn = xyz @ t3[:3, :3].T + t3[:3, 3]
    s2 = t2[0, 0]
    x0 = (t2 @ P @ np.linalg.inv(t3)).ravel()
    x0 /= np.linalg.norm(x0)
    xh = np.hstack([xn, np.ones((len(xn), 1))])

    def residuals(p):
        ph = xh @ p.reshape(3, 4).T
        return ((ph[:, :2] / ph[:, 2:3]) - un).ravel()

    def jac(p):
        pm = p.reshape(3, 4)
        ph = xh @ pm.T
        w = 1.0 / ph[:, 2]
        proj = ph[:, :2] * w[:, None]
        n = len(xh)
        j = np.zeros((n, 2, 12))
        j[:, 0, 0:4] = xh * w[:, None]
        j[:, 1, 4:8] = xh * w[:, None]
        j[:, 0, 8:12] = -xh * (proj[:, 0] * w)[:, None]
        j[:, 1, 8:12] = -xh * (proj[:, 1] * w)[:, None]
        return j.reshape(2 * n, 12)

    sol = least_squares(residuals, x0, jac=jac, method="trf", loss=loss, f_scale=f_scale * s2,
                        x_scale="jac", max_nfev=200)
    pn = sol.x.reshape(3, 4)
    return _fix_sign(np.linalg.solve(t2, pn) @ t3, xyz)


def decompose(P: np.ndarray) -> Camera:
    """``P = [H | h]`` with ``H = K R``, ``h = K t``: RQ decomposition of H (the paper's QR of
    H^-1 gives the same factors: ``H^-1 = Q_d R_d``, ``K = R_d^-1``, ``R = Q_d^T``), the sign
    correction ``S`` making K's diagonal positive, and ``t = K^-1 h``.

    P is first scaled so that ``det H > 0`` (a projective camera is defined up to scale and
    sign; the opposite sign would give det R = -1). A camera that then sees its points behind
    it is returned as it is: the caller's plausibility checks reject it.

    Returns
    -------
    Camera (``P`` rescaled to ``||p_3[:3]|| = 1`` with the sign of ``det H``).

    Raises
    ------
    InputError
        P is not finite or its left 3x3 block is singular (not a finite camera).
    """
    P = np.asarray(P, float)
    if P.shape != (3, 4) or not np.all(np.isfinite(P)):
        raise InputError("a camera matrix is a finite 3x4 array")
    H = P[:, :3]
    det = np.linalg.det(H)
    if not np.isfinite(det) or abs(det) <= 1e-12 * np.linalg.norm(H) ** 3 or not np.any(P[2, :3]):
        raise InputError("the camera's left 3x3 block is singular: not a finite camera")
    P = P * np.sign(det) / np.linalg.norm(P[2, :3])
    K, R = scipy.linalg.rq(P[:, :3])
    S = np.diag(np.sign(np.diag(K)))
    K, R = K @ S, S @ R                       # S^2 = I; diag(K) > 0
    t = np.linalg.solve(K, P[:, 3])
    K = K / K[2, 2]                           # 1 already: ||p_3[:3]|| = K_33 ||r_3|| = K_33
    return Camera(P, K, R, t)


def compose(K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``K [R | t]`` scaled as :func:`dlt` (unit ``p_3[:3]``)."""
    P = np.asarray(K, float) @ np.hstack([np.asarray(R, float), np.asarray(t, float).reshape(3, 1)])
    return P / np.linalg.norm(P[2, :3])


def solve_pnp(uv: np.ndarray, xyz: np.ndarray, K: np.ndarray, threshold_px: float, *,
              dist_coeffs: np.ndarray | None = None) -> tuple[Camera | None, np.ndarray]:
    """The calibrated variant: ``cv2.solvePnPRansac`` (EPnP inside RANSAC) with known
    intrinsics, then Levenberg-Marquardt refinement on the inliers (``cv2.solvePnPRefineLM``).

    Returns
    -------
    (Camera or None, (N,) bool inliers).
    """
    uv = np.ascontiguousarray(uv, np.float64).reshape(-1, 1, 2)
    xyz = np.ascontiguousarray(xyz, np.float64).reshape(-1, 1, 3)
    n = len(uv)
    if n < 4:
        return None, np.zeros(n, bool)
    K = np.asarray(K, float)
    dist = np.zeros(5) if dist_coeffs is None else np.asarray(dist_coeffs, float)
    ok, rvec, tvec, idx = cv2.solvePnPRansac(xyz, uv, K, dist, reprojectionError=float(threshold_px),
                                             iterationsCount=500, confidence=0.999,
                                             flags=cv2.SOLVEPNP_EPNP)
    inliers = np.zeros(n, bool)
    if not ok or idx is None or len(idx) < 4:
        return None, inliers
    inliers[idx.ravel()] = True
    rvec, tvec = cv2.solvePnPRefineLM(xyz[inliers], uv[inliers], K, dist, rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    t = tvec.ravel()
    P = compose(K, R, t)
    err = reprojection_errors(P, uv.reshape(-1, 2), xyz.reshape(-1, 3))
    return Camera(P, K / K[2, 2], R, t), err < threshold_px


def intrinsics(f_px: float, size: tuple[int, int]) -> np.ndarray:
    """(3, 3) K of a phone camera: square pixels, no skew, the principal point at the centre of
    a (W, H) image (pixel centres at integers)."""
    width, height = size
    return np.array([[f_px, 0.0, 0.5 * (width - 1)], [0.0, f_px, 0.5 * (height - 1)], [0.0, 0.0, 1.0]])


def refine_constrained(P: np.ndarray, uv: np.ndarray, xyz: np.ndarray, size: tuple[int, int], *,
                       radial: bool = False, focal: float | None = None,
                       loss: str = "linear", f_scale: float = 1.0) -> Camera:
    """E_g over a phone camera's parameters: focal length (square pixels, no skew, principal
    point at the image centre), rotation (Rodrigues vector) and translation; with ``radial``
    also k1 and k2 of the lens. ``focal`` given: the focal length is held fixed (calibrated).

    The start is the rotation and translation of ``solve_pnp`` at the focal length of P's
    decomposition (clipped to 0.3-5 times the long side) and at a few other focal lengths,
    whichever reprojects best: a free DLT on near-planar minutiae can give a K far from any
    real camera whose R and t are no start at all.

    Parameters
    ----------
    P : (3, 4) a camera fitting the pairs (e.g. from :func:`ransac_dlt`).
    uv : (N, 2) photo pixels; xyz : (N, 3) mm.
    size : (W, H) of the photo.

    Returns
    -------
    Camera (``dist`` set when ``radial``).
    """
    uv, xyz = np.asarray(uv, float), np.asarray(xyz, float)
    long_side = float(max(size))
    if focal is not None:
        starts = [float(focal)]
    else:
        try:
            fx, fy = decompose(P).focal_px
            f0 = float(np.clip(np.sqrt(fx * fy), 0.3 * long_side, 5.0 * long_side))
        except InputError:
            f0 = 1.2 * long_side
        starts = [f0] + [k * long_side for k in (0.6, 0.9, 1.3, 2.0, 3.0)]
    best = None
    obj = np.ascontiguousarray(xyz).reshape(-1, 1, 3)
    img = np.ascontiguousarray(uv).reshape(-1, 1, 2)
    for f0 in starts:
        K = intrinsics(f0, size)
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            continue
        err = reprojection_errors(compose(K, cv2.Rodrigues(rvec)[0], tvec.ravel()), uv, xyz)
        cost = float(np.mean(np.minimum(err, 1e6) ** 2))
        if best is None or cost < best[0]:
            best = (cost, f0, rvec.ravel(), tvec.ravel())
    if best is None:
        raise InputError("no camera fits these pairs (the PnP start failed)")
    _, f0, rvec, tvec = best
    cx, cy = 0.5 * (size[0] - 1), 0.5 * (size[1] - 1)
    free_f = focal is None
    x0 = np.r_[[np.log(f0)] if free_f else [], rvec, tvec, [0.0, 0.0] if radial else []]

    def unpack(x):
        i = 0
        f = np.exp(x[0]) if free_f else float(focal)
        i = 1 if free_f else 0
        rv, tv = x[i:i + 3], x[i + 3:i + 6]
        k = x[i + 6:i + 8] if radial else np.zeros(2)
        return f, rv, tv, k

    def residuals(x):
        f, rv, tv, k = unpack(x)
        R = _rodrigues(rv)
        pc = xyz @ R.T + tv
        xn, yn = pc[:, 0] / pc[:, 2], pc[:, 1] / pc[:, 2]
        r2 = xn * xn + yn * yn
        rad = 1.0 + r2 * (k[0] + r2 * k[1])
        return np.concatenate([f * xn * rad + cx - uv[:, 0], f * yn * rad + cy - uv[:, 1]])

    lo = np.full(len(x0), -np.inf)
    hi = np.full(len(x0), np.inf)
    if free_f:       # keep the focal length finite: a near-planar fit can run off along f and Z
        lo[0], hi[0] = np.log(0.2 * long_side), np.log(8.0 * long_side)
        x0[0] = np.clip(x0[0], lo[0] + 1e-6, hi[0] - 1e-6)
    sol = least_squares(residuals, x0, bounds=(lo, hi), method="trf", loss=loss, f_scale=f_scale,
                        x_scale="jac", max_nfev=300)
    f, rv, tv, k = unpack(sol.x)
    K = intrinsics(f, size)
    R = _rodrigues(rv)
    dist = np.array([k[0], k[1], 0.0, 0.0, 0.0]) if radial else np.zeros(5)
    return Camera(compose(K, R, tv), K, R, np.asarray(tv, float), dist)


def _rodrigues(rvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (radians), vectorised-free Rodrigues formula."""
    theta = float(np.linalg.norm(rvec))
    if theta < 1e-12:
        return np.eye(3)
    k = np.asarray(rvec, float) / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(theta) * kx + (1.0 - np.cos(theta)) * (kx @ kx)


def refine_weighted(camera: Camera, xyz: np.ndarray, uv: np.ndarray, weights: np.ndarray,
                    size: tuple[int, int], model: str, *, focal: float | None = None,
                    loss: str = "soft_l1", f_scale: float = 1.0,
                    focal_range: tuple[float, float] = (0.2, 8.0)) -> Camera:
    """E_g with a weight matrix per pair: minimise ``sum_i ||W_i (pi(X_i) - u_i)||^2``.

    A minutia pair gets a full-rank W (its position is less certain along its ridge than across
    it); a dense ridge constraint a rank-one W along the ridge normal (only the shift across
    the ridges is seen). ``model`` is "dlt" (the 12 entries of P), "constrained" (focal
    length, rotation, translation; square pixels, no skew, principal point at the centre),
    "constrained-radial" (the same with k1, k2) or "pnp" (``focal`` fixed). Starts from
    ``camera`` (for the constrained models, its R, t and focal length; its K should already be
    a phone's).

    Parameters
    ----------
    xyz : (N, 3); uv : (N, 2); weights : (N, 2, 2) (pixels^-1 scaling of the residual).
    focal_range : bounds of the focal length, times the long side (constrained models).

    Returns
    -------
    Camera.
    """
    xyz, uv, W = np.asarray(xyz, float), np.asarray(uv, float), np.asarray(weights, float)
    if model == "dlt":
        P0 = camera.P / np.linalg.norm(camera.P)

        def residuals(p):
            px, _ = project(p.reshape(3, 4), xyz)
            return np.einsum("nij,nj->ni", W, px - uv).ravel()

        sol = least_squares(residuals, P0.ravel(), method="trf", loss=loss, f_scale=f_scale,
                            x_scale="jac", max_nfev=100)
        return decompose(_fix_sign(sol.x.reshape(3, 4), xyz))
    long_side = float(max(size))
    cx, cy = 0.5 * (size[0] - 1), 0.5 * (size[1] - 1)
    free_f = model != "pnp"
    radial = model == "constrained-radial"
    f0 = float(np.sqrt(camera.focal_px[0] * camera.focal_px[1])) if free_f else float(focal)
    rv0 = cv2.Rodrigues(camera.R)[0].ravel()
    k0 = list(camera.dist[:2]) if radial else []
    x0 = np.r_[[np.log(np.clip(f0, focal_range[0] * long_side * 1.001, focal_range[1] * long_side * 0.999))]
               if free_f else [], rv0, camera.t, k0]
    lo = np.full(len(x0), -np.inf)
    hi = np.full(len(x0), np.inf)
    if free_f:
        lo[0], hi[0] = np.log(focal_range[0] * long_side), np.log(focal_range[1] * long_side)
    n = len(xyz)

    def unpack(x):
        f = np.exp(x[0]) if free_f else f0
        i = 1 if free_f else 0
        k = x[i + 6:i + 8] if radial else np.zeros(2)
        return f, x[i:i + 3], x[i + 3:i + 6], k

    def model_terms(x):
        f, rv, tv, k = unpack(x)
        R, dR = cv2.Rodrigues(rv)                        # dR: (3, 9), d vec(R) / d rvec
        pc = xyz @ R.T + tv
        z = pc[:, 2]
        xn, yn = pc[:, 0] / z, pc[:, 1] / z
        r2 = xn * xn + yn * yn
        rad = 1.0 + r2 * (k[0] + r2 * k[1])
        return f, k, dR, pc, z, xn, yn, r2, rad

    def residuals(x):
        f, k, dR, pc, z, xn, yn, r2, rad = model_terms(x)
        d = np.stack([f * xn * rad + cx - uv[:, 0], f * yn * rad + cy - uv[:, 1]], axis=1)
        return np.einsum("nij,nj->ni", W, d).ravel()

    def jac(x):
        f, k, dR, pc, z, xn, yn, r2, rad = model_terms(x)
        drad = 2.0 * (k[0] + 2.0 * k[1] * r2)            # d rad / d (r^2) times 2
        # d(u, v) / d(xn, yn): (n, 2, 2)
        a = np.empty((n, 2, 2))
        a[:, 0, 0] = f * (rad + xn * xn * drad)
        a[:, 0, 1] = f * xn * yn * drad
        a[:, 1, 0] = f * yn * xn * drad
        a[:, 1, 1] = f * (rad + yn * yn * drad)
        # d(xn, yn) / d pc: (n, 2, 3)
        b = np.zeros((n, 2, 3))
        b[:, 0, 0] = b[:, 1, 1] = 1.0 / z
        b[:, 0, 2] = -xn / z
        b[:, 1, 2] = -yn / z
        duv_dpc = np.einsum("nij,njk->nik", a, b)                       # (n, 2, 3)
        dpc_drv = np.einsum("kab,nb->nak", dR.reshape(3, 3, 3), xyz)     # (n, 3, 3)
        cols = []
        if free_f:
            cols.append(np.stack([f * xn * rad, f * yn * rad], axis=1)[:, :, None])
        cols.append(np.einsum("nij,njk->nik", duv_dpc, dpc_drv))
        cols.append(duv_dpc)
        if radial:
            cols.append(np.stack([np.stack([f * xn * r2, f * xn * r2 * r2], axis=1),
                                  np.stack([f * yn * r2, f * yn * r2 * r2], axis=1)], axis=1))
        j = np.concatenate(cols, axis=2)                                # (n, 2, p)
        return np.einsum("nij,njp->nip", W, j).reshape(2 * n, -1)

    sol = least_squares(residuals, x0, jac=jac, bounds=(lo, hi), method="trf", loss=loss,
                        f_scale=f_scale, x_scale="jac", max_nfev=100)
    f, rv, tv, k = unpack(sol.x)
    K = intrinsics(f, size)
    R = _rodrigues(rv)
    dist = np.array([k[0], k[1], 0.0, 0.0, 0.0]) if radial else np.zeros(5)
    return Camera(compose(K, R, tv), K, R, np.asarray(tv, float), dist)
