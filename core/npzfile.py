"""Deterministic ``.npz`` archives: same arrays, same bytes (numpy's savez stamps the clock).

Used for ground-truth and sidecar files that must be byte-identical for the same seed.
"""
from __future__ import annotations

import io
import zipfile

import numpy as np

_EPOCH = (1980, 1, 1, 0, 0, 0)


def npz_bytes(arrays: dict[str, np.ndarray], *, compress: bool = True) -> bytes:
    """Serialise ``arrays`` as an npz archive (readable by ``np.load``) with fixed metadata.

    Members are written in sorted name order with a fixed timestamp, so the output depends only
    on the names, dtypes, shapes and values.
    """
    buf = io.BytesIO()
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(buf, "w", compression=method) as zf:
        for name in sorted(arrays):
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_EPOCH)
            info.compress_type = method
            info.external_attr = 0o644 << 16
            zf.writestr(info, member.getvalue())
    return buf.getvalue()
