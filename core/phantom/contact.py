"""Simulated FTIR contact impressions of a phantom finger: single presses and rolling sequences.

Contact region by pressing depth, arc-length flattening on the platen, smooth elastic distortion, 500 ppi.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from core.errors import InputError
from core.image import MM_PER_INCH
from core.minutia import direction_from_vector
from core.pose import Pose, rotation_from_euler
from core.phantom.conditions import ConditionFields, ContactConditions
from core.phantom.elastic import DEFAULT_ELASTIC, ElasticParams, press
from core.phantom.scan import splat_samples
from core.phantom.surface import FingerSurface

__all__ = ["ContactImpression", "ContactSequence", "ElasticDistortion", "depth_from_pressure",
           "simulate_contact", "simulate_rolling", "CONTACT_PPI", "sampled_indices",
           "CONTACT_MODELS"]

CONTACT_PPI = 500.0
#: Pressing depth at pressure 1.0, mm (an index finger then makes about 150-250 mm^2 of contact).
DEPTH_AT_UNIT_PRESSURE_MM = 1.7
#: Extra relative pressure at the ends of a roll: operators press harder as the finger rolls onto
#: its more curved sides (curvature radius ~0.64 of the half-width there, ~1.25 on the pad), which
#: keeps the rolled print's width even; the pressure grows as (roll / amplitude)^2.
ROLL_SIDE_GAIN = 0.4
#: Contact models: "arclength" (the default: contact within the pressing depth, flattened by
#: arc-length integration) and "elastic" (core.phantom.elastic: membrane on a Pasternak
#: foundation, in-plane elasticity, friction-limited slip).
CONTACT_MODELS = ("arclength", "elastic")
_BAND_MM = 1.2           # samples this far beyond the pressing depth are kept for the maps
#: Gap (mm) below which a point of the elastic model's solution counts as touching.
_ELASTIC_GAP_TOL_MM = 0.003
_EPS_MM = 0.02           # finite-difference step in skin coordinates, mm


def depth_from_pressure(pressure: float) -> float:
    """Pressing depth (mm) for a relative pressure (1.0 = normal): ``1.7 * pressure ** 0.7``.

    Clipped to [0.3, 2.5] mm.
    """
    if not (np.isfinite(pressure) and pressure > 0):
        raise InputError(f"pressure must be a positive number, got {pressure!r}")
    return float(np.clip(DEPTH_AT_UNIT_PRESSURE_MM * pressure ** 0.7, 0.3, 2.5))


def sampled_indices(n_frames: int, n_sampled: int = 8) -> np.ndarray:
    """Frames sampled uniformly from a sequence, by the recorder's rounding rule
    (:func:`core.session_manifest.uniform_indices`, one rule for both)."""
    from core.session_manifest import uniform_indices
    return np.array(uniform_indices(n_frames, n_sampled), dtype=np.int64)


@dataclass(frozen=True, eq=False)
class ElasticDistortion:
    """A smooth random in-plane displacement of the flattened impression, growing toward the edge.

    ``D(p) = amplitude_mm * min(|p - c| / radius_mm, 1.3)^2 * sum_m a_m sin(k_m . (p - c) + phi_m)``
    per component, with a few low-frequency modes (wavelengths 10-30 mm), plus ``drift`` that
    shifts the phases over a sequence.

    Attributes
    ----------
    amplitude_mm : displacement scale at ``radius_mm`` from the first-contact point, mm.
    radius_mm : normalising radius, mm.
    wavevectors : (2, K, 2) per component and mode, radians per mm.
    phases : (2, K) radians.
    weights : (2, K) mode weights (sum of squares 1 per component).
    drift : (2, K) phase change over a whole sequence, radians.
    """

    amplitude_mm: float
    radius_mm: float
    wavevectors: np.ndarray
    phases: np.ndarray
    weights: np.ndarray
    drift: np.ndarray

    @classmethod
    def random(cls, rng: np.random.Generator, *, amplitude_mm: float | None = None,
               radius_mm: float = 7.0, n_modes: int = 3) -> "ElasticDistortion":
        """Draw a field; amplitude default random in [0.06, 0.16] mm (strains up to about 10 %)."""
        amp = float(rng.uniform(0.06, 0.16)) if amplitude_mm is None else float(amplitude_mm)
        lam = rng.uniform(10.0, 30.0, (2, n_modes))
        ang = rng.uniform(0.0, 2 * np.pi, (2, n_modes))
        kv = np.stack([np.cos(ang), np.sin(ang)], axis=-1) * (2 * np.pi / lam)[..., None]
        wts = rng.normal(size=(2, n_modes))
        wts /= np.linalg.norm(wts, axis=1, keepdims=True)
        return cls(amp, float(radius_mm), kv, rng.uniform(0.0, 2 * np.pi, (2, n_modes)), wts,
                   rng.uniform(-1.0, 1.0, (2, n_modes)))

    def __call__(self, x: np.ndarray, y: np.ndarray, centre: tuple[float, float],
                 t: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Displacement (dx, dy) in mm at platen points (x, y) mm; ``t`` in [0, 1] along a sequence."""
        px, py = x - centre[0], y - centre[1]
        rho = np.minimum(np.hypot(px, py) / self.radius_mm, 1.3)
        env = self.amplitude_mm * rho * rho
        out = []
        for c in range(2):
            ph = self.phases[c] + self.drift[c] * t
            arg = px[..., None] * self.wavevectors[c, :, 0] + py[..., None] * self.wavevectors[c, :, 1] + ph
            field = np.sin(arg) @ self.weights[c] - np.sin(ph) @ self.weights[c]
            out.append(env * field)
        return out[0], out[1]


@dataclass(frozen=True, eq=False)
class ContactImpression:
    """One simulated FTIR contact impression.

    The platen frame: the sensor looks along -z (it sees the pad as the pose convention says:
    tip up the image for yaw 0, not mirrored); the platen is the plane z = 0, its origin at the
    image centre; pixel (col, row) is at ``x = (col - (W - 1) / 2) * pix``,
    ``y = ((H - 1) / 2 - row) * pix`` with ``pix = 25.4 / 500`` mm. The pose places the
    undeformed finger with its first-contact point on the platen (z = 0); the surface points
    within ``depth_mm`` of the platen are in contact and are flattened onto it, up to the distal
    crease (the end of the ridged skin toward the base, where the modelled segment ends).

    Attributes
    ----------
    image : (H, W) uint8, dark ridges on a light background.
    mask : (H, W) bool contact region.
    pose : Pose finger -> platen (undeformed finger, first contact at z = 0).
    uw : (H, W, 2) float32 skin coordinates (u, w) mm of the skin at each pixel, NaN outside the
        contact region; None when not kept.
    minutiae_px : (M, 2) float64 (col, row) of the true minutiae (NaN when they map nowhere).
    minutiae_direction : (M,) radians, core.minutia convention in this image (NaN when unmapped).
    minutiae_inside : (M,) bool, the minutia is inside the contact region of this image.
    area_mm2 : contact area, mm^2.
    depth_mm : pressing depth, mm.
    first_contact_uw : (2,) skin coordinates of the first-contact point, mm.
    first_contact_px : (2,) (col, row) of the first-contact point in the image.
    """

    image: np.ndarray
    mask: np.ndarray
    pose: Pose
    uw: np.ndarray | None
    minutiae_px: np.ndarray
    minutiae_direction: np.ndarray
    minutiae_inside: np.ndarray
    area_mm2: float
    depth_mm: float
    first_contact_uw: np.ndarray
    first_contact_px: np.ndarray


@dataclass(frozen=True, eq=False)
class ContactSequence:
    """A simulated rolling sequence on the FTIR sensor (see :class:`ContactImpression` for frames).

    Attributes
    ----------
    frames : (F, H, W) uint8 images.
    masks : (F, H, W) bool contact regions.
    poses : tuple of F Poses finger -> platen.
    roll_deg, pitch_deg, yaw_deg : (F,) the poses' angles, degrees.
    sampled : (8,) int64 indices of the uniformly sampled frames.
    minutiae_px : (F, M, 2) float64 (col, row) of the true minutiae per frame.
    minutiae_direction : (F, M) radians per frame.
    minutiae_inside : (F, M) bool per frame.
    uw_maps : dict frame index -> (H, W, 2) float32 skin coordinates (u, w), NaN outside contact;
        at least for the sampled frames.
    area_mm2 : (F,) contact areas, mm^2.
    depth_mm : (F,) pressing depths, mm.
    pressure : the nominal relative pressure.
    first_contact_uw : (F, 2) skin coordinates of each frame's first-contact point, mm.
    first_contact_px : (F, 2) (col, row) of each frame's first-contact point.
    ppi : 500.
    """

    frames: np.ndarray
    masks: np.ndarray
    poses: tuple
    roll_deg: np.ndarray
    pitch_deg: np.ndarray
    yaw_deg: np.ndarray
    sampled: np.ndarray
    minutiae_px: np.ndarray
    minutiae_direction: np.ndarray
    minutiae_inside: np.ndarray
    uw_maps: dict
    area_mm2: np.ndarray
    depth_mm: np.ndarray
    pressure: float
    first_contact_uw: np.ndarray
    first_contact_px: np.ndarray
    ppi: float = CONTACT_PPI

    def impression(self, i: int) -> ContactImpression:
        """Frame ``i`` as a :class:`ContactImpression` (``uw`` is None unless it was kept)."""
        i = int(i)
        if not 0 <= i < len(self.frames):
            raise InputError(f"frame {i} is not in this {len(self.frames)}-frame sequence")
        return ContactImpression(self.frames[i], self.masks[i], self.poses[i], self.uw_maps.get(i),
                                 self.minutiae_px[i], self.minutiae_direction[i], self.minutiae_inside[i],
                                 float(self.area_mm2[i]), float(self.depth_mm[i]),
                                 self.first_contact_uw[i], self.first_contact_px[i])


def _bilinear(arr: np.ndarray, col: np.ndarray, row: np.ndarray) -> np.ndarray:
    return ndimage.map_coordinates(arr, [row.ravel(), col.ravel()], order=1, mode="nearest").reshape(col.shape)


class _ContactModel:
    """Shared state of the contact simulation of one finger (coarse samples, minutiae)."""

    def __init__(self, surface: FingerSurface, size_px: tuple[int, int], coarse_mm: float) -> None:
        self.surface = surface
        self.h, self.w = size_px
        self.pix = MM_PER_INCH / CONTACT_PPI
        self.g = 4.0 * self.pix        # grid of the flattening maps (slopes are smooth)
        self.gh, self.gw = (self.h + 3) // 4 + 6, (self.w + 3) // 4 + 6
        self.coarse = coarse_mm
        smp = surface.sample(coarse_mm, theta_range=(-2.6, 2.6))
        self.su, self.sw = smp.u, smp.w
        self.base = smp.points - smp.relief[:, None] * smp.normals
        self.normals, self.t_u, self.t_w = smp.normals, smp.t_u, smp.t_w
        self.minutiae = surface.minutiae_3d()
        #: the distal crease: skin beyond the ridged region (toward the base) does not print
        self.w_crease = float(surface.pattern.w_range_mm[1]) - surface.fade_mm

    # platen mm <-> image pixels / map grid
    def to_px(self, x, y):
        return x / self.pix + 0.5 * (self.w - 1), 0.5 * (self.h - 1) - y / self.pix

    def to_grid(self, x, y):
        return x / self.g + 0.5 * (self.gw - 1), 0.5 * (self.gh - 1) - y / self.g

    def first_contact(self, rot: np.ndarray) -> tuple[float, float]:
        """Skin coordinates of the surface point nearest to the platen (largest z) at a rotation."""
        z = self.base @ rot[2]
        facing = self.normals @ rot[2] > 0
        i = int(np.argmax(np.where(facing, z, -np.inf)))
        u, w = float(self.su[i]), float(self.sw[i])
        for _ in range(4):   # Newton on grad z = 0
            uu = np.array([u, u + _EPS_MM, u])
            ww = np.array([w, w, w + _EPS_MM])
            fr = self.surface.frame(uu, ww)
            g = np.stack([fr.t_u @ rot[2], fr.t_w @ rot[2]], axis=1)
            hess = (g[1:] - g[0]).T / _EPS_MM
            hess = 0.5 * (hess + hess.T)
            try:
                step = -np.linalg.solve(hess, g[0])
            except np.linalg.LinAlgError:
                break
            step *= min(1.0, 0.5 / max(np.linalg.norm(step), 1e-12))
            u, w = u + step[0], w + step[1]
            if np.linalg.norm(step) < 1e-6:
                break
        return u, w

    def _elastic_maps(self, pts: np.ndarray, nrm: np.ndarray, cell: np.ndarray, cnt: np.ndarray,
                      depth_mm: float, params: ElasticParams):
        """Flattening maps of the elastic model on the map grid.

        The undeformed surface's height and slopes (cell means of the samples, gaps filled by
        normalised blurring) are averaged onto a grid of twice the pitch, pressed
        (:func:`core.phantom.elastic.press`) and the solution interpolated back.

        Returns
        -------
        xmap, ymap : (gh, gw) platen position (mm) of the skin over each map node;
        gap : (gh, gw) mm (>= 0 in contact); pressure : (gh, gw) in [0, 1].
        """
        ncell = self.gh * self.gw
        nz = nrm[:, 2]
        sums = [np.bincount(cell, v, ncell).reshape(self.gh, self.gw)
                for v in (pts[:, 2], -nrm[:, 0] / nz, -nrm[:, 1] / nz)]
        cb = cv2.GaussianBlur(cnt, (0, 0), 0.7)
        have = cb > 0.3
        fields = [np.where(have, cv2.GaussianBlur(v, (0, 0), 0.7) / np.maximum(cb, 1e-9), np.nan)
                  for v in sums]
        # 2 x 2 block means onto the solver grid (pitch 2 g)
        h2, w2 = self.gh // 2, self.gw // 2

        def down(a):
            b = a[:2 * h2, :2 * w2].reshape(h2, 2, w2, 2)
            return np.nanmean(b, axis=(1, 3))

        with warnings.catch_warnings():       # all-NaN blocks off the surface stay NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            z, sx, sy = (down(f) for f in fields)
        z = np.where(np.isfinite(z) & np.isfinite(sx) & np.isfinite(sy), z, np.nan)
        sol = press(z, sx, sy, 2.0 * self.g, depth_mm, params)
        size = (2 * w2, 2 * h2)

        def up(a):
            full = np.zeros((self.gh, self.gw))
            full[:2 * h2, :2 * w2] = cv2.resize(a.astype(np.float64), size, interpolation=cv2.INTER_LINEAR)
            if self.gh > 2 * h2:
                full[2 * h2:] = full[2 * h2 - 1]
            if self.gw > 2 * w2:
                full[:, 2 * w2:] = full[:, 2 * w2 - 1:2 * w2]
            return full

        gap = up(np.nan_to_num(sol.gap, nan=-10.0))
        cols, rows = np.meshgrid(np.arange(self.gw, dtype=np.float64), np.arange(self.gh, dtype=np.float64))
        xg = (cols - 0.5 * (self.gw - 1)) * self.g
        yg = (0.5 * (self.gh - 1) - rows) * self.g
        return xg + up(sol.ux), yg + up(sol.uy), gap, up(sol.pressure)

    def render(self, rot: np.ndarray, place_xy: tuple[float, float], depth_mm: float,
               distortion: ElasticDistortion, t_seq: float, rng: np.random.Generator, *,
               keep_uw: bool, style: dict, first_uw: tuple[float, float] | None = None,
               conditions: ConditionFields | None = None, model: str = "arclength",
               elastic: ElasticParams = DEFAULT_ELASTIC) -> ContactImpression:
        """One impression at rotation ``rot`` with the first contact placed at ``place_xy`` (mm).

        Steps: (1) slopes of the undeformed finger over a 0.2 mm platen grid and arc-length maps
        integrated along rows and columns from the first-contact point (the paper's
        nonparametric unwrapping, Eqs. (u_int), (v_int), applied to the finger's depth over the
        platen), plus the elastic distortion; (2) surface samples mapped through them and
        splatted into the 500 ppi image, giving per-pixel (u, w) and depth; (3) ink where ridge
        crests touch within the pressing depth; (4) the true minutiae through the same maps.
        With ``model="elastic"`` step (1) is the elastic press (:func:`core.phantom.elastic.press`)
        and contact and pressure in (2)-(4) come from its solution; ``conditions`` change the
        ink and the image (core.phantom.conditions).
        """
        surf = self.surface
        uc, wc = self.first_contact(rot) if first_uw is None else first_uw
        bc = surf.point_at(uc, wc, with_relief=False)
        trans = np.array([place_xy[0], place_xy[1], 0.0]) - rot @ bc
        pose = Pose(rot, trans)
        z = self.base @ rot[2] + trans[2]
        nz = self.normals @ rot[2]
        sel = np.flatnonzero((nz > 0.05) & (z >= -depth_mm - _BAND_MM))
        pts = self.base[sel] @ rot.T + trans
        t_u, t_w = self.t_u[sel], self.t_w[sel]
        nrm = self.normals[sel] @ rot.T

        # 1. slopes of the undeformed finger over the map grid (cell means of the samples'
        #    tangent-plane slopes, gaps filled by normalised blurring), and the arc-length maps
        gcol, grow = self.to_grid(pts[:, 0], pts[:, 1])
        ic, ir = np.rint(gcol).astype(np.int64), np.rint(grow).astype(np.int64)
        inb = (ic >= 0) & (ic < self.gw) & (ir >= 0) & (ir < self.gh)
        cell = ir[inb] * self.gw + ic[inb]
        ncell = self.gh * self.gw
        cnt = np.bincount(cell, minlength=ncell).reshape(self.gh, self.gw).astype(np.float64)
        if model == "elastic":
            xmap, ymap, gap_map, q_map = self._elastic_maps(pts[inb], nrm[inb], cell, cnt,
                                                            depth_mm, elastic)
        else:
            nz_ = nrm[inb, 2]
            stretch_x = np.sqrt(1.0 + (nrm[inb, 0] / nz_) ** 2)
            stretch_y = np.sqrt(1.0 + (nrm[inb, 1] / nz_) ** 2)
            ax = np.bincount(cell, stretch_x - 1.0, ncell).reshape(self.gh, self.gw)
            ay = np.bincount(cell, stretch_y - 1.0, ncell).reshape(self.gh, self.gw)
            cb = cv2.GaussianBlur(cnt, (0, 0), 0.7)
            wgt = np.maximum(cb, 1e-9)
            sx = 1.0 + np.minimum(np.where(cb > 1e-3, cv2.GaussianBlur(ax, (0, 0), 0.7) / wgt, 0.0), 2.0)
            sy = 1.0 + np.minimum(np.where(cb > 1e-3, cv2.GaussianBlur(ay, (0, 0), 0.7) / wgt, 0.0), 2.0)
            fx = np.concatenate([np.zeros((self.gh, 1)), np.cumsum(0.5 * (sx[:, 1:] + sx[:, :-1]), axis=1)],
                                axis=1)
            fy = np.concatenate([np.zeros((1, self.gw)), np.cumsum(0.5 * (sy[1:] + sy[:-1]), axis=0)], axis=0)
            cf, rf = self.to_grid(np.array(place_xy[0]), np.array(place_xy[1]))
            cf, rf = float(np.clip(cf, 0, self.gw - 2)), float(np.clip(rf, 0, self.gh - 2))
            j0, a0 = int(cf), cf - int(cf)
            i0, b0 = int(rf), rf - int(rf)
            fx_c = fx[:, j0] * (1 - a0) + fx[:, j0 + 1] * a0
            fy_c = fy[i0] * (1 - b0) + fy[i0 + 1] * b0
            xmap = place_xy[0] + self.g * (fx - fx_c[:, None])
            ymap = place_xy[1] - self.g * (fy - fy_c[None, :])
        dx, dy = distortion(xmap, ymap, place_xy, t_seq)      # smooth: sampled on the map grid
        xmap, ymap = xmap + dx, ymap + dy

        def forward(u, w):
            """Skin (u, w) -> image (col, row), depth z (mm), base normal z (undeformed) and
            map-grid position (col, row) of the undeformed point."""
            fr = surf.frame(u, w)
            p = fr.points @ rot.T + trans
            c, r = self.to_grid(p[..., 0], p[..., 1])
            oc, orow = self.to_px(_bilinear(xmap, c, r), _bilinear(ymap, c, r))
            return oc, orow, p[..., 2], fr.normals @ rot[2], c, r

        # 2. splat the samples at their flattened, distorted positions into the image
        near = np.flatnonzero(pts[:, 2] >= -depth_mm - 2.0 * self.coarse)
        sel = sel[near]
        su, sw = self.su[sel], self.sw[sel]
        u3 = np.stack([su, su + _EPS_MM, su])
        w3 = np.stack([sw, sw, sw + _EPS_MM])
        oc, orow, oz, _, ogc, ogr = forward(u3, w3)
        ojac = np.empty((len(sel), 2, 2))
        ojac[:, 0, 0], ojac[:, 1, 0] = (oc[1] - oc[0]) / _EPS_MM, (orow[1] - orow[0]) / _EPS_MM
        ojac[:, 0, 1], ojac[:, 1, 1] = (oc[2] - oc[0]) / _EPS_MM, (orow[2] - orow[0]) / _EPS_MM
        spread = np.percentile(np.linalg.norm(ojac, axis=1).max(axis=1), 99) if len(sel) else 1.0
        radius = max(1.0, 0.8 * self.coarse * spread)
        ospl = splat_samples(oc[0], orow[0], oz[0], ojac, su, sw, (self.h, self.w), radius,
                             depth_tol=0.3, max_step_mm=1.5 * self.coarse)
        wi = ospl.index
        u_px, w_px = ospl.u, ospl.w
        dzu = (oz[1] - oz[0])[wi] / _EPS_MM
        dzw = (oz[2] - oz[0])[wi] / _EPS_MM
        z_px = oz[0][wi] + dzu * (u_px - su[wi]) + dzw * (w_px - sw[wi])
        if model == "elastic":
            gcol = ogc[0][wi] + (ogc[1] - ogc[0])[wi] / _EPS_MM * (u_px - su[wi]) \
                + (ogc[2] - ogc[0])[wi] / _EPS_MM * (w_px - sw[wi])
            grow_ = ogr[0][wi] + (ogr[1] - ogr[0])[wi] / _EPS_MM * (u_px - su[wi]) \
                + (ogr[2] - ogr[0])[wi] / _EPS_MM * (w_px - sw[wi])
            touching = _bilinear(gap_map, gcol, grow_) >= -_ELASTIC_GAP_TOL_MM
            q_px = np.clip(_bilinear(q_map, gcol, grow_), 0.0, 1.0)
        else:
            touching = z_px >= -depth_mm
        contact = touching & surf.on_surface(u_px, w_px) & (w_px <= self.w_crease)
        mask = np.zeros((self.h, self.w), bool)
        flat = ospl.pixels
        mask.ravel()[flat[contact]] = True

        # 3. ridge contact: crests touch, thinner where pressure falls toward the boundary
        if model == "elastic":
            q = q_px[contact]
        else:
            q = np.clip((z_px + depth_mm) / depth_mm, 0.0, 1.0)[contact]
        prof = surf.ridge_profile(u_px[contact], w_px[contact])
        thr = style["edge_threshold"] - (style["edge_threshold"] - style["centre_threshold"]) * q ** 0.75
        if conditions is not None:
            thr = thr + conditions.threshold_shift()
        ink = np.clip((prof - thr) / style["softness"] + 0.5, 0.0, 1.0)
        ink = ink * ink * (3 - 2 * ink) * np.clip(q / 0.04, 0.0, 1.0)
        ink *= _moisture(style, u_px[contact], w_px[contact])
        if conditions is not None:
            ink = conditions.ink(ink, u_px[contact], w_px[contact])
        img = (style["background"] * style["illumination"]).ravel()
        img[flat[contact]] -= (img[flat[contact]] - style["ridge"]) * ink
        img = img.reshape(self.h, self.w)
        blur = style["blur_px"]
        if conditions is not None:
            img = conditions.image(img, style["background"], style["ridge"])
            blur = blur + conditions.blur_gain()
        img = cv2.GaussianBlur(img, (0, 0), blur)
        img += np.float32(style["noise"]) * rng.standard_normal(img.shape, dtype=np.float32)
        if conditions is not None:
            img = conditions.add_noise(img)
        image = np.clip(np.rint(img), 0, 255).astype(np.uint8)

        uw = None
        if keep_uw:
            uw = np.full((self.h * self.w, 2), np.nan, np.float32)
            uw[flat[contact], 0] = u_px[contact]
            uw[flat[contact], 1] = w_px[contact]
            uw = uw.reshape(self.h, self.w, 2)

        # 4. the true minutiae in this image
        m = self.minutiae
        if len(m):
            d = m.direction_2d
            uu = np.stack([m.u, m.u + _EPS_MM * np.cos(d)])
            ww = np.stack([m.w, m.w - _EPS_MM * np.sin(d)])
            mc, mr, mz, mnz, mgc, mgr = forward(uu, ww)
            mpx = np.stack([mc[0], mr[0]], axis=1)
            mdir = direction_from_vector(mc[1] - mc[0], mr[1] - mr[0])
            ic, ir = np.rint(mc[0]).astype(np.int64), np.rint(mr[0]).astype(np.int64)
            inb = (ic >= 0) & (ic < self.w) & (ir >= 0) & (ir < self.h)
            if model == "elastic":
                touching = _bilinear(gap_map, mgc[0], mgr[0]) >= -_ELASTIC_GAP_TOL_MM
            else:
                touching = mz[0] >= -depth_mm
            inside = inb & touching & (mnz[0] > 0) & (m.w <= self.w_crease)
            inside[inb] &= mask[ir[inb], ic[inb]]
        else:
            mpx, mdir, inside = np.zeros((0, 2)), np.zeros(0), np.zeros(0, bool)
        fc = self.to_px(np.array(place_xy[0]), np.array(place_xy[1]))
        return ContactImpression(image, mask, pose, uw, mpx, mdir, inside,
                                 float(mask.sum() * self.pix ** 2), float(depth_mm),
                                 np.array([uc, wc]), np.array([float(fc[0]), float(fc[1])]))


_MOISTURE_CELL_MM = 0.4


def _style(rng: np.random.Generator, size_px: tuple[int, int]) -> dict:
    """Ink style of a sensor session: levels, ridge widths, blur, noise, uneven illumination of
    the prism (tilt +-4 %, vignetting 2-6 %) and a skin-tied moisture field (ink strength
    0.7-1.0 on 0.4 mm cells of the skin, smooth)."""
    field = cv2.GaussianBlur(rng.normal(0.0, 1.0, (96, 96)).astype(np.float32), (0, 0), 1.5)
    field = (field - field.min()) / max(float(np.ptp(field)), 1e-6)
    h, w = size_px
    yn, xn = np.meshgrid(np.linspace(-1, 1, h, dtype=np.float32), np.linspace(-1, 1, w, dtype=np.float32),
                         indexing="ij")
    tx, ty = rng.uniform(-0.04, 0.04, 2)
    illum = 1.0 + tx * xn + ty * yn - rng.uniform(0.02, 0.06) * (xn * xn + yn * yn)
    return {"background": rng.uniform(200.0, 228.0), "ridge": rng.uniform(30.0, 75.0),
            "illumination": illum.astype(np.float32),
            "edge_threshold": rng.uniform(0.78, 0.86), "centre_threshold": rng.uniform(0.28, 0.38),
            "softness": 0.16, "blur_px": rng.uniform(0.5, 0.8), "noise": rng.uniform(3.0, 6.0),
            "moisture": 0.7 + 0.3 * field}


def _moisture(style: dict, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Ink strength at skin points from the style's moisture field (cells from u = -19.2 mm, w = 0)."""
    f = style["moisture"]
    col = np.clip((u + 0.5 * f.shape[1] * _MOISTURE_CELL_MM) / _MOISTURE_CELL_MM, 0, f.shape[1] - 1)
    row = np.clip(w / _MOISTURE_CELL_MM, 0, f.shape[0] - 1)
    return ndimage.map_coordinates(f, [row, col], order=1, mode="nearest")


def _placement_offset(model: _ContactModel, rot: np.ndarray, depth_mm: float) -> np.ndarray:
    """(x, y) of the contact centroid relative to the first-contact point, mm (undeformed)."""
    uc, wc = model.first_contact(rot)
    bc = model.surface.point_at(uc, wc, with_relief=False) @ rot.T
    z = model.base @ rot[2] - bc[2]
    sel = (z >= -depth_mm) & (model.normals @ rot[2] > 0)
    if not np.any(sel):
        return np.zeros(2)
    return (model.base[sel] @ rot[:2].T).mean(axis=0) - bc[:2]


def simulate_contact(surface: FingerSurface, rng: np.random.Generator, *, roll_deg: float = 0.0,
                     pitch_deg: float = 8.0, yaw_deg: float = 0.0, pressure: float = 1.0,
                     size_px: tuple[int, int] = (640, 640), coarse_spacing_mm: float = 0.12,
                     keep_uw: bool = True, conditions: ContactConditions | None = None,
                     contact_model: str = "arclength",
                     elastic: ElasticParams = DEFAULT_ELASTIC) -> ContactImpression:
    """One FTIR impression of the finger pressed at a pose, its contact region centred on the platen.

    Parameters
    ----------
    surface : FingerSurface.
    rng : numpy Generator (distortion, ink style, noise).
    roll_deg, pitch_deg, yaw_deg : pose angles (core.pose convention), degrees. Pitch should
        exceed the shape's taper angle (a few degrees) so that the distal pad touches first.
    pressure : relative pressure (1.0 normal); pressing depth from :func:`depth_from_pressure`.
    size_px : (H, W) of the platen image at 500 ppi.
    coarse_spacing_mm : pitch of the surface samples that are splatted, mm.
    keep_uw : keep the per-pixel (u, w) map.
    conditions : skin and sensor conditions (core.phantom.conditions); None: the default
        impression (the same bytes as without the option).
    contact_model : "arclength" (default) or "elastic" (core.phantom.elastic).
    elastic : parameters of the elastic model.

    Returns
    -------
    ContactImpression
    """
    _check_model(contact_model)
    if conditions is not None:
        pressure = pressure * conditions.pressure_scale
    depth = depth_from_pressure(pressure)
    model = _ContactModel(surface, size_px, coarse_spacing_mm)
    rot = rotation_from_euler(*np.radians([roll_deg, pitch_deg, yaw_deg]))
    off = _placement_offset(model, rot, depth)
    dist = ElasticDistortion.random(rng)
    fields = None if conditions is None else ConditionFields(conditions, size_px)
    return model.render(rot, (float(-off[0]), float(-off[1])), depth, dist, 0.0, rng,
                        keep_uw=keep_uw, style=_style(rng, size_px), conditions=fields,
                        model=contact_model, elastic=elastic)


def _check_model(name: str) -> None:
    if name not in CONTACT_MODELS:
        raise InputError(f"unknown contact model {name!r}; use one of {CONTACT_MODELS}")


def simulate_rolling(surface: FingerSurface, rng: np.random.Generator, *, n_frames: int = 80,
                     pressure: float = 1.0, amplitude_deg: float | None = None,
                     pitch_deg: float | None = None, yaw_deg: float | None = None,
                     size_px: tuple[int, int] = (640, 640), coarse_spacing_mm: float = 0.12,
                     n_sampled: int = 8, keep_all_uw: bool = False,
                     conditions: ContactConditions | None = None, contact_model: str = "arclength",
                     elastic: ElasticParams = DEFAULT_ELASTIC) -> ContactSequence:
    """A rolling sequence: roll sweeping from -A to +A, the contact rolling across the platen.

    The finger rolls without slipping: at roll phi the first-contact point (skin coordinates
    ``(u_c, w_c)``) is placed at ``x0 + u_c (cos yaw, sin yaw)`` on the platen, so the contact
    region travels across the platen as a rolled finger's does (to -x for increasing roll) and a
    skin point lands at about the same place in every frame. Pitch and yaw drift by up to
    +-1 deg, pressure by +-8 % over the sequence; the elastic distortion's phases drift too. The
    pressure rises toward the ends of the roll by ``1 + ROLL_SIDE_GAIN (roll / A)^2``.

    Parameters
    ----------
    surface : FingerSurface.
    rng : numpy Generator.
    n_frames : number of frames (60-120 in the full profile).
    pressure : nominal relative pressure.
    amplitude_deg : A, default random in [40, 60].
    pitch_deg : default random in [5, 11]; yaw_deg : default random in [-6, 6].
    size_px : (H, W) of the platen image.
    coarse_spacing_mm : pitch of the splatted surface samples, mm.
    n_sampled : frames sampled uniformly (:func:`sampled_indices`).
    keep_all_uw : keep the per-pixel (u, w) maps of every frame (else of the sampled ones).
    conditions : skin and sensor conditions of the session (core.phantom.conditions; their
        random fields come from ``conditions.seed``, so poses and distortion stay those of the
        default sequence); None: the default sequence, byte for byte.
    contact_model : "arclength" (default) or "elastic" (core.phantom.elastic).
    elastic : parameters of the elastic model.

    Returns
    -------
    ContactSequence (``pressure`` is the nominal pressure, before ``conditions.pressure_scale``)
    """
    _check_model(contact_model)
    if not (2 <= int(n_frames) <= 1000):
        raise InputError(f"n_frames must be in [2, 1000], got {n_frames!r}")
    n_frames = int(n_frames)
    amp = float(rng.uniform(40.0, 60.0)) if amplitude_deg is None else float(amplitude_deg)
    pitch0 = float(rng.uniform(5.0, 11.0)) if pitch_deg is None else float(pitch_deg)
    yaw0 = float(rng.uniform(-6.0, 6.0)) if yaw_deg is None else float(yaw_deg)
    drift = rng.uniform(-1.0, 1.0, 3)
    x_jit, y_jit = rng.uniform(-1.0, 1.0, 2)
    dist = ElasticDistortion.random(rng)
    style = _style(rng, size_px)
    noise_rng = np.random.default_rng(rng.integers(0, 2 ** 63))
    model = _ContactModel(surface, size_px, coarse_spacing_mm)
    nominal = pressure
    fields = None
    if conditions is not None:
        pressure = pressure * conditions.pressure_scale
        fields = ConditionFields(conditions, size_px)
    depth0 = depth_from_pressure(pressure)
    off = _placement_offset(model, rotation_from_euler(0.0, np.radians(pitch0), np.radians(yaw0)), depth0)
    sampled = sampled_indices(n_frames, n_sampled)
    keep = set(range(n_frames)) if keep_all_uw else set(int(i) for i in sampled)

    frames, masks, poses, uw_maps = [], [], [], {}
    rolls, pitches, yaws, areas, depths, mpx, mdir, mins, fcu, fcp = [], [], [], [], [], [], [], [], [], []
    ts = np.linspace(0.0, 1.0, n_frames)
    for i, t in enumerate(ts):   # loop over frames
        roll = -amp + 2.0 * amp * t
        pitch = pitch0 + drift[0] * np.sin(np.pi * t)
        yaw = yaw0 + drift[1] * np.sin(np.pi * t)
        rot = rotation_from_euler(*np.radians([roll, pitch, yaw]))
        uc, wc = model.first_contact(rot)
        ca, sa = np.cos(np.radians(yaw)), np.sin(np.radians(yaw))
        place = (x_jit - off[0] + uc * ca, y_jit - off[1] + uc * sa)
        side = (roll / amp) ** 2 if amp > 0 else 0.0
        depth = depth_from_pressure(pressure * (1.0 + ROLL_SIDE_GAIN * side)
                                    * (1.0 + 0.08 * drift[2] * np.sin(np.pi * t)))
        imp = model.render(rot, place, depth, dist, float(t), noise_rng, keep_uw=i in keep, style=style,
                           first_uw=(uc, wc), conditions=fields, model=contact_model, elastic=elastic)
        fcu.append(imp.first_contact_uw)
        fcp.append(imp.first_contact_px)
        frames.append(imp.image)
        masks.append(imp.mask)
        poses.append(imp.pose)
        if imp.uw is not None:
            uw_maps[i] = imp.uw
        rolls.append(roll)
        pitches.append(pitch)
        yaws.append(yaw)
        areas.append(imp.area_mm2)
        depths.append(depth)
        mpx.append(imp.minutiae_px)
        mdir.append(imp.minutiae_direction)
        mins.append(imp.minutiae_inside)
    return ContactSequence(np.stack(frames), np.stack(masks), tuple(poses), np.array(rolls),
                           np.array(pitches), np.array(yaws), sampled, np.stack(mpx), np.stack(mdir),
                           np.stack(mins), uw_maps, np.array(areas), np.array(depths), float(nominal),
                           np.stack(fcu), np.stack(fcp))
