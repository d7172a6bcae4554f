"""Write the matcher's outputs on fixed real and phantom templates to a reference file.

Run once with the implementation to be preserved (it was run at commit dc5dd06, before the fast
matcher); ``tests/test_minutiae_fast_match.py`` checks today's matcher against that file.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

#: (set, image, ppi) of the real FVC prints in the reference: genuine and impostor pairs of each.
FVC = [("fvc2002/DB1_B", "101_1", 500), ("fvc2002/DB1_B", "101_2", 500),
       ("fvc2002/DB1_B", "102_1", 500), ("fvc2002/DB2_B", "101_1", 569),
       ("fvc2002/DB2_B", "101_3", 569), ("fvc2002/DB3_B", "101_1", 500),
       ("fvc2002/DB3_B", "101_4", 500), ("fvc2002/DB3_B", "106_1", 500),
       ("fvc2004/DB3_B", "101_1", 512), ("fvc2004/DB3_B", "101_2", 512)]


def fvc_minutiae(data: Path) -> dict[str, tuple[np.ndarray, float]]:
    from core.image import ImageModality
    from core.io.image_io import read_image
    from core.minutia import minutiae_to_array
    from core.minutiae import get_extractor

    ex = get_extractor("fpstation", keep_maps=False)
    out = {}
    for folder, name, ppi in FVC:
        image = read_image(data / folder / f"{name}.tif", default_ppi=ppi,
                           modality=ImageModality.CONTACT)
        out[f"{folder.replace('/', '-')}-{name}"] = (
            minutiae_to_array(ex.extract(image).minutiae), float(ppi))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--data", default="../shared/data", help="folder holding fvc2002/, fvc2004/")
    ap.add_argument("--phantom", help="npz of extra (N, 5) minutiae arrays at 500 ppi "
                                      "(unwrapped scans and photos) to include")
    ap.add_argument("--minutiae", help="read the minutiae from this reference instead of "
                                       "extracting them (re-score a saved reference)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    from core.minutiae.match import DEFAULT_MATCH, match, relaxed_score
    from core.minutiae.mcc import build_template, local_similarity

    if args.minutiae:
        ref = np.load(args.minutiae)
        names = [str(n) for n in ref["names"]]
        items = {n: (ref[f"m:{n}"], float(ref[f"ppi:{n}"])) for n in names}
    else:
        items = fvc_minutiae(Path(args.data))
        if args.phantom:
            extra = np.load(args.phantom)
            for key in ("unw3-scan-left", "unw3-scan-right", "photo3-photo-right",
                        "photo4-photo-right", "unw1-scan-left", "unw1-scan-right"):
                items[f"phantom-{key}"] = (np.asarray(extra[key], float), 500.0)
    names = list(items)
    tpl = {n: build_template(m, ppi) for n, (m, ppi) in items.items()}
    lsa = replace(DEFAULT_MATCH, consolidation="lsa-r")
    out = {"names": np.array(names)}
    for n, (m, ppi) in items.items():
        out[f"m:{n}"] = m
        out[f"ppi:{n}"] = np.float64(ppi)
        out[f"valid:{n}"] = tpl[n].index
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]
    rows = []
    for k, (a, b) in enumerate(pairs):
        r = match(tpl[a], tpl[b])
        g = local_similarity(tpl[a], tpl[b])
        rows.append((r.score, relaxed_score(tpl[a], tpl[b], g, lsa), float(g.sum()),
                     float(g.max(initial=0.0)), int((g > 0).sum())))
        out[f"pairs:{k}"] = r.pairs
        out[f"weights:{k}"] = r.weights
    out["pair_names"] = np.array(pairs)
    out["figures"] = np.array(rows)          # lss-r, lsa-r, sum, max, count of gamma > 0
    np.savez_compressed(args.out, **out)
    print(f"{len(names)} templates, {len(pairs)} pairs -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
