"""``fpstation demo``: the main job, a demo enrollment of one phantom finger end to end.

Captures (simulated devices) -> recorded session -> verified -> SQLite -> unwrapped scans ->
minutiae and genuine scores -> export; every output lands in one folder.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from itertools import combinations
from pathlib import Path

import numpy as np

from core.finger import FingerKind
from station.outputs import prepare_output_folder

STEPS = 6


def register(sub) -> None:
    p = sub.add_parser(
        "demo", help="demo enrollment of a phantom finger: capture, store, unwrap, match, export",
        description=__doc__)
    p.add_argument("--out", type=Path, default=Path("demo-output"),
                   help="folder for everything the demo makes (default ./demo-output)")
    p.add_argument("--seed", type=int, default=1, help="phantom seed (default 1)")
    p.add_argument("--kind", default="index", choices=[k.value for k in FingerKind])
    p.add_argument("--profile", default="full", choices=["full", "small"],
                   help="phantom profile (default full; small is quick and coarse)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--force", action="store_true",
                   help="replace --out if it holds a previous demo output (default: refuse)")
    p.set_defaults(func=run)


def _say(step: int, msg: str) -> None:
    print(f"[{step}/{STEPS}] {msg}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    from sqlalchemy import select

    from core.errors import PipelineError
    from core.image import ImageModality
    from core.io.image_io import read_image
    from core.minutiae import get_extractor
    from core.minutiae.match import match
    from core.phantom.record import record_phantom
    from core.phantom.simulate import FULL, SMALL, simulate_finger
    from core.session import read_session
    from db.engine import connect
    from db.export import ExportOptions, export
    from db.importer import UNWRAPPED_SUBTYPE, import_session, unwrap_scans
    from db.models import Artifact

    out: Path = args.out
    prepare_output_folder(out, args.force, ours=lambda p: (p / "demo.json").is_file(),
                          what="a demo output folder")
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    t = time.perf_counter()

    article = "an" if args.kind[0] in "aeiou" else "a"
    _say(1, f"capturing {article} {args.kind} finger (phantom devices, seed {args.seed}, {args.profile} profile)")
    finger = simulate_finger(args.seed, args.kind, FULL if args.profile == "full" else SMALL)
    session_dir = record_phantom(finger, out / "session", profile_name=args.profile)
    timings["capture"], t = time.perf_counter() - t, time.perf_counter()

    _say(2, "verifying the recorded session (every file re-hashed)")
    session = read_session(session_dir, verify=True)
    position = session.fingers[0].position
    timings["verify"], t = time.perf_counter() - t, time.perf_counter()

    _say(3, "storing it in the database")
    database = connect(f"sqlite:///{(out / 'fpstation.sqlite3').resolve()}", data_dir=out / "data")
    try:
        imported = import_session(database, session_dir)
        timings["store"], t = time.perf_counter() - t, time.perf_counter()

        _say(4, "visualising and unwrapping the 3D scans (stored as pipeline artifacts)")
        unwrap_counts = unwrap_scans(database, session_uid=imported.session_uid)
        if unwrap_counts["failed"]:
            raise PipelineError(f"{unwrap_counts['failed']} scan(s) could not be unwrapped; "
                                f"see the pipeline runs in {out / 'fpstation.sqlite3'}")
        images = out / "images"
        unwrapped = {}
        with database.read_session() as s:
            rows = s.execute(select(Artifact.name, Artifact.blob_sha256, Artifact.ppi)
                             .where(Artifact.subtype == UNWRAPPED_SUBTYPE)
                             .order_by(Artifact.name)).all()
        for name, sha, ppi in rows:
            path = images / f"{name}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(database.blobs.read_bytes(sha))
            unwrapped[name] = read_image(path, ppi=ppi, modality=ImageModality.UNWRAPPED_3D)
        timings["unwrap"], t = time.perf_counter() - t, time.perf_counter()

        _say(5, "extracting minutiae and scoring genuine pairs")
        extractor = get_extractor("fpstation")
        frames = {c.frame_index: read_image(session.path_of(c)) for c in session.sampled_frames(position)}
        templates = {f"frame-{i:03d}": extractor.extract(img) for i, img in frames.items()}
        templates.update({name: extractor.extract(img) for name, img in unwrapped.items()})
        counts = {name: len(r.minutiae) for name, r in templates.items()}
        contact_names = [n for n in templates if n.startswith("frame-")]
        contact_scores = [match(templates[a].minutiae, templates[b].minutiae,
                                correspondences=False).score
                          for a, b in combinations(contact_names, 2)]
        middle = contact_names[len(contact_names) // 2]
        cross_scores = {name: match(templates[name].minutiae, templates[middle].minutiae,
                                    correspondences=False).score for name in unwrapped}
        timings["minutiae"], t = time.perf_counter() - t, time.perf_counter()

        _say(6, "exporting templates, images, clouds and manifests")
        summary = export(database, ExportOptions(out=out / "export"))
        timings["export"] = time.perf_counter() - t
    finally:
        database.close()

    result = {
        "output": str(out),
        "session": str(session_dir),
        "database": str(out / "fpstation.sqlite3"),
        "finger": {"position": int(position), "kind": args.kind},
        "captures": len(session.captures()),
        "import": imported.status,
        "scan_points": {s.name: len(s.cloud) for s in finger.scans},
        "minutiae": counts,
        "genuine_score_contact_median": float(np.median(contact_scores)),
        "genuine_score_unwrapped_vs_contact": cross_scores,
        "export": str(out / "export"),
        "export_files": summary.files,
        "export_templates": summary.templates,
        "seconds": timings,
    }
    (out / "demo.json").write_text(json.dumps(result, indent=1, default=str) + "\n")
    if args.json:
        print(json.dumps(result, default=str))
    else:
        print(f"session     {session_dir} ({result['captures']} captures, verified)")
        print(f"database    {result['database']} (import: {result['import']})")
        print(f"unwrapped   {', '.join(str(images / (n + '.png')) for n in unwrapped)}")
        print("minutiae    " + ", ".join(f"{k}: {v}" for k, v in counts.items()))
        print(f"scores      contact-contact median {result['genuine_score_contact_median']:.3f}; "
              + ", ".join(f"{k} vs {middle}: {v:.3f}" for k, v in cross_scores.items()))
        print(f"export      {result['export']}")
        print("seconds     " + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()))
    return 0
