"""Ridge clarity: how much of the local image the oriented ridge model explains.

The local normalised correlation between the image and its Gabor-enhanced version: close to 1
where clean ridges run in the estimated orientation at the estimated period, low on noise,
smudges, dry or scratched skin and sensor background. It serves as the quality map (which
minutiae to trust, ISO minutia quality) and refines the foreground
(:func:`core.minutiae.segmentation.ridge_foreground` with this map).
"""
from __future__ import annotations

import cv2
import numpy as np


def ridge_clarity(img: np.ndarray, enhanced: np.ndarray, sigma: float) -> np.ndarray:
    """Local normalised correlation of the image with its enhanced version.

    Parameters
    ----------
    img : (H, W) float32 normalised image (ridges positive, see segmentation.normalise).
    enhanced : (H, W) float32 enhanced image (enhance.enhance_foreground).
    sigma : Gaussian window (pixels), about a ridge period.

    Returns
    -------
    (H, W) float32 in [-1, 1]: sum(g x e) / sqrt(sum(g x^2) sum(g e^2)) over the window g.
    0 where the enhanced image is 0 (outside the enhanced box).
    """
    x = img.astype(np.float32)
    e = enhanced.astype(np.float32)
    blur = lambda a: cv2.GaussianBlur(a, (0, 0), sigma)  # noqa: E731
    xe, xx, ee = blur(x * e), blur(x * x), blur(e * e)
    den = np.sqrt(np.maximum(xx * ee, 0.0))
    out = np.where(den > 1e-6, xe / np.maximum(den, 1e-6), 0.0)
    return np.clip(out, -1.0, 1.0).astype(np.float32)
