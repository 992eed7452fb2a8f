"""Full-reference image metrics in NumPy (float64)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def psnr(a: ArrayLike, b: ArrayLike, data_range: float = 255.0) -> float:
    """Peak signal-to-noise ratio ``10 * log10(data_range**2 / MSE)`` in dB.

    Args:
      a, b: images of the same shape (any layout, e.g. HxWxC uint8 or float);
        both are cast to float64 before differencing, so uint8 inputs do not wrap.
      data_range: the peak value, 255 for 8-bit images, 1 for images in [0, 1].

    Returns:
      The PSNR over all elements, ``inf`` when the images are identical.
    """
    a64 = np.asarray(a, dtype=np.float64)
    b64 = np.asarray(b, dtype=np.float64)
    if a64.shape != b64.shape:
        raise ValueError(f"psnr needs images of one shape, got {a64.shape} and {b64.shape}")
    if a64.size == 0:
        raise ValueError("psnr of empty images is undefined")
    if data_range <= 0:
        raise ValueError(f"data_range must be positive, got {data_range}")
    mse = float(np.mean(np.square(a64 - b64)))
    if mse == 0.0:
        return float("inf")
    return float(10.0 * np.log10(float(data_range) ** 2 / mse))


__all__ = ["psnr"]
