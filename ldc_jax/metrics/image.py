"""Image quality metrics: PSNR, SSIM, NIQE and discrete entropy (DE).

PSNR, NIQE and DE are computed in NumPy (float64); SSIM uses dm-pix (JAX).
"""

from __future__ import annotations

import functools
import math
from importlib import resources

import cv2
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




# --------------------------------------------------------------------------- SSIM


def ssim(a: ArrayLike, b: ArrayLike, *, data_range: float = 255.0) -> float:
    """Structural similarity (Wang, Bovik, Sheikh, Simoncelli, IEEE TIP 2004).

    Computed with ``dm_pix.ssim``: dm-pix is DeepMind's maintained, JAX-native
    image library, and its SSIM is the standard one of Wang et al. (11x11
    Gaussian window with sigma 1.5, K1 = 0.01, K2 = 0.03, 'valid' filtering),
    so there is no reason to keep a hand-written copy here.

    Args:
      a, b: images of one shape, grey (H, W) or multi-channel (H, W, C); cast to
        float before comparing, so uint8 inputs are fine.
      data_range: the peak value (``max_val`` of dm-pix), 255 for 8-bit images.

    Returns:
      The mean SSIM over the image; for RGB the mean over the channels of the
      per-channel SSIM (the mean of the map over all pixels and channels).
    """
    import dm_pix  # imported lazily: only this metric needs JAX
    import jax.numpy as jnp

    a64 = np.asarray(a, dtype=np.float64)
    b64 = np.asarray(b, dtype=np.float64)
    if a64.shape != b64.shape:
        raise ValueError(f"ssim needs images of one shape, got {a64.shape} and {b64.shape}")
    if a64.ndim == 2:
        a64, b64 = a64[..., None], b64[..., None]
    if a64.ndim != 3:
        raise ValueError(f"ssim expects (H, W) or (H, W, C) images, got shape {a64.shape}")
    if min(a64.shape[:2]) < 11:
        raise ValueError(f"ssim needs images of at least 11x11 pixels, got {a64.shape[:2]}")
    if data_range <= 0:
        raise ValueError(f"data_range must be positive, got {data_range}")
    value = dm_pix.ssim(
        jnp.asarray(a64, dtype=jnp.float32),
        jnp.asarray(b64, dtype=jnp.float32),
        max_val=float(data_range),
    )
    return float(value)


# ------------------------------------------------------------ discrete entropy


def _to_grey_uint8(image: ArrayLike) -> np.ndarray:
    """8-bit grey levels: floats in [0, 1] are scaled by 255 and rounded, RGB -> grey
    with OpenCV's ``COLOR_RGB2GRAY`` on the uint8 image."""
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[-1] == 1:
        arr = arr[..., 0]
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[-1] != 3):
        raise ValueError(f"expected a grey (H, W) or RGB (H, W, 3) image, got shape {arr.shape}")
    if arr.dtype == np.uint8:
        u8 = arr
    elif np.issubdtype(arr.dtype, np.floating):
        if not np.all(np.isfinite(arr)):
            raise ValueError("image has non-finite values")
        u8 = np.clip(np.round(arr.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
    elif np.issubdtype(arr.dtype, np.integer) or arr.dtype == np.bool_:
        if arr.size and (arr.min() < 0 or arr.max() > 255):
            raise ValueError("integer images must hold 8-bit values in [0, 255]")
        u8 = arr.astype(np.uint8)
    else:
        raise TypeError(f"unsupported image dtype {arr.dtype}")
    if u8.ndim == 3:
        u8 = cv2.cvtColor(np.ascontiguousarray(u8), cv2.COLOR_RGB2GRAY)
    return u8


def entropy(image: ArrayLike) -> float:
    """Discrete entropy (DE): Shannon entropy in bits of the 256-bin grey histogram.

    ``DE = -sum_k p_k log2 p_k`` over the grey levels ``k = 0..255`` with
    ``p_k > 0``.

    Args:
      image: grey (H, W) or RGB (H, W, 3); uint8 (or integer 0..255) or float in
        [0, 1] (scaled by 255 and rounded). RGB is converted to grey with
        ``cv2.cvtColor(..., COLOR_RGB2GRAY)`` on the uint8 image.

    Returns:
      The entropy in bits, in [0, 8].
    """
    grey = _to_grey_uint8(image)
    if grey.size == 0:
        raise ValueError("entropy of an empty image is undefined")
    counts = np.bincount(grey.ravel(), minlength=256).astype(np.float64)
    p = counts[counts > 0] / grey.size
    return float(max(0.0, -np.sum(p * np.log2(p))))


# ------------------------------------------------------------------------ NIQE

# Shape grid of the moment-matching lookup of the MATLAB release (0.2:0.001:10).
_GAMMA_GRID = np.round(np.arange(0.2, 10.0 + 5e-4, 0.001), 3)


@functools.lru_cache(maxsize=1)
def _aggd_ratio_table() -> np.ndarray:
    """``Gamma(2/g)^2 / (Gamma(1/g) Gamma(3/g))`` over the shape grid (via lgamma)."""
    lg = np.vectorize(math.lgamma)
    g = _GAMMA_GRID
    return np.exp(2.0 * lg(2.0 / g) - lg(1.0 / g) - lg(3.0 / g))


@functools.lru_cache(maxsize=1)
def _niqe_params() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pristine model packaged in ``ldc_jax/metrics/niqe_data`` (see its NOTICE.md)."""
    ref = resources.files("ldc_jax.metrics").joinpath("niqe_data", "niqe_pris_params.npz")
    with resources.as_file(ref) as path, np.load(path) as data:
        mu = np.asarray(data["mu_pris_param"], dtype=np.float64).reshape(-1)
        cov = np.asarray(data["cov_pris_param"], dtype=np.float64)
        window = np.asarray(data["gaussian_window"], dtype=np.float64)
    return mu, cov, window


def _rgb_to_y(rgb_u8: np.ndarray) -> np.ndarray:
    """Y of MATLAB's ``rgb2ycbcr`` on a uint8 image: rounded to uint8 like MATLAB,
    returned as float64 (MATLAB's ``niqe`` then works on ``double(Y)``)."""
    rgb = rgb_u8.astype(np.float64) / 255.0
    y = 16.0 + 65.481 * rgb[..., 0] + 128.553 * rgb[..., 1] + 24.966 * rgb[..., 2]
    return np.clip(np.round(y), 0, 255)


def _correlate_replicate(image: np.ndarray, window: np.ndarray) -> np.ndarray:
    """``imfilter(image, window, 'replicate')`` (correlation, same size)."""
    kh, kw = window.shape
    ph, pw = kh // 2, kw // 2
    padded = np.pad(image, ((ph, kh - 1 - ph), (pw, kw - 1 - pw)), mode="edge")
    h, w = image.shape
    out = np.zeros_like(image)
    for i in range(kh):
        for j in range(kw):
            out += window[i, j] * padded[i : i + h, j : j + w]
    return out


def _cubic(x: np.ndarray) -> np.ndarray:
    """Keys' cubic convolution kernel with a = -0.5 (MATLAB's 'bicubic')."""
    ax = np.abs(x)
    ax2, ax3 = ax * ax, ax * ax * ax
    return (1.5 * ax3 - 2.5 * ax2 + 1.0) * (ax <= 1) + (
        -0.5 * ax3 + 2.5 * ax2 - 4.0 * ax + 2.0
    ) * ((ax > 1) & (ax <= 2))


def _resize_weights(in_len: int, out_len: int, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Contribution indices (0-based) and weights of MATLAB ``imresize`` along one axis."""
    kernel_width = 4.0
    if scale < 1:  # antialiasing: stretch the kernel by 1/scale
        kernel_width /= scale
    u = np.arange(1, out_len + 1, dtype=np.float64)
    x = u / scale + 0.5 * (1.0 - 1.0 / scale)  # output -> input, 1-based coordinates
    left = np.floor(x - kernel_width / 2.0)
    taps = int(math.ceil(kernel_width)) + 2
    idx = left[:, None] + np.arange(taps)[None, :]  # 1-based
    dist = x[:, None] - idx
    if scale < 1:
        weights = scale * _cubic(scale * dist)
    else:
        weights = _cubic(dist)
    weights /= weights.sum(axis=1, keepdims=True)
    # symmetric padding: mirror indices outside [1, in_len] (edge sample repeated)
    mirror = np.concatenate([np.arange(in_len), np.arange(in_len - 1, -1, -1)])
    idx0 = mirror[np.mod(idx.astype(np.int64) - 1, 2 * in_len)]
    keep = np.any(weights != 0, axis=0)  # drop all-zero tap columns like MATLAB
    return idx0[:, keep], weights[:, keep]


def _imresize_bicubic(image: np.ndarray, scale: float) -> np.ndarray:
    """MATLAB ``imresize(image, scale)`` (bicubic, antialiasing on) for 2-D doubles."""
    out = image
    for axis in (0, 1):  # equal scales: MATLAB resizes rows first, then columns
        in_len = out.shape[axis]
        out_len = int(math.ceil(in_len * scale))
        idx, w = _resize_weights(in_len, out_len, scale)
        moved = np.moveaxis(out, axis, 0)  # (in_len, other)
        res = np.einsum("ok,okn->on", w, moved[idx])
        out = np.moveaxis(res, 0, axis)
    return out


def _aggd_fit(vec: np.ndarray) -> tuple[float, float, float]:
    """Asymmetric generalised Gaussian fit by moment matching (MATLAB ``estimateaggdparam``).

    Returns (shape alpha, left scale beta_l, right scale beta_r); NaNs where a side
    is empty, which the nan-aware statistics of :func:`niqe` then skip.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        neg, pos = vec[vec < 0], vec[vec > 0]
        left_std = math.sqrt(np.mean(neg * neg)) if neg.size else math.nan
        right_std = math.sqrt(np.mean(pos * pos)) if pos.size else math.nan
        gamma_hat = left_std / right_std
        mean_sq = float(np.mean(vec * vec))
        r_hat = float(np.mean(np.abs(vec))) ** 2 / mean_sq if mean_sq > 0 else math.nan
        r_hat_norm = r_hat * (gamma_hat**3 + 1) * (gamma_hat + 1) / (gamma_hat**2 + 1) ** 2
    if not math.isfinite(r_hat_norm):
        return math.nan, math.nan, math.nan
    alpha = float(_GAMMA_GRID[np.argmin((_aggd_ratio_table() - r_hat_norm) ** 2)])
    ratio = math.sqrt(math.gamma(1.0 / alpha) / math.gamma(3.0 / alpha))
    return alpha, left_std * ratio, right_std * ratio


def _block_features(block: np.ndarray) -> list[float]:
    """The 18 NIQE features of one MSCN block (MATLAB ``computefeature``)."""
    alpha, beta_l, beta_r = _aggd_fit(block.ravel())
    feats = [alpha, (beta_l + beta_r) / 2.0]
    # circshift shifts [0 1; 1 0; 1 1; -1 1] as (row, column) offsets
    for dr, dc in ((0, 1), (1, 0), (1, 1), (-1, 1)):
        shifted = np.roll(block, (dr, dc), axis=(0, 1))
        alpha, beta_l, beta_r = _aggd_fit((block * shifted).ravel())
        if math.isfinite(alpha):
            mean = (beta_r - beta_l) * math.gamma(2.0 / alpha) / math.gamma(1.0 / alpha)
        else:
            mean = math.nan
        feats += [alpha, mean, beta_l, beta_r]
    return feats


def _nan_cov(x: np.ndarray) -> np.ndarray:
    """``nancov``: covariance (N - 1) over the rows without any NaN; as MATLAB's, zeros for
    a single row (MATLAB normalises by N when N = 1), NaN for none."""
    rows = x[~np.any(np.isnan(x), axis=1)]
    if rows.shape[0] == 1:
        return np.zeros((x.shape[1], x.shape[1]))
    if rows.shape[0] == 0:
        return np.full((x.shape[1], x.shape[1]), np.nan)
    return np.cov(rows, rowvar=False)


def niqe(image: ArrayLike, *, block_size: int = 96) -> float:
    """Natural Image Quality Evaluator (Mittal, Soundararajan, Bovik, IEEE SPL 2013).

    Follows the authors' MATLAB release (``computequality.m``) with its pristine
    model: the image is cropped to a multiple of ``block_size``, MSCN
    coefficients are computed with the 7x7 Gaussian window (sigma 7/6,
    ``imfilter`` 'replicate'), each block gives 18 features (AGGD shape and mean
    scale of the MSCN, then shape, mean, left and right scale of the AGGD fit of
    the four neighbour products) at the full and at the half scale (MATLAB
    ``imresize(., 0.5)``: antialiased bicubic), and the quality is the distance
    ``sqrt((mu_p - mu)^T pinv((cov_p + cov) / 2) (mu_p - mu))`` between the
    pristine Gaussian and the one fitted (nan-aware) to the image's blocks. As
    in the release, all blocks are used (its sharpness values are unused).
    Lower is better. No border is cropped.

    Args:
      image: grey (H, W) in [0, 255] (any real dtype), or RGB (H, W, 3) uint8,
        reduced to the Y of MATLAB's ``rgb2ycbcr`` (rounded to 8 bits, as MATLAB
        returns uint8 for uint8 input).
      block_size: side of the square blocks at full scale (the half scale uses
        ``block_size // 2``); must be even.

    Returns:
      The NIQE score.
    """
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[-1] == 1:
        arr = arr[..., 0]
    if arr.ndim == 3 and arr.shape[-1] == 3:
        if arr.dtype != np.uint8:
            raise ValueError(
                "RGB input to niqe must be uint8; pass a grey image in [0, 255] otherwise"
            )
        grey = _rgb_to_y(arr)
    elif arr.ndim == 2:
        grey = arr.astype(np.float64)
    else:
        raise ValueError(f"niqe expects (H, W) grey or (H, W, 3) RGB, got shape {arr.shape}")
    if block_size < 2 or block_size % 2:
        raise ValueError(f"block_size must be a positive even integer, got {block_size}")
    if not np.all(np.isfinite(grey)):
        raise ValueError("image has non-finite values")
    rows, cols = grey.shape[0] // block_size, grey.shape[1] // block_size
    if rows == 0 or cols == 0:
        raise ValueError(
            f"niqe needs an image of at least {block_size}x{block_size} pixels, "
            f"got {grey.shape[:2]}"
        )
    mu_p, cov_p, window = _niqe_params()
    im = grey[: rows * block_size, : cols * block_size]

    per_scale = []
    for scale in (1, 2):
        mu = _correlate_replicate(im, window)
        sigma = np.sqrt(np.abs(_correlate_replicate(im * im, window) - mu * mu))
        mscn = (im - mu) / (sigma + 1.0)
        b = block_size // scale
        feats = [
            _block_features(mscn[r * b : (r + 1) * b, c * b : (c + 1) * b])
            for r in range(rows)
            for c in range(cols)
        ]
        per_scale.append(np.asarray(feats, dtype=np.float64))
        if scale == 1:
            im = _imresize_bicubic(im, 0.5)
    dist = np.concatenate(per_scale, axis=1)  # (blocks, 36)

    with np.errstate(invalid="ignore"):
        mu_d = np.nanmean(dist, axis=0)
    cov_d = _nan_cov(dist)
    diff = mu_p - mu_d
    inv = np.linalg.pinv((cov_p + cov_d) / 2.0)
    return float(np.sqrt(diff @ inv @ diff))


__all__ = ["entropy", "niqe", "psnr", "ssim"]
