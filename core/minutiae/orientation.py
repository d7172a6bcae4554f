"""Ridge orientation field from the smoothed gradient structure tensor.

Angles here are image angles: radians from +x toward +y (down), modulo pi, of the ridge flow.
"""
from __future__ import annotations

import cv2
import numpy as np


def structure_tensor(img: np.ndarray, grad_sigma: float, smooth_sigma: float):
    """Smoothed structure tensor components of an image.

    Parameters
    ----------
    img : (H, W) float32.
    grad_sigma : Gaussian pre-smoothing (pixels) before the Sobel gradient.
    smooth_sigma : Gaussian window (pixels) the tensor is averaged over.

    Returns
    -------
    gxx, gyy, gxy : three (H, W) float32 arrays.
    """
    src = cv2.GaussianBlur(img, (0, 0), grad_sigma) if grad_sigma > 0 else img
    gx = cv2.Sobel(src, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(src, cv2.CV_32F, 0, 1, ksize=3)
    blur = lambda a: cv2.GaussianBlur(a, (0, 0), smooth_sigma)  # noqa: E731
    return blur(gx * gx), blur(gy * gy), blur(gx * gy)


def orientation_field(img: np.ndarray, grad_sigma: float = 1.0, smooth_sigma: float = 7.0):
    """Ridge orientation and coherence at every pixel.

    Parameters
    ----------
    img : (H, W) float32 normalised image.
    grad_sigma, smooth_sigma : pixels, see :func:`structure_tensor`.

    Returns
    -------
    theta : (H, W) float32 ridge orientation, image angle in [0, pi) (along the ridges).
    coherence : (H, W) float32 in [0, 1]; 1 = perfectly parallel ridges, 0 = no orientation.
    """
    gxx, gyy, gxy = structure_tensor(img, grad_sigma, smooth_sigma)
    c2 = gxx - gyy
    s2 = 2.0 * gxy
    # dominant gradient (across ridges) in [0, pi); OpenCV's atan2 is within 2e-4 rad of
    # numpy's and a hundred times faster on float32
    grad_angle = 0.5 * cv2.phase(c2, s2)
    theta = grad_angle + np.float32(np.pi / 2)        # in [pi/2, 3 pi/2): back into [0, pi)
    theta -= np.float32(np.pi) * (theta >= np.float32(np.pi))
    energy = gxx + gyy
    coherence = np.sqrt(c2 * c2 + s2 * s2) / np.maximum(energy, 1e-9)
    return theta, np.clip(coherence, 0, 1).astype(np.float32)
