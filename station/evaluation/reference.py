"""``fpstation eval reference``: agreement of our minutiae with another extractor's templates.

For every image with a reference ISO/ANSI template of the same name, precision and recall of our
minutiae against the template's (within a distance and an angle, one to one), in each candidate
coordinate frame of the template; a refined frame shows how much of the disagreement is frame.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from core.errors import InputError
from core.image import ImageModality
from core.io.image_io import read_image
from core.minutia import angle_difference, direction_from_vector, direction_vector, \
    minutiae_to_array
from station.evaluation.extract import TOLERANCE_DEG, TOLERANCE_PX, count_matches

NAME = "reference"
#: Real data: no --seed, --n, --kind (see station.evaluation).
PHANTOMS = False
HELP = "precision and recall of our minutiae against reference templates (e.g. SecuGen's)"
#: Image suffixes looked for next to each template's name.
IMAGE_SUFFIXES = (".tif", ".tiff", ".png", ".bmp")
#: The candidate frames of a template made on a W x H image (template frame tw x th).
FRAMES = ("as-is", "rescale", "centred")


def add_arguments(parser) -> None:
    parser.add_argument("--images", required=True, help="folder of finger images (NAME.tif)")
    parser.add_argument("--templates", required=True,
                        help="folder of reference templates (NAME.iso / NAME.ansi / ...)")
    parser.add_argument("--ppi", type=float, default=500.0,
                        help="image resolution when the files store none (500; DB2_B: 569)")
    parser.add_argument("--tolerance-px", type=float, default=TOLERANCE_PX,
                        help=f"position tolerance in image pixels (default {TOLERANCE_PX:g})")
    parser.add_argument("--tolerance-deg", type=float, default=TOLERANCE_DEG,
                        help=f"direction tolerance in degrees (default {TOLERANCE_DEG:g})")


def frame_transform(frame: str, image_wh: tuple[int, int], template_wh: tuple[int, int]) -> np.ndarray:
    """2x3 affine map from a template's coordinates to the image's for a named frame.

    as-is: the same pixels; rescale: each axis stretched from the template's declared size to the
    image's; centred: the image centred in the template's frame (cropped or padded).
    """
    (w, h), (tw, th) = image_wh, template_wh
    if frame == "as-is":
        return np.array([[1.0, 0, 0], [0, 1.0, 0]])
    if frame == "rescale":
        return np.array([[w / tw, 0, 0], [0, h / th, 0]])
    if frame == "centred":
        return np.array([[1.0, 0, (w - tw) / 2], [0, 1.0, (h - th) / 2]])
    raise InputError(f"unknown frame {frame!r}; known: {', '.join(FRAMES)}")


def apply_affine(m: np.ndarray, minutiae: np.ndarray) -> np.ndarray:
    """(N, >=3) x, y, direction mapped by a 2x3 affine (directions follow its linear part)."""
    out = np.array(minutiae, float, copy=True)
    if len(out) == 0:
        return out
    out[:, :2] = minutiae[:, :2] @ m[:, :2].T + m[:, 2]
    v = direction_vector(minutiae[:, 2]) @ m[:, :2].T
    out[:, 2] = direction_from_vector(v[:, 0], v[:, 1])
    return out


def nearest_pairs(found: np.ndarray, ref: np.ndarray, tol_px: float, tol_rad: float):
    """Index pairs (i into found, j into ref) of mutual nearest admissible neighbours."""
    if len(found) == 0 or len(ref) == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    d = np.linalg.norm(found[:, None, :2] - ref[None, :, :2], axis=2)
    d = np.where(angle_difference(found[:, None, 2], ref[None, :, 2]) <= tol_rad, d, np.inf)
    rows = np.arange(len(found))
    j = np.argmin(d, axis=1)
    mutual = (np.argmin(d, axis=0)[j] == rows) & (d[rows, j] <= tol_px)    # inf is never <= tol
    return rows[mutual], j[mutual]


def refine(found: np.ndarray, ref: np.ndarray, start: np.ndarray, tol_px: float, tol_rad: float,
           rounds: int = 3) -> np.ndarray:
    """``start`` followed by a similarity fitted on mutual nearest neighbours (a 2x3 map).

    The similarity is fitted robustly (least median of squares) between the reference mapped
    by the current map and our minutiae, and composed with it, ``rounds`` times.
    """
    m = start
    for _ in range(rounds):
        mapped = apply_affine(m, ref)
        i, j = nearest_pairs(found, mapped, 2 * tol_px, 2 * tol_rad)
        if len(i) < 4:
            break
        fit, _ = cv2.estimateAffinePartial2D(mapped[j, :2].astype(np.float32),
                                             found[i, :2].astype(np.float32), method=cv2.LMEDS)
        if fit is None:
            break
        m = compose(fit.astype(np.float64), m)
    return m


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The 2x3 map ``a`` after ``b``."""
    return np.hstack([a[:, :2] @ b[:, :2], (a[:, :2] @ b[:, 2] + a[:, 2])[:, None]])


def pairs_of(images: Path, templates: Path) -> list[tuple[Path, Path]]:
    """(image, template) pairs with the same stem.

    Raises
    ------
    InputError : a folder is missing, or no template has an image.
    """
    for folder in (images, templates):
        if not folder.is_dir():
            raise InputError(f"{folder}: not a folder")
    by_stem = {p.stem: p for p in images.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES}
    out = [(by_stem[t.stem], t) for t in sorted(templates.iterdir())
           if t.is_file() and t.stem in by_stem]
    if not out:
        raise InputError(f"no template in {templates} has an image of the same name in {images}")
    return out


def run(args, progress) -> dict:
    from core.minutiae import get_extractor
    from core.templates import read_template

    pairs = pairs_of(Path(args.images), Path(args.templates))
    extractor = get_extractor("fpstation", keep_maps=False)
    tol_rad = np.radians(args.tolerance_deg)
    names = FRAMES + ("refined",)
    totals = {f: [0, 0, 0] for f in names}
    transforms = []
    for k, (image_path, template_path) in enumerate(pairs):
        image = read_image(image_path, default_ppi=args.ppi, modality=ImageModality.CONTACT)
        found = minutiae_to_array(extractor.extract(image).minutiae)
        t = read_template(template_path)
        ref = minutiae_to_array(t.views[0].minutiae) if t.views else np.zeros((0, 5))
        h, w = image.shape
        best, best_tp = None, -1
        for frame in FRAMES:
            m = frame_transform(frame, (w, h), (t.width, t.height))
            mapped = apply_affine(m, ref)
            tp = count_matches(found, mapped[:, :2], mapped[:, 2], args.tolerance_px, tol_rad)
            _add(totals[frame], tp, len(found), len(ref))
            if tp > best_tp:
                best, best_tp = m, tp
        m = refine(found, ref, best, args.tolerance_px, tol_rad)
        mapped = apply_affine(m, ref)
        tp = count_matches(found, mapped[:, :2], mapped[:, 2], args.tolerance_px, tol_rad)
        _add(totals["refined"], tp, len(found), len(ref))
        transforms.append(similarity_parameters(m))
        if (k + 1) % 20 == 0 or k + 1 == len(pairs):
            progress(f"compared {k + 1}/{len(pairs)}")
    out: dict = {"images": len(pairs), "tolerance_px": args.tolerance_px,
                 "tolerance_deg": args.tolerance_deg}
    for frame in names:
        tp, nf, nr = totals[frame]
        out[frame] = {"precision": tp / nf if nf else float("nan"),
                      "recall": tp / nr if nr else float("nan"),
                      "matched": tp, "ours": nf, "reference": nr}
    tr = np.array(transforms)
    out["best_frame"] = max(FRAMES, key=lambda f: out[f]["matched"])
    out["refined_median"] = {"scale_x": float(np.median(tr[:, 0])), "scale_y": float(np.median(tr[:, 1])),
                             "rotation_deg": float(np.median(tr[:, 2])),
                             "shift_x_px": float(np.median(tr[:, 3])),
                             "shift_y_px": float(np.median(tr[:, 4]))}
    return out


def similarity_parameters(m: np.ndarray) -> tuple[float, float, float, float, float]:
    """Per-axis scale, rotation (degrees) and shift of a 2x3 map, for reporting."""
    sx = float(np.hypot(m[0, 0], m[1, 0]))
    sy = float(np.hypot(m[0, 1], m[1, 1]))
    rot = float(np.degrees(np.arctan2(m[1, 0], m[0, 0])))
    return sx, sy, rot, float(m[0, 2]), float(m[1, 2])


def _add(total: list, tp: int, found: int, ref: int) -> None:
    total[0] += tp
    total[1] += found
    total[2] += ref
