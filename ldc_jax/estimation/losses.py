"""Building blocks of the self-supervised depth losses (Monodepth2, RNW and STEPS).

Pure ``jax.numpy`` functions on NHWC float32 arrays, images in [0, 1]: the SSIM and
robust-L1 photometric terms, their per-pixel reprojection loss, the auto-masked minimum
over source frames, the edge-aware disparity smoothness and STEPS's uncertain-pixel
mask from the illumination. How they are weighted and summed over scales belongs to the
training step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

SSIM_C1 = 0.01 ** 2
SSIM_C2 = 0.03 ** 2


def _avg_pool3(x: jax.Array) -> jax.Array:
    """3x3 mean, stride 1, no padding: (B, H, W, C) -> (B, H-2, W-2, C)."""
    total = jax.lax.reduce_window(x, 0.0, jax.lax.add, (1, 3, 3, 1), (1, 1, 1, 1), "VALID")
    return total / 9.0


def ssim_loss(x: jax.Array, y: jax.Array) -> jax.Array:
    """Monodepth2's SSIM dissimilarity of two images (B, H, W, C) -> (B, H, W, C) in [0, 1].

    Both images are reflection-padded by one pixel (the edge not repeated, as torch's
    ``ReflectionPad2d``); means, variances and the covariance are 3x3 averages;
    ``SSIM = (2 mu_x mu_y + C1)(2 s_xy + C2) / ((mu_x^2 + mu_y^2 + C1)(s_x + s_y + C2))``
    with ``C1 = 0.01^2``, ``C2 = 0.03^2``, and the loss is ``clip((1 - SSIM) / 2, 0, 1)``.
    """
    pad = ((0, 0), (1, 1), (1, 1), (0, 0))
    x = jnp.pad(x, pad, mode="reflect")
    y = jnp.pad(y, pad, mode="reflect")
    mu_x = _avg_pool3(x)
    mu_y = _avg_pool3(y)
    sigma_x = _avg_pool3(x * x) - mu_x ** 2
    sigma_y = _avg_pool3(y * y) - mu_y ** 2
    sigma_xy = _avg_pool3(x * y) - mu_x * mu_y
    numerator = (2.0 * mu_x * mu_y + SSIM_C1) * (2.0 * sigma_xy + SSIM_C2)
    denominator = (mu_x ** 2 + mu_y ** 2 + SSIM_C1) * (sigma_x + sigma_y + SSIM_C2)
    return jnp.clip((1.0 - numerator / denominator) / 2.0, 0.0, 1.0)


def robust_l1(pred: jax.Array, target: jax.Array, eps: float = 1e-3) -> jax.Array:
    """STEPS's (and RNW's) smooth L1, elementwise: ``sqrt((target - pred)^2 + eps^2)``,
    ``eps = 1e-3`` so the offset under the root is 1e-6. Unlike ``|p - t|`` its gradient
    is defined (0) where the two agree; it is never below ``eps``."""
    return jnp.sqrt(jnp.square(target - pred) + eps * eps)


def reprojection_loss(pred: jax.Array, target: jax.Array, alpha: float = 0.85,
                      robust: bool = True) -> jax.Array:
    """Per-pixel photometric error of a synthesised view: (B, H, W, C) twice -> (B, H, W, 1).

    ``alpha * mean_c(ssim_loss) + (1 - alpha) * mean_c(l1)``, where ``l1`` is
    :func:`robust_l1` (STEPS; ``robust=True``) or the plain ``|pred - target|``
    (Monodepth2; ``robust=False``).
    """
    l1 = robust_l1(pred, target) if robust else jnp.abs(target - pred)
    ssim = ssim_loss(pred, target)
    return alpha * jnp.mean(ssim, axis=-1, keepdims=True) + (1.0 - alpha) * jnp.mean(l1, axis=-1, keepdims=True)


def automask_min(reprojection_losses: jax.Array, identity_losses: jax.Array,
                 noise_key: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
    """Monodepth2's auto-masking folded into the per-pixel minimum over source frames.

    ``reprojection_losses`` (B, H, W, S): the loss of each warped source frame;
    ``identity_losses`` (B, H, W, S'): the loss of each *unwarped* source frame against
    the target. With ``noise_key``, ``1e-5 * N(0, 1)`` is added to the identity losses to
    break ties (as in training); without, they are used as given. Returns the minimum over
    all S' + S losses (B, H, W, 1) and a boolean mask (B, H, W, 1) of the pixels where a
    warped loss is the minimum (on an exact tie the identity loss wins, as
    ``torch.min`` on ``[identity, warped]`` picks the first).
    """
    if noise_key is not None:
        identity_losses = identity_losses + 1e-5 * jax.random.normal(noise_key, identity_losses.shape,
                                                                      identity_losses.dtype)
    stacked = jnp.concatenate([identity_losses, reprojection_losses], axis=-1)
    warped_won = jnp.argmin(stacked, axis=-1)[..., None] >= identity_losses.shape[-1]
    return jnp.min(stacked, axis=-1, keepdims=True), warped_won


def smooth_loss(disp: jax.Array, image: jax.Array, normalise: bool = True) -> jax.Array:
    """Edge-aware disparity smoothness (a scalar) of ``disp`` (B, H, W, 1) and ``image`` (B, H, W, C).

    With ``normalise`` (STEPS's ``disp_norm``, on in its configs) the disparity is first
    divided by its mean over each image plus 1e-7. Then Monodepth2's ``get_smooth_loss``:
    ``mean(|d_x disp| exp(-mean_c |d_x image|)) + mean(|d_y disp| exp(-mean_c |d_y image|))``
    with forward differences between neighbouring pixels.
    """
    if normalise:
        disp = disp / (jnp.mean(disp, axis=(1, 2), keepdims=True) + 1e-7)
    grad_disp_x = jnp.abs(disp[:, :, :-1] - disp[:, :, 1:])
    grad_disp_y = jnp.abs(disp[:, :-1] - disp[:, 1:])
    grad_img_x = jnp.mean(jnp.abs(image[:, :, :-1] - image[:, :, 1:]), axis=-1, keepdims=True)
    grad_img_y = jnp.mean(jnp.abs(image[:, :-1] - image[:, 1:]), axis=-1, keepdims=True)
    return jnp.mean(grad_disp_x * jnp.exp(-grad_img_x)) + jnp.mean(grad_disp_y * jnp.exp(-grad_img_y))


def lower_median(x: jax.Array) -> jax.Array:
    """The median of each row of ``x`` (B, N) with ``torch.median``'s rule: for an even N
    the lower of the two middle values, not their mean. -> (B,)"""
    n = x.shape[-1]
    return jnp.sort(x, axis=-1)[..., (n - 1) // 2]


def uncertain_pixel_mask(illumination: jax.Array, p: float = 5.0, q: float = 5.0,
                         illu_min: float = 0.05, illu_max: float = 0.1, lb_floor: float = 0.92,
                         floor: float = 1e-4, zero_at_knots: bool = True) -> jax.Array:
    """STEPS's uncertain-pixel weights from the enhancer's illumination (B, H, W, C) -> (B, H, W, C).

    STEPS computes it on SCI's one-channel illumination of frame 0 (taken before SCI clamps
    it to [1e-4, 1], so it can exceed 1) after clamping below at ``floor``. Per image, over
    all its values (every channel, when there are several):

    * ``la = min + illu_min (median - min)``,
      ``lb = max(lb_floor, max - illu_max (max - median))``, the median being
      ``torch.median``'s (the lower middle value, :func:`lower_median`);
    * the weight is 1 for ``la < i < lb``, ``1 / (1 + p^2 (i - la)^2)`` for ``i < la`` and
      ``1 / (1 + q^2 (i - lb)^2)`` for ``i > lb``.

    All of STEPS's comparisons are strict, so a value exactly at ``la`` or ``lb`` gets 0
    there (``zero_at_knots=True``, the default, matches this); ``zero_at_knots=False``
    gives it 1, which makes the mask continuous. The mask carries no gradient (STEPS
    detaches it). STEPS's code multiplies the warped reprojection losses by it, and the
    identity losses only under its static mask (off in its configs; ``loss.mask_identity``).
    """
    i = jnp.maximum(jax.lax.stop_gradient(illumination), floor)
    flat = i.reshape(i.shape[0], -1)
    lo = jnp.min(flat, axis=-1)
    hi = jnp.max(flat, axis=-1)
    med = lower_median(flat)
    la = (lo + illu_min * (med - lo))[:, None, None, None]
    lb = jnp.maximum(hi - illu_max * (hi - med), lb_floor)[:, None, None, None]
    below = 1.0 / (1.0 + p * p * jnp.square(i - la))
    above = 1.0 / (1.0 + q * q * jnp.square(i - lb))
    knot = 0.0 if zero_at_knots else 1.0
    inside = jnp.where((i > la) & (i < lb), 1.0, knot)
    return jnp.where(i < la, below, jnp.where(i > lb, above, inside)).astype(illumination.dtype)


__all__ = ["SSIM_C1", "SSIM_C2", "automask_min", "lower_median", "reprojection_loss", "robust_l1",
           "smooth_loss", "ssim_loss", "uncertain_pixel_mask"]
