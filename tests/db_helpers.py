"""Shared fixtures of the database tests: ``db_url`` over SQLite and (when configured) PostgreSQL.

PostgreSQL runs when FPSTATION_TEST_POSTGRES_URL names a server (``source tools/ci_postgres.sh``);
each test gets a fresh database there, dropped afterwards.
"""
from __future__ import annotations

import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

REPO = Path(__file__).resolve().parents[1]
POSTGRES_ENV = "FPSTATION_TEST_POSTGRES_URL"


def _postgres_url() -> str | None:
    return os.environ.get(POSTGRES_ENV) or None


BACKENDS = ["sqlite", pytest.param("postgres", marks=pytest.mark.skipif(
    _postgres_url() is None, reason=f"{POSTGRES_ENV} is not set (source tools/ci_postgres.sh)"))]


@pytest.fixture(params=BACKENDS)
def db_url(request, tmp_path) -> str:
    """A URL of an empty database: SQLite in tmp_path, or a fresh PostgreSQL database."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'db' / 'fpstation.sqlite3'}"
        return
    base = make_url(_postgres_url())
    if base.drivername == "postgresql":
        base = base.set(drivername="postgresql+psycopg")
    name = f"fpst_{uuid.uuid4().hex[:12]}"
    admin = create_engine(base, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}"'))
    try:
        yield base.set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as conn:
            conn.execute(text("SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
                              "WHERE datname = :n"), {"n": name})
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}"'))
        admin.dispose()


@pytest.fixture
def data_dir(tmp_path) -> Path:
    path = tmp_path / "data"
    path.mkdir()
    return path


@pytest.fixture
def database(db_url, data_dir):
    from db.engine import connect
    db = connect(db_url, data_dir)
    yield db
    db.close()


def run_cli(*args: str, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run ``python -m station.cli ARGS`` in a fresh process; returns the completed process."""
    full_env = dict(os.environ)
    full_env.update(env or {})
    return subprocess.run([sys.executable, "-m", "station.cli", *args], cwd=REPO, env=full_env,
                          capture_output=True, text=True, timeout=timeout)


# --------------------------------------------------------------------------------------------
# Tiny recorded sessions, made with the real SessionWriter.
# --------------------------------------------------------------------------------------------

def tiny_png(seed: int, size: int = 16) -> bytes:
    """A small grey PNG at 500 ppi, different for each seed."""
    import numpy as np

    from core.io.image_io import encode_image
    rng = np.random.default_rng(seed)
    return encode_image(rng.integers(0, 256, (size, size), dtype=np.uint8), "png", ppi=500.0)


def tiny_ply(seed: int, n: int = 8) -> bytes:
    """A small binary PLY point cloud (mm), different for each seed."""
    import numpy as np

    from core.io.pointcloud_io import ply_bytes
    from core.pointcloud import PointCloud
    rng = np.random.default_rng(seed)
    return ply_bytes(PointCloud(rng.normal(0, 5, (n, 3))))


def ridged_ply(seed: int, n: int = 80) -> bytes:
    """A small curved patch (8 x 8 mm) with ridges 0.45 mm apart, dense enough to unwrap."""
    import numpy as np

    from core.io.pointcloud_io import ply_bytes
    from core.pointcloud import PointCloud
    u, v = np.meshgrid(np.linspace(-4, 4, n), np.linspace(-4, 4, n))
    z = -0.03 * (u ** 2 + v ** 2) + 0.03 * np.cos(2 * np.pi * (u + 0.01 * seed) / 0.45)
    return ply_bytes(PointCloud(np.c_[u.ravel(), v.ravel(), z.ravel()]))


def make_session(folder: Path, *, seed: int = 1, subject: str | None = None,
                 fingers: tuple[int, ...] = (2,), frames: int = 8, photos: bool = True,
                 retake: bool = False, truth: bool = True, png_size: int = 16,
                 scan=None) -> Path:
    """Record a tiny but complete session: per finger 2 scans, 3 photos, a roll of ``frames``.

    Every payload is distinct (seeded); the eight sampled frames are spread over the roll.
    ``scan(k, step)`` makes a scan's PLY bytes (default: a tiny random cloud).
    """
    from datetime import datetime, timedelta, timezone

    from core.capture import DeviceIdentity
    from core.session import SessionWriter

    t0 = datetime(2026, 3, 1, 9, 0, tzinfo=timezone.utc) + timedelta(days=seed)
    tick = iter(range(1, 10_000_000))

    def clock():
        return t0 + timedelta(seconds=next(tick))

    scanner = DeviceIdentity("scanner", "SL-1", f"SN{seed}", "1.0", "emu://scanner")
    phone = DeviceIdentity("phone", "P-2", "PH7", "2.1", "emu://phone")
    ftir = DeviceIdentity("ftir", "F-3", "FT9", "3.0", "emu://ftir")
    k = seed * 100_000
    with SessionWriter(folder, session_id=f"sess-{seed:05d}", station_id="booth-1",
                       software_version="test", operator=f"operator-{seed}",
                       subject_pseudonym=subject or f"SUBJ-{seed:05d}", clock=clock) as w:
        for pos in fingers:
            for step in ("scan-left", "scan-right"):
                k += 1
                data = scan(k, step) if scan else tiny_ply(k)
                cap = w.add_capture(pos, step, data, device=scanner,
                                    quality={"points": 8.0, "coverage": 0.5})
            if retake:
                k += 1
                w.add_capture(pos, "scan-right", tiny_ply(k), device=scanner,
                              quality={"points": 8.0, "coverage": 0.9}, retake_of=cap.id)
            if photos:
                for step in ("photo-frontal", "photo-left", "photo-right"):
                    k += 1
                    w.add_capture(pos, step, tiny_png(k, png_size), device=phone,
                                  quality={"sharpness": 0.7})
            sampled = {round(i * (frames - 1) / 7) for i in range(8)} if frames >= 8 else set()
            with w.batch():
                for i in range(frames):
                    k += 1
                    w.add_capture(pos, "contact-roll", tiny_png(k, png_size), device=ftir,
                                  quality={"contact_area": 0.4}, frame_index=i,
                                  sampled=i in sampled)
            if frames >= 8:
                w.mark_step(pos, "contact-roll", "done")
        if truth:
            w.add_truth_file("poses.json", b'{"seed": %d}\n' % seed)
    return folder
