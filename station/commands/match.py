"""``fpstation match A B``: compare two fingerprints (images or minutiae templates).

Prints the MCC similarity score; with ``--json`` also the corresponding minutiae.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

from core.image import ImageModality
from station.finger_input import is_template, read_finger_image


def register(sub) -> None:
    parser = sub.add_parser("match", help="compare two fingerprints (images or templates)",
                            description=__doc__)
    parser.add_argument("a", type=Path, metavar="A", help="image or ISO/ANSI template")
    parser.add_argument("b", type=Path, metavar="B", help="image or ISO/ANSI template")
    parser.add_argument("--ppi", type=float, default=None,
                        help="resolution of images that store none (default 500)")
    parser.add_argument("--modality", choices=[m.value for m in ImageModality],
                        default=ImageModality.CONTACT.value, help="kind of the images (contact)")
    parser.add_argument("--score", choices=["lss-r", "lsa-r"], default="lss-r",
                        help="MCC global score consolidation (default lss-r)")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object with the score and the correspondences")
    parser.set_defaults(func=_run)


def load_minutiae(path: Path, ppi: float | None, modality: str):
    """Minutiae and their resolution from a template (first view) or an image.

    Returns
    -------
    minutiae : list of Minutia; ppi : float; source : "template" or "image".
    """
    from core.minutiae import get_extractor
    from core.templates import read_template

    if is_template(path):
        template = read_template(path)
        minutiae = template.views[0].minutiae if template.views else []
        return minutiae, template.x_ppi or 500.0, "template"
    image = read_finger_image(path, ppi, ImageModality(modality))
    return get_extractor(keep_maps=False).extract(image).minutiae, image.ppi, "image"


def _run(args: argparse.Namespace) -> int:
    from core.minutiae.match import DEFAULT_MATCH, match
    from core.minutiae.mcc import build_template

    ma, ppi_a, src_a = load_minutiae(args.a, args.ppi, args.modality)
    mb, ppi_b, src_b = load_minutiae(args.b, args.ppi, args.modality)
    q = replace(DEFAULT_MATCH, consolidation=args.score)
    result = match(build_template(ma, ppi_a), build_template(mb, ppi_b), q=q)
    if args.json:
        pairs = [{"a": _m(ma[i]), "b": _m(mb[j]), "weight": round(float(w), 4)}
                 for (i, j), w in zip(result.pairs.tolist(), result.weights)]
        json.dump({"a": str(args.a), "b": str(args.b), "a_source": src_a, "b_source": src_b,
                   "a_minutiae": len(ma), "b_minutiae": len(mb), "score": round(result.score, 6),
                   "consolidation": args.score, "pairs": pairs}, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(f"{result.score:.4f}")
    return 0


def _m(m) -> dict:
    return {"x": round(m.x, 2), "y": round(m.y, 2), "angle_deg": round(math.degrees(m.direction), 3),
            "type": m.type.name.lower()}
