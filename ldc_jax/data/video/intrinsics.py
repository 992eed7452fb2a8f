"""Camera intrinsics of video samples: reading them, and keeping them right through crops,
resizes and flips of the images (STEPS's ``*WithIntrinsic`` transforms).

``K`` is float (4, 4), as STEPS keeps it: ``[[fx, 0, cx, 0], [0, fy, cy, 0], [0, 0, 1, 0],
[0, 0, 0, 1]]`` in pixels of the image it belongs to (a (3, 3) K works with every transform
too). Images are (H, W, C) or (H, W) arrays (colour frames and depth maps go through the same
crops and flips); every function returns new arrays and leaves its inputs alone.

Pixel convention. STEPS's rules are exact when pixel ``i`` spans ``[i, i + 1)``, its centre at
``i + 0.5`` (the convention of ``cv2.resize``): then scaling K's first two rows follows a
resize exactly, and ``cx -> w - cx`` follows a flip. With pixel centres at integer
coordinates the resize rule is off by ``(s - 1) / 2`` px for a scale ``s`` and the flip rule by
one pixel. ``center_crop`` is off by half a pixel in either convention when the margin is odd
(see there).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from ldc_jax.data.image_io import DataError


def as_4x4(K, source: str) -> np.ndarray:
    """A (3, 3) or (4, 4) intrinsic matrix as float32 (4, 4); a (3, 3) one fills the top-left
    block of the identity. ``DataError`` naming ``source`` (the file it came from) for any
    other shape, non-finite entries, or fx, fy <= 0."""
    try:
        k = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DataError(f"{source}: intrinsics are not a numeric array ({e})") from e
    if k.shape not in ((3, 3), (4, 4)):
        raise DataError(f"{source}: intrinsics must be 3x3 or 4x4, got shape {k.shape}")
    if not np.all(np.isfinite(k)):
        raise DataError(f"{source}: intrinsics hold non-finite values")
    if not (k[0, 0] > 0 and k[1, 1] > 0):
        raise DataError(f"{source}: intrinsics need fx, fy > 0, got fx={k[0, 0]:g}, fy={k[1, 1]:g}")
    out = np.eye(4, dtype=np.float32)
    out[: k.shape[0], : k.shape[1]] = k
    return out


def load_intrinsics(path: str | Path) -> np.ndarray:
    """The intrinsics stored in ``path`` as float32 (4, 4): a ``.npy`` file, or else a text file
    of whitespace-separated numbers (``np.loadtxt``); 3x3 or 4x4. ``DataError`` naming the file
    when it is missing, unreadable or not a valid K."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: intrinsics file does not exist")
    try:
        if path.suffix.lower() == ".npy":
            k = np.load(path, allow_pickle=False)
        else:
            k = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except (OSError, ValueError, EOFError) as e:
        raise DataError(f"{path}: not a readable intrinsics file ({_one_line(e)})") from e
    return as_4x4(k, str(path))


def as_size(value, what: str) -> tuple[int, int] | None:
    """A (width, height) argument as two positive ints, or None; ValueError naming ``what``."""
    if value is None:
        return None
    try:
        w, h = (int(v) for v in value)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what} must be (width, height) or None, got {value!r}") from e
    if w <= 0 or h <= 0:
        raise ValueError(f"{what} must be positive, got {value!r}")
    return w, h


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def _size(images: Sequence[np.ndarray]) -> tuple[int, int]:
    """(h, w) shared by all ``images``; ValueError when there are none or sizes differ."""
    if len(images) == 0:
        raise ValueError("no images given")
    h, w = images[0].shape[:2]
    for img in images[1:]:
        if img.shape[:2] != (h, w):
            raise ValueError(f"images differ in size: {w}x{h} and {img.shape[1]}x{img.shape[0]}")
    return int(h), int(w)


def _copy_k(K) -> np.ndarray:
    k = np.asarray(K)
    return np.array(k, dtype=np.result_type(k.dtype, np.float32))


def center_crop(images: Sequence[np.ndarray], K, width: int, height: int
                ) -> tuple[list[np.ndarray], np.ndarray]:
    """STEPS's ``CenterCropWithIntrinsic``: the centred ``width`` x ``height`` window of each image
    (all of one size, at least the crop's) and its K.

    The window starts at ``x0 = (w - width) // 2``, ``y0 = (h - height) // 2``, but, as in STEPS,
    K's principal point moves by the float half-margins ``(w - width) / 2`` and
    ``(h - height) / 2``, not by ``x0``, ``y0``: when a margin is odd, K's principal point is
    half a pixel left of (or above) where the slice puts it, so image content lies 0.5 px right
    of (or below) where the returned K projects it. Even margins are exact (RobotCar's 1280x960
    to 1152x640: 64 and 160 px).
    """
    h, w = _size(images)
    if w < width or h < height:
        raise ValueError(f"a {w}x{h} image is smaller than the {width}x{height} centre crop")
    x0, y0 = max((w - width) // 2, 0), max((h - height) // 2, 0)
    out = [img[y0: y0 + height, x0: x0 + width].copy() for img in images]
    k = _copy_k(K)
    k[0, 2] -= (w - width) / 2.0
    k[1, 2] -= (h - height) / 2.0
    return out, k


def crop(images: Sequence[np.ndarray], K, x0: int, y0: int, width: int, height: int
         ) -> tuple[list[np.ndarray], np.ndarray]:
    """The ``width`` x ``height`` window at column ``x0``, row ``y0`` of each image, and its K
    (principal point moved by exactly ``x0``, ``y0``). ValueError when the window leaves the
    image."""
    h, w = _size(images)
    if x0 < 0 or y0 < 0 or width <= 0 or height <= 0 or x0 + width > w or y0 + height > h:
        raise ValueError(f"crop {width}x{height} at ({x0}, {y0}) does not fit a {w}x{h} image")
    out = [img[y0: y0 + height, x0: x0 + width].copy() for img in images]
    k = _copy_k(K)
    k[0, 2] -= x0
    k[1, 2] -= y0
    return out, k


def resize(images: Sequence[np.ndarray], K, width: int, height: int,
           interpolation: int = cv2.INTER_LINEAR) -> tuple[list[np.ndarray], np.ndarray]:
    """STEPS's ``ResizeWithIntrinsic``: each image resized to ``width`` x ``height`` with
    ``cv2.resize`` and K's first row scaled by ``width / w``, its second by ``height / h``
    (exact in the half-pixel convention of the module docstring). An (H, W, 1) image stays
    three-dimensional."""
    h, w = _size(images)
    if width <= 0 or height <= 0:
        raise ValueError(f"resize wants a positive size, got {width}x{height}")
    out = []
    for img in images:
        r = cv2.resize(np.ascontiguousarray(img), (int(width), int(height)),
                       interpolation=interpolation)
        if img.ndim == 3 and r.ndim == 2:  # cv2 drops a single channel
            r = r[..., None]
        out.append(r)
    k = _copy_k(K)
    k[0, :] *= width / w
    k[1, :] *= height / h
    return out, k


def hflip(images: Sequence[np.ndarray], K) -> tuple[list[np.ndarray], np.ndarray]:
    """STEPS's ``RandomHorizontalFlipWithIntrinsic`` (always flipping): each image mirrored
    left-right and ``cx -> w - cx``.

    The flipped image is the view of the scene mirrored in the camera's x = 0 plane: the content
    of the point (x, y, z) lands where (-x, y, z) projects with the new K. STEPS's ``w - cx`` is
    exact in the half-pixel convention; with pixel centres at integer coordinates the exact value
    would be ``w - 1 - cx``. STEPS's form is kept, as STEPS trains with it.
    """
    _, w = _size(images)
    out = [img[:, ::-1].copy() for img in images]
    k = _copy_k(K)
    k[0, 2] = w - k[0, 2]
    return out, k


def scale_intrinsics(K, h: int, w: int, scale: int) -> np.ndarray:
    """K of the ``scale``-th level of an image pyramid of an ``h`` x ``w`` image, as STEPS's
    ``pack_data``: the level is ``h // 2**scale`` x ``w // 2**scale`` and K's first row is scaled
    by ``rw / w``, its second by ``rh / h`` (so not exactly by ``2**-scale`` when a size is not
    divisible)."""
    rh, rw = h // (2 ** scale), w // (2 ** scale)
    k = _copy_k(K)
    k[0, :] *= rw / w
    k[1, :] *= rh / h
    return k


def inverse(K) -> np.ndarray:
    """The inverse of K as float32 (computed in float64)."""
    return np.linalg.inv(np.asarray(K, dtype=np.float64)).astype(np.float32)
