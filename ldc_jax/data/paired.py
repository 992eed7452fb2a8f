"""The reading and the checks every depth-completion reader shares: ``PairedDepthDataset``.

A sample is ``{"rgb": uint8 (H, W, 3), "gray": float32 (H, W, 1), "sparse": float32
(H, W, 1) metres, "gt": float32 (H, W, 1) metres, "name": str}`` (0 = no depth). The
checks are those of ``ldc_jax.data.readers``'s module doc.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from ldc_jax.data.image_io import DataError, check_example, gray_of, read_depth, read_rgb

DEFAULT_DENSITY_RANGE = (0.005, 0.30)
DEFAULT_MEDIAN_DEPTH_RANGE = (0.5, 500.0)
MAX_LISTED = 20


class DataWarning(UserWarning):
    """A sample that can be read but looks unlike the training data."""


def listing(paths: Sequence[str], limit: int = MAX_LISTED) -> str:
    shown = "\n  ".join(str(p) for p in paths[:limit])
    more = f"\n  ... and {len(paths) - limit} more" if len(paths) > limit else ""
    return f"\n  {shown}{more}"


def _check_scale(depth_scale: float) -> float:
    s = float(depth_scale)
    if not np.isfinite(s) or s <= 0:
        raise ValueError(f"depth_scale must be a positive number, got {depth_scale!r}")
    return s


def _check_range(value, what: str):
    if value is None:
        return None
    lo, hi = (float(v) for v in value)
    if not lo <= hi:
        raise ValueError(f"{what} must be (low, high) with low <= high, got {value!r}")
    return (lo, hi)


class PairedDepthDataset:
    """Samples as (name, rgb, sparse, gt) paths: the reading and the checks of every reader."""

    def __init__(self, samples: Sequence[tuple[str, str, str, str]], *, depth_scale: float,
                 description: str, density_range=DEFAULT_DENSITY_RANGE,
                 median_depth_range=DEFAULT_MEDIAN_DEPTH_RANGE, max_warnings: int = 5,
                 allow_8bit_depth: bool = False):
        self.description = str(description)
        self.depth_scale = _check_scale(depth_scale)
        self.density_range = _check_range(density_range, "density_range")
        self.median_depth_range = _check_range(median_depth_range, "median_depth_range")
        self.max_warnings = int(max_warnings)
        self.allow_8bit_depth = bool(allow_8bit_depth)
        if not samples:
            raise DataError(f"{self.description}: no samples found")
        self.names = [str(s[0]) for s in samples]
        self.rgb_paths = [str(s[1]) for s in samples]
        self.sparse_paths = [str(s[2]) for s in samples]
        self.gt_paths = [str(s[3]) for s in samples]
        self._warnings_given = 0
        self._check_files()

    def _check_files(self) -> None:
        missing = []
        seen = set()
        for paths in zip(self.rgb_paths, self.sparse_paths, self.gt_paths, strict=True):
            for p in paths:
                if p and p not in seen and not os.path.isfile(p):
                    missing.append(p)
                    seen.add(p)
        if missing:
            raise DataError(f"{self.description}: {len(missing)} file(s) missing "
                            f"({len(self.names)} samples):" + listing(missing))

    def __len__(self) -> int:
        return len(self.names)

    def _index(self, index) -> int:
        i = int(index)
        n = len(self.names)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"index {index} out of range for {n} samples of {self.description}")
        return i

    def _read_depth(self, path: str) -> np.ndarray:
        if not self.allow_8bit_depth:
            return read_depth(path, scale=self.depth_scale)
        if not os.path.isfile(path):
            raise DataError(f"{path}: depth file does not exist")
        raw = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise DataError(f"{path}: not a readable PNG (corrupt or truncated)")
        if raw.dtype not in (np.uint8, np.uint16):
            raise DataError(f"{path}: depth must be an 8- or 16-bit PNG, got {raw.dtype}")
        if raw.ndim != 2:
            raise DataError(f"{path}: depth must have one channel, got shape {raw.shape}")
        return (raw.astype(np.float32) / np.float32(self.depth_scale))[..., None]

    def _read_sparse(self, index: int, height: int, width: int) -> np.ndarray:
        """Sample ``index``'s sparse input, (H, W, 1) float32 metres; its image is ``width`` x ``height``."""
        return self._read_depth(self.sparse_paths[index])

    def _read_gt(self, index: int, sparse: np.ndarray) -> np.ndarray:
        """Sample ``index``'s ground truth, (H, W, 1) float32 metres, given its sparse input."""
        return self._read_depth(self.gt_paths[index])

    def _warn(self, message: str) -> None:
        n = self._warnings_given
        if self.max_warnings <= 0 or n > self.max_warnings:
            return
        self._warnings_given = n + 1
        if n == self.max_warnings:
            message = (f"{self.description}: more than {self.max_warnings} data warnings; "
                       f"further ones are not shown")
        warnings.warn(message, DataWarning, stacklevel=4)

    def _check_sparse(self, sparse: np.ndarray, path: str) -> None:
        valid = sparse > 0
        if self.density_range is not None:
            lo, hi = self.density_range
            density = float(valid.mean()) if valid.size else 0.0
            if not lo <= density <= hi:
                self._warn(f"{path}: the sparse depth has {density:.2%} valid pixels, outside the "
                           f"{lo:.1%}..{hi:.1%} of the training data (a ground-truth or dense map "
                           f"given as the input, a wrong folder, or a resized LiDAR map?)")
        if self.median_depth_range is not None and valid.any():
            lo, hi = self.median_depth_range
            med = float(np.median(sparse[valid]))
            if not lo <= med <= hi:
                self._warn(f"{path}: the median sparse depth is {med:.4g} m, outside "
                           f"{lo:g}..{hi:g} m: is depth_scale={self.depth_scale:g} right for "
                           f"this dataset?")

    def __getitem__(self, index) -> dict[str, Any]:
        i = self._index(index)
        rgb_path, sparse_path, gt_path = self.rgb_paths[i], self.sparse_paths[i], self.gt_paths[i]
        rgb = read_rgb(rgb_path)
        h, w = rgb.shape[:2]
        sparse = self._read_sparse(i, h, w)
        gt = self._read_gt(i, sparse)
        for what, path, d in (("sparse depth", sparse_path, sparse), ("ground truth", gt_path, gt)):
            if d.shape[:2] != (h, w):
                raise DataError(f"{path}: the {what} is {d.shape[1]}x{d.shape[0]} but its image "
                                f"{rgb_path} is {w}x{h}")
        self._check_sparse(sparse, sparse_path)
        example = {"rgb": rgb, "gray": gray_of(rgb), "sparse": sparse, "gt": gt,
                   "name": self.names[i]}
        return check_example(example, f"{rgb_path} (sparse {sparse_path}, gt {gt_path})")

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({self.description}, {len(self)} samples, "
                f"depth_scale={self.depth_scale:g})")
