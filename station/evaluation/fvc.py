"""``fpstation eval fvc``: the FVC verification protocol on a folder of contact prints.

Each image is extracted once; genuine, FVC impostor and cross impostor pairs are then matched.
"""
from __future__ import annotations

import re
import time
from dataclasses import replace
from itertools import combinations
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.image import ImageModality
from core.io.image_io import read_image
from core.minutiae import get_extractor
from core.minutiae.match import DEFAULT_MATCH, match, relaxed_score
from core.minutiae.mcc import build_template, local_similarity
from core.minutiae.metrics import eer, fmr100, fnmr_at_fmr

DET_FMR = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5)

NAME = "fvc"
#: Real data: no --seed, --n, --kind (see station.evaluation).
PHANTOMS = False
HELP = "FVC protocol (EER, FMR100) of the minutiae extractor and MCC matcher on a DB*_B folder"

_NAME_RE = re.compile(r"^(\d+)_(\d+)\.(tif|tiff|png|bmp)$", re.IGNORECASE)


def add_arguments(parser) -> None:
    parser.add_argument("--root", required=True, help="folder of FINGER_IMPRESSION.tif images")
    parser.add_argument("--ppi", type=float, default=500.0,
                        help="sensor resolution when the files store none (500; DB2_B: 569)")
    parser.add_argument("--extractor", default="fpstation", help="extractor name (fpstation)")
    parser.add_argument("--score", choices=["lss-r", "lsa-r"], default="lss-r",
                        help="MCC global score: lss-r (default) or lsa-r; figures of the other "
                             "one are printed under its name")


def fvc_files(root: Path) -> dict[int, list[Path]]:
    """Images of a FVC folder grouped by finger, impressions in order.

    Raises
    ------
    InputError : no FINGER_IMPRESSION image in the folder.
    """
    groups: dict[int, list[tuple[int, Path]]] = {}
    for path in sorted(Path(root).iterdir()) if Path(root).is_dir() else []:
        m = _NAME_RE.match(path.name)
        if m:
            groups.setdefault(int(m.group(1)), []).append((int(m.group(2)), path))
    if not groups:
        raise InputError(f"{root}: no FVC images named FINGER_IMPRESSION.tif in this folder")
    return {f: [p for _, p in sorted(v)] for f, v in sorted(groups.items())}


def protocol_pairs(groups: dict[int, list]):
    """Index pairs of the FVC protocol over images numbered finger by finger.

    Returns
    -------
    genuine : (G, 2) all pairs of impressions of one finger.
    impostor : (I, 2) first impressions of every pair of different fingers.
    cross : (C, 2) every pair of images of different fingers.
    """
    ids, first = [], []
    for finger, paths in groups.items():
        first.append(len(ids))
        ids.extend([finger] * len(paths))
    ids = np.array(ids)
    i, j = np.triu_indices(len(ids), k=1)
    same = ids[i] == ids[j]
    genuine = np.stack([i[same], j[same]], axis=1)
    cross = np.stack([i[~same], j[~same]], axis=1)
    impostor = np.array(list(combinations(first, 2)), dtype=int).reshape(-1, 2)
    return genuine, impostor, cross


def run(args, progress) -> dict:
    """Extract every image once, match the protocol pairs, return the figures.

    Times are wall-clock means (``*_ms_mean``) and process CPU-time means (``*_cpu_ms_mean``,
    less sensitive to other jobs on a shared machine); template_ms is the MCC cylinder build.
    """
    groups = fvc_files(Path(args.root))
    paths = [p for ps in groups.values() for p in ps]
    extractor = get_extractor(args.extractor, keep_maps=False)
    progress(f"{len(paths)} images of {len(groups)} fingers in {args.root}")
    templates, ext_ms, ext_cpu, tpl_ms, counts, empty = [], [], [], [], [], 0
    for k, path in enumerate(paths):
        image = read_image(path, default_ppi=args.ppi, modality=ImageModality.CONTACT)
        t0, c0 = time.perf_counter(), time.process_time()
        result = extractor.extract(image)
        t1 = time.perf_counter()
        ext_cpu.append(1000 * (time.process_time() - c0))
        templates.append(build_template(result.minutiae, image.ppi))
        t2 = time.perf_counter()
        ext_ms.append(1000 * (t1 - t0))
        tpl_ms.append(1000 * (t2 - t1))
        counts.append(len(result.minutiae))
        empty += not result.minutiae
        if (k + 1) % 20 == 0 or k + 1 == len(paths):
            progress(f"extracted {k + 1}/{len(paths)} (mean {np.mean(ext_ms):.0f} ms, "
                     f"{np.mean(counts):.0f} minutiae)")
    genuine, impostor, cross = protocol_pairs(groups)
    todo = np.unique(np.concatenate([genuine, cross]), axis=0)
    q = replace(DEFAULT_MATCH, consolidation=args.score)
    other = replace(DEFAULT_MATCH, consolidation="lss-r" if args.score == "lsa-r" else "lsa-r")
    scores: dict[tuple[int, int], float] = {}
    other_scores: dict[tuple[int, int], float] = {}
    match_ms, match_cpu = [], []
    for k, (a, b) in enumerate(todo):
        t0, c0 = time.perf_counter(), time.process_time()
        scores[(a, b)] = match(templates[a], templates[b], correspondences=False, q=q).score
        match_ms.append(1000 * (time.perf_counter() - t0))
        match_cpu.append(1000 * (time.process_time() - c0))
        gamma = local_similarity(templates[a], templates[b])
        other_scores[(a, b)] = relaxed_score(templates[a], templates[b], gamma, other)
        if (k + 1) % 500 == 0 or k + 1 == len(todo):
            progress(f"matched {k + 1}/{len(todo)} pairs (mean {np.mean(match_ms):.2f} ms)")
    spectral_ms = []
    for a, b in genuine[:100]:
        t0 = time.perf_counter()
        match(templates[a], templates[b], correspondences=True)
        spectral_ms.append(1000 * (time.perf_counter() - t0))
    sg, si, sc = ([scores[tuple(p)] for p in pairs] for pairs in (genuine, impostor, cross))
    og, oi, oc = ([other_scores[tuple(p)] for p in pairs] for pairs in (genuine, impostor, cross))
    return {
        "root": str(args.root), "ppi": args.ppi, "extractor": args.extractor, "score": args.score,
        **error_rates(sg, si, sc),
        other.consolidation: error_rates(og, oi, oc),
        "genuine": int(len(sg)), "impostor": int(len(si)), "impostor_cross": int(len(sc)),
        "extract_ms_mean": float(np.mean(ext_ms)), "template_ms_mean": float(np.mean(tpl_ms)),
        "match_ms_mean": float(np.mean(match_ms)),
        "extract_cpu_ms_mean": float(np.mean(ext_cpu)), "match_cpu_ms_mean": float(np.mean(match_cpu)),
        "match_with_pairs_ms_mean": float(np.mean(spectral_ms)),
        "minutiae_mean": float(np.mean(counts)), "empty_templates": int(empty),
        "genuine_score_mean": float(np.mean(sg)), "impostor_score_mean": float(np.mean(sc)),
        "det_cross": {"fmr": list(DET_FMR), "fnmr": [fnmr_at_fmr(sg, sc, f) for f in DET_FMR]},
    }


def error_rates(genuine, impostor, cross) -> dict:
    """EER and FMR100 (fractions) with the FVC impostors and with the cross impostors."""
    return {"eer": eer(genuine, impostor), "fmr100": fmr100(genuine, impostor),
            "eer_cross": eer(genuine, cross), "fmr100_cross": fmr100(genuine, cross)}
