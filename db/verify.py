"""Integrity check of the database and its blob store (``fpstation db verify``).

Re-hashes every file a row names; reports missing, corrupted and orphaned files; memory bounded.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from sqlalchemy import func, select

from db.blobstore import SHA256_RE
from db.engine import Database
from db.models import Artifact, Blob, CaptureRecord, EnrollmentSession, PendingBlob, SessionFile


@dataclass
class VerifyReport:
    """What ``verify`` found; ``ok`` is False when any file is missing, corrupted or orphaned."""

    checked: int = 0
    bytes_checked: int = 0
    missing: list[str] = field(default_factory=list)        # blob rows whose file is absent
    corrupted: list[str] = field(default_factory=list)      # files whose bytes changed
    orphaned: list[str] = field(default_factory=list)       # files no row names
    stray: list[str] = field(default_factory=list)          # files in blobs/ not named by a sha256
    dangling_rows: list[str] = field(default_factory=list)  # capture/artifact rows naming no blob row
    unreferenced_rows: list[str] = field(default_factory=list)  # blob rows no capture/artifact names
    pending: list[str] = field(default_factory=list)        # files of imports not finished yet
    interrupted: list[str] = field(default_factory=list)    # sessions whose import has not committed
    temporary: list[str] = field(default_factory=list)      # files in tmp/ (left by killed writers)

    @property
    def ok(self) -> bool:
        return not (self.missing or self.corrupted or self.orphaned or self.stray
                    or self.dangling_rows)

    def lines(self, limit: int = 20) -> list[str]:
        out = [f"checked {self.checked} file{'' if self.checked == 1 else 's'} "
               f"({self.bytes_checked} byte{'' if self.bytes_checked == 1 else 's'})"]

        def section(title: str, items: list[str], hint: str = "") -> None:
            if not items:
                return
            out.append(f"{title}: {len(items)}{' (' + hint + ')' if hint else ''}")
            out.extend(f"  {item}" for item in items[:limit])
            if len(items) > limit:
                out.append(f"  ... and {len(items) - limit} more")

        section("MISSING files", self.missing, "rows name them but they are not in the store")
        section("CORRUPTED files", self.corrupted, "their bytes no longer match their sha256")
        section("ORPHANED files", self.orphaned, "in the store but no row names them")
        section("STRAY files", self.stray, "in blobs/ but not named by a sha256")
        section("DANGLING rows", self.dangling_rows, "they name a blob the database does not hold")
        section("unreferenced blob rows", self.unreferenced_rows, "harmless")
        section("interrupted imports", self.interrupted,
                "re-run `fpstation import` on the session to complete it")
        section("files of unfinished imports", self.pending, "not orphans")
        section("temporary files", self.temporary, "left by interrupted writes; safe to delete")
        out.append("OK" if self.ok else "PROBLEMS FOUND")
        return out

    def to_dict(self) -> dict:
        return {"ok": self.ok, "checked": self.checked, "bytes_checked": self.bytes_checked,
                **{k: list(getattr(self, k)) for k in (
                    "missing", "corrupted", "orphaned", "stray", "dangling_rows",
                    "unreferenced_rows", "pending", "interrupted", "temporary")}}


def verify(database: Database, rehash: bool = True) -> VerifyReport:
    """Check every blob row against its file, and every file in the store against the rows."""
    report = VerifyReport()
    store = database.blobs
    with database.read_session() as s:
        pending = set(s.scalars(select(PendingBlob.sha256)))
        for uid, status in s.execute(select(EnrollmentSession.uid, EnrollmentSession.status)
                                     .where(EnrollmentSession.status == "importing")
                                     .order_by(EnrollmentSession.uid)):
            report.interrupted.append(uid)
        for key, col in ((CaptureRecord.id, CaptureRecord.blob_sha256),
                         (Artifact.id, Artifact.blob_sha256),
                         (SessionFile.path, SessionFile.blob_sha256)):
            rows = s.execute(select(key, col).outerjoin(Blob, Blob.sha256 == col)
                             .where(Blob.sha256.is_(None)).order_by(key))
            report.dangling_rows.extend(f"{col.class_.__tablename__} {rid} -> {sha}"
                                        for rid, sha in rows)
        referenced = (select(CaptureRecord.blob_sha256).union(
            select(Artifact.blob_sha256), select(SessionFile.blob_sha256)).subquery())
        for (sha,) in s.execute(select(Blob.sha256).outerjoin(referenced, referenced.c[0] == Blob.sha256)
                                .where(referenced.c[0].is_(None)).order_by(Blob.sha256)):
            report.unreferenced_rows.append(sha)

        # Rows against files, one two-hex-digit prefix at a time (memory bounded).
        db_prefixes = {p for (p,) in s.execute(select(func.substr(Blob.sha256, 1, 2)).distinct())}
        prefixes = sorted(db_prefixes | set(store.prefixes()))
        for prefix in prefixes:
            rows = {sha: size for sha, size in s.execute(
                select(Blob.sha256, Blob.size).where(Blob.sha256.startswith(prefix, autoescape=True)))}
            on_disk = {}
            for path in store.files_under(prefix):
                name = path.name
                if path.is_file() and SHA256_RE.match(name) and name[:2] == prefix:
                    on_disk[name] = path
                else:
                    report.stray.append(str(path.relative_to(store.data_dir)))
            for sha in sorted(rows):
                path = on_disk.pop(sha, None)
                if path is None:
                    report.missing.append(f"{store.relpath(sha)}")
                    continue
                report.checked += 1
                size = path.stat().st_size
                report.bytes_checked += size
                if size != rows[sha]:
                    report.corrupted.append(f"{store.relpath(sha)} (size {size}, expected {rows[sha]})")
                elif rehash and store.hash_of(sha) != sha:
                    report.corrupted.append(f"{store.relpath(sha)} (content changed)")
            for sha in sorted(on_disk):
                (report.pending if sha in pending else report.orphaned).append(store.relpath(sha))
    report.temporary.extend(str(p.relative_to(store.data_dir)) for p in store.tmp_files())
    return report
