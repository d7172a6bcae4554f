"""Quality figures of a device result before it is recorded (the recording tap's ``assess``
hook): decodes the payload and calls ``core.quality`` for its modality."""
from __future__ import annotations

import numpy as np

from core.session import SAMPLED_FRAME_COUNT, sample_indices
from drivers.base import PhotoResult, ScanResult, SequenceResult


def assess_result(target, result) -> dict | list[dict]:
    """Figures of a scan, a photo, or (one mapping per frame) a rolling sequence."""
    from core import quality

    if isinstance(result, ScanResult):
        from core.io.pointcloud_io import parse_point_cloud
        cloud = parse_point_cloud(result.data, "ply", name="scan")
        return quality.scan_quality(cloud)
    if isinstance(result, PhotoResult):
        import cv2
        bgr = cv2.imdecode(np.frombuffer(result.data, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            return {}
        return quality.photo_quality(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    if isinstance(result, SequenceResult):
        n = len(result.frames)
        sampled = sample_indices(n) if n >= SAMPLED_FRAME_COUNT else []
        ppi = result.frames[0].ppi if n else 500.0
        return quality.roll_quality([f.array() for f in result.frames], sampled, ppi)
    return {}
