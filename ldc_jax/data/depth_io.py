"""Reading and writing images and depth maps on disk, with errors that name the file.

Depth on disk is the KITTI convention unless a scale is given: a 16-bit PNG
whose value / 256 is metres, 0 = no depth. In memory depth is float32 metres,
(H, W, 1); colour images are uint8 (H, W, 3) RGB.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

KITTI_DEPTH_SCALE = 256.0


class DataError(ValueError):
    """A data file that cannot be used; the message names it and says why."""


def read_rgb(path: str | Path) -> np.ndarray:
    """An image file as uint8 RGB (H, W, 3). Grey and RGBA files are converted."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: image file does not exist")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(f"{path}: not a readable image (corrupt, truncated or unknown format)")
    if img.dtype != np.uint8:
        raise DataError(f"{path}: expected an 8-bit colour image, got {img.dtype}")
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def gray_of(rgb: np.ndarray) -> np.ndarray:
    """Luma as the released loader computes it (OpenCV RGB->GRAY of the 8-bit image / 255): (H, W, 1) float32."""
    return (cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0)[..., None]


def read_depth(path: str | Path, *, scale: float = KITTI_DEPTH_SCALE) -> np.ndarray:
    """A 16-bit depth PNG as float32 metres (H, W, 1): stored value / ``scale``.

    Raises ``DataError`` for a missing, unreadable or truncated file, a file
    that is not single-channel 16-bit, or non-finite values.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: depth file does not exist")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DataError(f"{path}: not a readable PNG (corrupt or truncated)")
    if raw.dtype != np.uint16:
        raise DataError(f"{path}: depth must be a 16-bit PNG, got {raw.dtype} ({raw.dtype.itemsize * 8}-bit)")
    if raw.ndim != 2:
        raise DataError(f"{path}: depth must have one channel, got shape {raw.shape}")
    return (raw.astype(np.float32) / np.float32(scale))[..., None]


def write_depth(path: str | Path, depth_m: np.ndarray, *, scale: float = KITTI_DEPTH_SCALE) -> Path:
    """Write float metres (H, W) or (H, W, 1) as a 16-bit PNG of round(depth * scale), clipped to 0..65535."""
    path = Path(path)
    d = np.asarray(depth_m, np.float64)
    if d.ndim == 3:
        d = d[..., 0]
    if not np.all(np.isfinite(d)):
        raise DataError(f"{path}: refusing to write non-finite depth")
    path.parent.mkdir(parents=True, exist_ok=True)
    raw = np.clip(np.round(d * scale), 0, 65535).astype(np.uint16)
    if not cv2.imwrite(str(path), raw):
        raise DataError(f"{path}: could not write the PNG")
    return path


def write_rgb(path: str | Path, rgb: np.ndarray) -> Path:
    """Write uint8 RGB (H, W, 3) as an 8-bit PNG."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(np.asarray(rgb, np.uint8), cv2.COLOR_RGB2BGR)):
        raise DataError(f"{path}: could not write the PNG")
    return path


def check_example(example: dict, source: str) -> dict:
    """Validate one example of the common format; raise ``DataError`` naming ``source``.

    Format: ``rgb`` uint8 (H, W, 3), ``gray`` float32 (H, W, 1), ``sparse`` and
    ``gt`` float32 metres (H, W, 1), ``name`` str.
    """
    rgb = example["rgb"]
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise DataError(f"{source}: rgb must be uint8 (H, W, 3), got {rgb.dtype} {rgb.shape}")
    h, w = rgb.shape[:2]
    for key in ("sparse", "gt"):
        d = example[key]
        if d.shape[:2] != (h, w):
            raise DataError(f"{source}: {key} is {d.shape[1]}x{d.shape[0]} but the image is {w}x{h}")
        if not np.all(np.isfinite(d)):
            raise DataError(f"{source}: {key} holds non-finite depth")
        if np.any(d < 0):
            raise DataError(f"{source}: {key} holds negative depth")
    return example
