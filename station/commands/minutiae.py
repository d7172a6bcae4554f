"""``fpstation minutiae IMAGE [--out T.iso]``: extract minutiae from a finger image.

Writes an ISO/IEC 19794-2:2005 (or ANSI/INCITS 378-2004) template and prints a summary.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from core.image import ImageModality
from core.minutia import MinutiaType
from core.templates import TemplateFormat, save_template, template_from_minutiae
from station.finger_input import read_finger_image
from station.outputs import FORCE_HELP, check_output_file
from station.wording import count

FORMATS = {"iso": TemplateFormat.ISO_19794_2_2005, "ansi": TemplateFormat.ANSI_378_2004}


def register(sub) -> None:
    parser = sub.add_parser("minutiae", help="extract minutiae from a finger image",
                            description=__doc__)
    parser.add_argument("image", type=Path, metavar="IMAGE", help="PNG, TIFF, BMP or JPEG image")
    parser.add_argument("--out", type=Path, default=None, metavar="T",
                        help="template file to write (default: none, only print)")
    parser.add_argument("--force", action="store_true", help=FORCE_HELP)
    parser.add_argument("--format", choices=sorted(FORMATS), default="iso",
                        help="template format (iso: 19794-2:2005, ansi: 378-2004; default iso)")
    parser.add_argument("--ppi", type=float, default=None,
                        help="resolution in pixels per inch (default: the file's, else 500)")
    parser.add_argument("--modality", choices=[m.value for m in ImageModality],
                        default=ImageModality.CONTACT.value,
                        help="image kind; chooses the parameter set (default contact)")
    parser.add_argument("--extractor", default="fpstation",
                        help="extractor name (default fpstation; an unknown name is answered "
                             "with the known ones)")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.set_defaults(func=_run)


def minutiae_to_dicts(minutiae) -> list[dict]:
    """JSON-ready minutiae (x, y pixels; angle in degrees counter-clockwise as displayed)."""
    return [{"x": round(m.x, 2), "y": round(m.y, 2),
             "angle_deg": round(math.degrees(m.direction), 3),
             "type": m.type.name.lower(), "quality": m.quality} for m in minutiae]


def _run(args: argparse.Namespace) -> int:
    if args.out is not None:
        check_output_file(args.out, args.force)
    from core.minutiae import get_extractor

    image = read_finger_image(args.image, args.ppi, ImageModality(args.modality))
    result = get_extractor(args.extractor, keep_maps=False).extract(image)
    if args.out is not None:
        h, w = image.shape
        template = template_from_minutiae(result.minutiae, width=w, height=h, ppi=image.ppi,
                                          finger_quality=int(round(result.quality)),
                                          format=FORMATS[args.format])
        save_template(template, args.out)
    n_end = sum(m.type == MinutiaType.ENDING for m in result.minutiae)
    if args.json:
        json.dump({"image": str(args.image), "ppi": image.ppi, "width": image.shape[1],
                   "height": image.shape[0], "extractor": args.extractor,
                   "count": len(result.minutiae), "quality": round(result.quality, 1),
                   "reason": result.reason, "out": str(args.out) if args.out else None,
                   "format": FORMATS[args.format].value,
                   "ms": round(1000 * result.timings.get("total", float("nan")), 1),
                   "minutiae": minutiae_to_dicts(result.minutiae)}, sys.stdout)
        sys.stdout.write("\n")
    else:
        n = len(result.minutiae)
        print(f"{args.image}: {count(n, 'minutia', 'minutiae')} ({count(n_end, 'ending')}, "
              f"{count(n - n_end, 'bifurcation')}), quality {result.quality:.0f}")
        if result.reason:
            print(f"note: {result.reason}")
        if args.out is not None:
            print(f"wrote {args.out} ({FORMATS[args.format].value})")
    return 0
