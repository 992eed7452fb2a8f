"""Every image and depth file the project reads or writes, with errors that name the file.

Depth on disk is the KITTI convention unless a scale is given: a 16-bit PNG
whose value / 256 is metres, 0 = no depth. In memory depth is float32 metres,
(H, W, 1); colour images are uint8 (H, W, 3) RGB, or float32 in [0, 1] after
``to_float`` (what the enhancers take).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

KITTI_DEPTH_SCALE = 256.0
IMAGE_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".bmp")


class DataError(ValueError):
    """A data file that cannot be used; the message names it and says why."""


def item_index(index, n: int, source: object) -> int:
    """A random-access source's ``index`` (negative counts from the end) as a position in
    ``range(n)``; IndexError naming ``source`` (a string, or the source itself: its repr is
    only made for the error) otherwise."""
    i = int(index)
    if i < 0:
        i += n
    if not 0 <= i < n:
        what = source if isinstance(source, str) else repr(source)
        raise IndexError(f"index {index} out of range for the {n} items of {what}")
    return i


def read_list_lines(path: str | Path) -> list[tuple[int, str]]:
    """(line number, stripped text) of a list file's lines that are not blank and do not
    start with ``#``; DataError naming the file when it is missing or unreadable (an empty
    result is the caller's to judge)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: list file does not exist")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(f"{path}: cannot read the list file ({type(e).__name__}: {e})") from e
    lines = [(i, ln.strip()) for i, ln in enumerate(text.splitlines(), start=1)]
    return [(i, ln) for i, ln in lines if ln and not ln.startswith("#")]


def read_rgb(path: str | Path) -> np.ndarray:
    """An image file as uint8 RGB (H, W, 3). Grey files are expanded to three channels and
    an alpha channel is dropped, as PIL's ``convert('RGB')`` does; EXIF orientation is
    ignored (PIL does not apply it either)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: image file does not exist")
    # np.fromfile + imdecode rather than imread: any path encoding, and a missing file
    # is told apart from an undecodable one.
    buf = np.fromfile(path, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED | cv2.IMREAD_IGNORE_ORIENTATION) if buf.size else None
    if img is None:
        raise DataError(f"{path}: not a readable image (corrupt, truncated or unknown format)")
    if img.dtype != np.uint8:
        raise DataError(f"{path}: expected an 8-bit colour image, got {img.dtype}")
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def to_float(rgb: np.ndarray) -> np.ndarray:
    """uint8 values to float32 in [0, 1] (value / 255), as SCI's loader does."""
    return np.asarray(rgb, np.uint8).astype(np.float32) / np.float32(255.0)


def to_uint8(x: np.ndarray) -> np.ndarray:
    """Values in [0, 1] (any shape) to uint8 by truncation, as SCI's ``test.py``.

    ``np.clip(x * 255, 0, 255).astype(uint8)`` computed in float32: 0.999 * 255
    becomes 254, not 255. Rounding instead would change about half of the values
    relative to SCI's published results.
    """
    xf = np.asarray(x, dtype=np.float32)
    return np.clip(xf * np.float32(255.0), 0.0, 255.0).astype(np.uint8)


def list_images(folder: str | Path) -> list[Path]:
    """The PNG/JPEG/BMP files directly inside ``folder``, sorted by name; ``DataError``
    naming the folder when it does not exist, is not a folder, or holds no such image."""
    folder = Path(folder)
    if not folder.exists():
        raise DataError(f"{folder}: image folder does not exist")
    if not folder.is_dir():
        raise DataError(f"{folder}: not a folder")
    images = sorted((p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES),
                    key=lambda p: p.name)
    if not images:
        raise DataError(f"{folder}: holds no images ({', '.join(IMAGE_SUFFIXES)})")
    return images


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


def write_rgb(path: str | Path, image: np.ndarray, *, bgr: bool = False) -> Path:
    """Write a uint8 image, (H, W) or (H, W, 1) grey or (H, W, 3) RGB (BGR with ``bgr``,
    as OpenCV's colour maps give), as an 8-bit PNG; parent folders are created."""
    path = Path(path)
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f"{path}: write_rgb wants uint8 data, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3 and image.shape[2] == 3:
        image = image if bgr else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    elif image.ndim != 2:
        raise ValueError(f"{path}: write_rgb wants (H, W), (H, W, 1) or (H, W, 3), got shape {image.shape}")
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, encoded = cv2.imencode(".png", image)
    if not ok:
        raise DataError(f"{path}: could not encode the PNG")
    try:
        encoded.tofile(path)
    except OSError as e:
        raise DataError(f"{path}: could not write the PNG ({e.strerror or e})") from e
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
