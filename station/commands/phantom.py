"""``fpstation phantom``: one phantom finger's complete capture protocol as a session with truth.

Deterministic: the same seed, kind and profile give byte-identical files (docs/phantom.md).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from core.finger import FingerKind
from core.session import MANIFEST_NAME
from station.errors import UsageError
from station.outputs import prepare_output_folder, writable_parent


def register(sub) -> None:
    p = sub.add_parser(
        "phantom", help="write a phantom finger's capture protocol as a session with ground truth",
        description="Simulate one finger (two 3D scans, three phone photos, an FTIR rolling "
                    "sequence with eight sampled frames) and write it as a recorded session folder "
                    "with a truth/ folder (docs/phantom.md, docs/formats/session.md).")
    p.add_argument("--seed", type=int, required=True, help="random seed (same seed, same files)")
    p.add_argument("--kind", default="index", choices=[k.value for k in FingerKind],
                   help="finger kind (default index)")
    p.add_argument("--out", type=Path, required=True, help="session folder to create (must not exist)")
    p.add_argument("--profile", default="full", choices=["full", "small"],
                   help="full: realistic sizes (default); small: fixture-sized, same code paths")
    p.add_argument("--pressure", type=float, default=1.0,
                   help="contact pressure relative to normal (default 1.0)")
    p.add_argument("--weak-relief", action="store_true", help="shallow ridges (about 0.015 mm)")
    p.add_argument("--hard-photos", action="store_true",
                   help="phone photos as hard as real ones (core.phantom.photo.HARD_PHOTOS)")
    p.add_argument("--force", action="store_true",
                   help="replace --out if it holds a recorded session (default: refuse)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from core.phantom.record import record_phantom
    from core.phantom.simulate import FULL, SMALL, simulate_finger

    if args.seed < 0:
        raise UsageError("--seed must be a non-negative integer")
    if not 0.2 <= args.pressure <= 3.0:
        raise UsageError("--pressure must be between 0.2 and 3.0 (1.0 is normal)")
    out: Path = args.out
    prepare_output_folder(out, args.force, ours=lambda p: (p / MANIFEST_NAME).is_file(),
                          what="a recorded session")
    writable_parent(out / MANIFEST_NAME)
    start = time.perf_counter()
    profile = FULL if args.profile == "full" else SMALL
    print(f"simulating {args.kind} finger, seed {args.seed}, {args.profile} profile ...",
          file=sys.stderr, flush=True)
    from core.phantom.photo import HARD_PHOTOS
    finger = simulate_finger(args.seed, args.kind, profile, pressure=args.pressure,
                             weak_relief=args.weak_relief,
                             photo_conditions=HARD_PHOTOS if args.hard_photos else None)
    simulated = time.perf_counter()
    print("writing session ...", file=sys.stderr, flush=True)
    record_phantom(finger, out, profile_name=args.profile)
    done = time.perf_counter()
    contact = finger.contact
    print(f"session   {out}")
    print("scans     " + ", ".join(f"{s.name}: {len(s.cloud)} points" for s in finger.scans))
    print("photos    " + ", ".join(f"{p.name}: {p.rgb.shape[1]}x{p.rgb.shape[0]}" for p in finger.photos))
    print(f"contact   {len(contact.frames)} frames, sampled {list(map(int, contact.sampled))}")
    print(f"minutiae  {len(finger.minutiae.types)} on the surface")
    print(f"seconds   {done - start:.1f} (simulate {simulated - start:.1f}, write {done - simulated:.1f})")
    return 0
