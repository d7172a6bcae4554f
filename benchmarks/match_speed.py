"""Speed of the MCC matcher on large templates (unwrapped scans, photos) and on FVC prints,
against the implementation before it was made fast, measured in the same run.

Templates: minutiae extracted from phantom unwrapped scans (left against right scan of one
finger) and phone photos (each photo against the left unwrapped scan), a 250-minutia case (the
largest template against a jittered, thinned and padded copy of itself, the worst case for
correspondences, and against the second largest), and FVC2002 DB1_B prints. The old
implementation is read from git (commit ``REFERENCE_COMMIT``) into private modules.

For each case: the median wall and CPU time of building the cylinders of one template, of the
score plus correspondences of two built templates (``match(ta, tb)``), and of the whole
comparison from minutiae (``match(minutiae_a, minutiae_b)``), old and new, their ratio, and
the largest score difference. ``--json`` prints one JSON object.

Usage: ``python benchmarks/match_speed.py [--seeds 1:index,3:thumb,7:thumb] [--json]``
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if __package__ in (None, ""):  # run as a script from anywhere in the checkout
    sys.path.insert(0, str(ROOT))

#: The last commit with the matcher as it was before issue 16 (dense cylinders, blocked products).
REFERENCE_COMMIT = "dc5dd06"


def load_reference(commit: str = REFERENCE_COMMIT):
    """The old ``core.minutiae.mcc`` and ``core.minutiae.match`` as private modules.

    Returns
    -------
    (mcc, match) modules.
    """
    def source(path):
        return subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:{path}"], check=True,
                              capture_output=True, text=True).stdout
    mcc = sys.modules["reference_mcc"] = types.ModuleType("reference_mcc")
    exec(compile(source("core/minutiae/mcc.py"), f"{commit}:core/minutiae/mcc.py", "exec"),
         mcc.__dict__)
    text = source("core/minutiae/match.py")
    if "from core.minutiae.mcc import" not in text:
        raise RuntimeError(f"{commit}: match.py does not import core.minutiae.mcc as expected")
    match = sys.modules["reference_match"] = types.ModuleType("reference_match")
    exec(compile(text.replace("from core.minutiae.mcc import", "from reference_mcc import"),
                 f"{commit}:core/minutiae/match.py", "exec"), match.__dict__)
    return mcc, match


def timed(fn):
    """Wall and CPU milliseconds of one call, and its result."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return 1000 * (time.perf_counter() - t0), 1000 * (time.process_time() - c0), out


def interleaved(old_fn, new_fn, rounds: int, per_round: int = 4):
    """Median wall and CPU ms of the old and the new call, measured in alternation (one old
    call, then ``per_round`` new calls, ``rounds`` times) so that both see the same load.

    Returns
    -------
    (old_wall, old_cpu, old_result), (new_wall, new_cpu, new_result).
    """
    rows = {"old": [], "new": []}
    results = {}
    for _ in range(rounds):
        w, c, results["old"] = timed(old_fn)
        rows["old"].append((w, c))
        for _ in range(per_round):
            w, c, results["new"] = timed(new_fn)
            rows["new"].append((w, c))
    return tuple((float(np.median([r[0] for r in rows[k]])),
                  float(np.median([r[1] for r in rows[k]])), results[k]) for k in ("old", "new"))


def phantom_templates(seeds: list[tuple[int, str]], progress) -> dict[str, np.ndarray]:
    """Minutiae (N, 5) of the unwrapped scans and photos of phantom fingers, at 500 ppi."""
    import cv2

    from core.image import FingerImage, ImageModality
    from core.minutia import minutiae_to_array
    from core.minutiae import get_extractor
    from core.phantom.simulate import FULL, simulate_finger
    from core.views import generic_view

    ex = get_extractor("fpstation", keep_maps=False)
    out = {}
    for seed, kind in seeds:
        finger = simulate_finger(seed, kind, FULL)
        for scan in finger.scans:
            image = generic_view(scan.cloud).unwrapped.image
            out[f"{seed}-{kind}/unwrapped-{scan.name}"] = minutiae_to_array(
                ex.extract(image).minutiae)
        for photo in finger.photos:
            grey = cv2.cvtColor(photo.rgb, cv2.COLOR_RGB2GRAY)
            image = FingerImage(grey, ppi=500.0, modality=ImageModality.CONTACTLESS)
            out[f"{seed}-{kind}/{photo.name}"] = minutiae_to_array(ex.extract(image).minutiae)
        progress(f"phantom {seed} {kind}: " + ", ".join(
            f"{k.split('/')[1]} {len(v)}" for k, v in out.items() if k.startswith(f"{seed}-")))
    return out


def fvc_templates(folder: Path, count: int) -> dict[str, np.ndarray]:
    from core.image import ImageModality
    from core.io.image_io import read_image
    from core.minutia import minutiae_to_array
    from core.minutiae import get_extractor

    ex = get_extractor("fpstation", keep_maps=False)
    out = {}
    for path in sorted(folder.glob("*.tif"))[:count]:
        image = read_image(path, default_ppi=500, modality=ImageModality.CONTACT)
        out[f"DB1_B/{path.stem}"] = minutiae_to_array(ex.extract(image).minutiae)
    return out


def jittered_copy(m: np.ndarray, seed: int = 0) -> np.ndarray:
    """The same minutiae moved by 2 px and 5 degrees (sd), 10 % dropped and as many added."""
    rng = np.random.default_rng(seed)
    out = m.copy()
    out[:, :2] += rng.normal(0, 2, (len(m), 2))
    out[:, 2] = np.mod(out[:, 2] + rng.normal(0, np.radians(5), len(m)), 2 * np.pi)
    out = out[rng.random(len(m)) > 0.1]
    extra = m[rng.choice(len(m), len(m) - len(out))].copy()
    extra[:, :2] += rng.uniform(-200, 200, (len(extra), 2))
    return np.vstack([out, extra])


def measure_pair(a: np.ndarray, b: np.ndarray, new, old, rounds: int) -> dict:
    """Old and new timings of one pair of templates (see the module docstring)."""
    (old_mcc, old_match), (new_mcc, new_match) = old, new
    row = {"minutiae": [len(a), len(b)], "old": {}, "new": {}}
    built = {}
    for name, (mcc, match) in (("old", old), ("new", new)):
        built[name] = mcc.build_template(a), mcc.build_template(b)
        match(*built[name])                 # first call: pair geometry kept on the templates
    timings = {
        "build": interleaved(lambda: old_mcc.build_template(a),
                             lambda: new_mcc.build_template(a), rounds),
        "match": interleaved(lambda: old_match(*built["old"]), lambda: new_match(*built["new"]),
                             rounds),
        "fresh": interleaved(lambda: old_match(a, b), lambda: new_match(a, b), rounds)}
    for key, (o, n) in timings.items():
        for name, (wall, cpu, _) in (("old", o), ("new", n)):
            row[name][f"{key}_ms"] = wall
            row[name][f"{key}_cpu_ms"] = cpu
        row[f"ratio_{key}_ms"] = o[0] / max(n[0], 1e-9)
        row[f"ratio_{key}_cpu_ms"] = o[1] / max(n[1], 1e-9)
    old_r, new_r = timings["match"][0][2], timings["match"][1][2]
    row["old"].update(score=old_r.score, pairs=int(len(old_r.pairs)))
    row["new"].update(score=new_r.score, pairs=int(len(new_r.pairs)))
    row["score_difference"] = abs(old_r.score - new_r.score)
    row["same_pairs"] = bool(np.array_equal(old_r.pairs, new_r.pairs))
    return row


def run(seeds, fvc_folder: Path | None, fvc_count: int, rounds: int, progress,
        cache: Path | None = None) -> dict:
    from core.minutiae import mcc as new_mcc
    from core.minutiae import match as new_match_module

    old_mcc, old_match_module = load_reference()
    new = (new_mcc, new_match_module.match)
    old = (old_mcc, old_match_module.match)
    if cache is not None and cache.is_file():
        with np.load(cache) as saved:
            tpl = {k: saved[k] for k in saved.files}
        progress(f"phantom templates read from {cache}")
    else:
        tpl = phantom_templates(seeds, progress)
        if cache is not None:
            np.savez_compressed(cache, **tpl)
    cases: dict[str, list] = {"unwrapped scans": [], "photo vs unwrapped": [], "250": [],
                              "fvc": []}
    for seed, kind in seeds:
        key = f"{seed}-{kind}"
        left, right = tpl[f"{key}/unwrapped-scan-left"], tpl[f"{key}/unwrapped-scan-right"]
        cases["unwrapped scans"].append((f"{key} left/right", left, right))
        for photo in ("photo-frontal", "photo-left", "photo-right"):
            cases["photo vs unwrapped"].append((f"{key} {photo}/left", tpl[f"{key}/{photo}"],
                                                left))
    by_size = sorted(tpl, key=lambda k: -len(tpl[k]))
    big = tpl[by_size[0]][:250]
    cases["250"].append((f"{by_size[0]} / jittered copy", big, jittered_copy(big)))
    cases["250"].append((f"{by_size[0]} / {by_size[1]}", big, tpl[by_size[1]][:250]))
    if fvc_folder is not None and fvc_folder.is_dir():
        f = fvc_templates(fvc_folder, fvc_count)
        names = list(f)
        for i in range(0, len(names) - 1, 2):
            cases["fvc"].append((f"{names[i]}/{names[i + 1]}", f[names[i]], f[names[i + 1]]))
    out = {"reference_commit": REFERENCE_COMMIT, "rounds": rounds, "cases": {}}
    for group, items in cases.items():
        rows = []
        for label, a, b in items:
            row = measure_pair(a, b, new, old, rounds)
            row["case"] = label
            rows.append(row)
            progress(f"{group}: {label} {row['minutiae']}: new {row['new']['match_ms']:.1f} ms "
                     f"(x{row['ratio_match_ms']:.1f}), from minutiae {row['new']['fresh_ms']:.1f}"
                     f" ms (x{row['ratio_fresh_ms']:.1f}), score diff {row['score_difference']:.1e}")
        if rows:
            out["cases"][group] = {
                "pairs": rows,
                "median_new_match_ms": float(np.median([r["new"]["match_ms"] for r in rows])),
                "median_new_fresh_ms": float(np.median([r["new"]["fresh_ms"] for r in rows])),
                "median_new_match_cpu_ms": float(np.median([r["new"]["match_cpu_ms"]
                                                            for r in rows])),
                "median_new_build_ms": float(np.median([r["new"]["build_ms"] for r in rows])),
                "median_old_match_ms": float(np.median([r["old"]["match_ms"] for r in rows])),
                "median_old_fresh_ms": float(np.median([r["old"]["fresh_ms"] for r in rows])),
                "median_ratio_match": float(np.median([r["ratio_match_ms"] for r in rows])),
                "median_ratio_fresh": float(np.median([r["ratio_fresh_ms"] for r in rows])),
                "max_score_difference": float(max(r["score_difference"] for r in rows))}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="1:index,3:thumb,7:thumb",
                    help="phantom fingers SEED:KIND,... (default 1:index,3:thumb,7:thumb; "
                         "7:thumb's frontal photo gives 255 minutiae)")
    ap.add_argument("--fvc", default=str(ROOT.parent / "shared" / "data" / "fvc2002" / "DB1_B"),
                    help="FVC folder for the contact-size figure ('' to skip)")
    ap.add_argument("--fvc-count", type=int, default=20, help="FVC images (pairs = half)")
    ap.add_argument("--rounds", type=int, default=5,
                    help="alternations of one old and four new calls per measurement (5)")
    ap.add_argument("--templates", help="npz of the phantom minutiae: read it when it exists, "
                                        "else write it (saves simulating the phantoms again)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    seeds = [(int(s.split(":")[0]), s.split(":")[1]) for s in args.seeds.split(",")]
    progress = (lambda m: print(m, file=sys.stderr)) if args.json else print
    out = run(seeds, Path(args.fvc) if args.fvc else None, args.fvc_count, args.rounds,
              progress, Path(args.templates) if args.templates else None)
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print("\nmedians per group, ms wall (ratio old / new, measured alternately in this run)")
        print(f"{'group':20s} {'score+pairs':>18s} {'cpu':>6s} {'from minutiae':>20s} "
              f"{'build one':>9s} {'max score diff':>14s}")
        for group, g in out["cases"].items():
            print(f"{group:20s} {g['median_new_match_ms']:8.2f} (x{g['median_ratio_match']:5.1f}) "
                  f"{g['median_new_match_cpu_ms']:6.2f} {g['median_new_fresh_ms']:9.2f} "
                  f"(x{g['median_ratio_fresh']:5.1f}) {g['median_new_build_ms']:9.2f} "
                  f"{g['max_score_difference']:14.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
