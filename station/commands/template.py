"""``fpstation template show T [--json]``: print a finger-minutiae record (ISO 19794-2 / ANSI 378).

Shows format, image size, resolution and, per view, the finger and its minutiae (angles in degrees).
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from core.templates import Template, read_template
from station.wording import count


def register(sub) -> None:
    parser = sub.add_parser("template", description=__doc__,
                            help="inspect finger-minutiae templates (ISO 19794-2, ANSI 378)")
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    show = actions.add_parser("show", help="print a template's header, views and minutiae",
                              description="Print a finger-minutiae record: ISO/IEC 19794-2:2005 or "
                                          "ANSI/INCITS 378-2004, detected from its header.")
    show.add_argument("template", type=Path, metavar="T", help="template file")
    show.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    show.add_argument("--strict", action="store_true",
                      help="reject records with length disagreements, padding or reserved values "
                           "(default: accept them and list warnings)")
    show.set_defaults(func=_show)


def template_to_dict(template: Template) -> dict:
    """JSON-ready description of a template (angles in degrees counter-clockwise, as displayed)."""
    return {
        "format": template.format.value,
        "version": template.version.strip(),
        "width": template.width,
        "height": template.height,
        "x_resolution_ppcm": template.x_resolution,
        "y_resolution_ppcm": template.y_resolution,
        "x_ppi": round(template.x_ppi, 3),
        "y_ppi": round(template.y_ppi, 3),
        "equipment_compliance": template.equipment_compliance,
        "equipment_id": template.equipment_id,
        "product_owner": template.product_owner,
        "product_type": template.product_type,
        "warnings": list(template.warnings),
        "views": [{
            "finger_position": v.finger_position,
            "finger": v.finger_label,
            "view_number": v.view_number,
            "impression_type": v.impression_type,
            "impression": v.impression_name,
            "finger_quality": v.finger_quality,
            "minutiae_count": len(v.minutiae),
            "minutiae": [{"x": m.x, "y": m.y, "angle_deg": round(math.degrees(m.direction), 6),
                          "type": m.type.name.lower(), "quality": m.quality} for m in v.minutiae],
            "extended_data": [{"type_code": b.type_code, "kind": b.kind, "length": len(b.data),
                               "data_hex": b.data.hex()} for b in v.extended_blocks],
            "extended_trailer_hex": v.extended_trailer.hex(),
        } for v in template.views],
    }


def _show(args: argparse.Namespace) -> int:
    path: Path = args.template
    template = read_template(path, tolerant=not args.strict)
    size = path.stat().st_size
    if args.json:
        out = {"file": str(path), "size_bytes": size, **template_to_dict(template)}
        print(json.dumps(out, indent=2))
        return 0
    t = template
    version = t.version.strip()
    version = f"{version[0]}.{version[1:]}" if version.isdigit() and len(version) == 2 else version
    print(f"{path}: {t.format.value}, version {version}, {size} bytes")
    print(f"image {t.width} x {t.height} pixels, resolution {t.x_resolution} x {t.y_resolution} "
          f"pixels/cm ({t.x_ppi:.1f} x {t.y_ppi:.1f} ppi)")
    ids = f"capture equipment id 0x{t.equipment_id:03x}, compliance 0x{t.equipment_compliance:x}"
    if t.format.name.startswith("ANSI"):
        ids += f", CBEFF product 0x{t.product_owner:04x}/0x{t.product_type:04x}"
    print(ids)
    for w in t.warnings:
        print(f"warning: {w}")
    print(f"{count(len(t.views), 'view')}, {count(t.minutiae_count, 'minutia', 'minutiae')}")
    for i, v in enumerate(t.views, 1):
        print(f"\nview {i}: {v.finger_label} (position {v.finger_position}), view number "
              f"{v.view_number}, {v.impression_name} (impression {v.impression_type}), "
              f"finger quality {v.finger_quality}, {count(len(v.minutiae), 'minutia', 'minutiae')}")
        if v.minutiae:
            print(f"  {'#':>3} {'x':>6} {'y':>6} {'angle':>9}  {'type':<12} quality")
        for k, m in enumerate(v.minutiae, 1):
            print(f"  {k:>3} {m.x:>6.0f} {m.y:>6.0f} {math.degrees(m.direction):>9.3f}  "
                  f"{m.type.name.lower():<12} {m.quality}")
        for b in v.extended_blocks:
            print(f"  extended data: type 0x{b.type_code:04x} ({b.kind}), {len(b.data)} bytes: "
                  f"{b.data[:16].hex()}{'...' if len(b.data) > 16 else ''}")
        if v.extended_trailer:
            print(f"  extended data: {len(v.extended_trailer)} unparsed bytes")
    return 0
