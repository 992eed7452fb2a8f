"""LDCNet: RICD enhancer, image branch Phi_c, depth branch Phi_d with per-level fusion.

Inputs, all NHWC float: ``rgb`` (N, H, W, 3) in [0, 1], ``gray`` (N, H, W, 1)
its luma in [0, 1], ``sparse`` (N, H, W, 1) LiDAR depth in metres (0 = none).
H and W must be multiples of ``16 * first_stride`` (or are padded, see
``size_policy``).
"""

from __future__ import annotations

import dataclasses
import fnmatch
from collections.abc import Mapping
from typing import Any, Literal

import jax
import jax.numpy as jnp
from flax import nnx

from ldc_jax.models.enhancer import IlluOut, StagedEnhancer, ldcnet_enhancer
from ldc_jax.models.fusion import AddFusion, GuideFusion, IAICDFusion
from ldc_jax.models.layers import BasicBlock, Conv, ConvBN, DeconvBN, ResLayer
from ldc_jax.models.remat import tied_remat_call
from ldc_jax.ops.conv_select import CONV_IMPLS, ConvImpl

Variant = Literal["official", "paper"]
Enhancer = Literal["sci_ricd", "sci", "none"]
Fusion = Literal["iaicd", "iaicd_paper", "guide", "add"]

_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16, "float16": jnp.float16, "float64": jnp.float64}


@dataclasses.dataclass(frozen=True)
class LDCNetConfig:
    """Every architectural choice of LDCNet.

    Attributes:
      variant: ``"official"`` (the released network, loads its checkpoints) or
        ``"paper"`` (the equations: RICD as Eq. 7, one convolution difference without
        PReLUs; IAICD with per-pixel gates centred on the input).
      enhancer: ``"sci_ricd"`` (released), ``"sci"`` (SCI without RICD) or ``"none"``.
      fusion: ``None`` picks the variant's IAICD; or ``"iaicd"``, ``"iaicd_paper"``,
        ``"guide"`` (GuideNet), ``"add"``.
      ricd_kernels: (k1, k2) of the RICD branch, k1 > k2, odd.
      stages: enhancer stages (the RICD recurrence).
      illu_out: the enhancer's output ``m`` from its last features ``f`` in (0, 1) and
        its stage input ``u``: ``None`` picks the enhancer's own (``"sigmoid"`` for
        ``"sci_ricd"``, as released; ``"clamp"`` for ``"sci"``), or ``"sigmoid"``
        (``sigmoid(f + u)``) or ``"clamp"`` (SCI's ``clamp(f + u, 1e-4, 1)``). On the
        first stage ``u`` is the grey image in [0, 1], so ``"sigmoid"`` keeps the
        illumination in (sigmoid(0), sigmoid(2)) = (0.5, 0.881): the enhanced image is
        at most 2x brighter and the map's range spans at most 1.76x, whatever the
        training. ``"clamp"`` lets it fall to the image itself (gain up to 1 / x).
      bc: base width; widths are 2, 4, 8, 16, 16, 16 x bc.
      first_stride: 1, or 2 for the paper's "halved" ablation (the depth is
        upsampled bilinearly back to the input size).
      attention: position attention after IAICD (released: yes).
      guide_kernel_size: GuideNet's kernel-predicting conv (1 in GNS).
      size_policy: ``"error"`` on sizes that are not multiples of 16 * first_stride,
        or ``"pad"`` (edge-pad, run, crop back).
      use_scan: run the enhancer stages under ``lax.scan`` instead of unrolled.
      dtype: compute dtype (``"float32"``, ``"bfloat16"``); param_dtype: storage.
      conv_impl: how the layers' convolution weight gradients are computed (the same
        numbers in every case): ``"auto"`` (default: per layer and backend,
        ``ops.conv_select.select_conv_impl``; the blocked form for the large layers on
        XLA:CPU), ``"xla"`` (``ops.conv2d``, XLA's own) or ``"fast_wgrad"``
        (``ops.conv_vjp.conv2d_fast_wgrad`` everywhere: blocked matrix products).
    """

    variant: Variant = "official"
    enhancer: Enhancer = "sci_ricd"
    fusion: Fusion | None = None
    ricd_kernels: tuple[int, int] = (5, 3)
    stages: int = 3
    illu_out: IlluOut | None = None
    bc: int = 16
    first_stride: int = 1
    attention: bool = True
    guide_kernel_size: int = 1
    size_policy: Literal["error", "pad"] = "error"
    use_scan: bool = False
    dtype: str = "float32"
    param_dtype: str = "float32"
    conv_impl: ConvImpl = "auto"

    def __post_init__(self):
        if self.variant not in ("official", "paper"):
            raise ValueError(f"variant must be 'official' or 'paper', got {self.variant!r}")
        if self.enhancer not in ("sci_ricd", "sci", "none"):
            raise ValueError(f"enhancer must be 'sci_ricd', 'sci' or 'none', got {self.enhancer!r}")
        if self.illu_out not in (None, "sigmoid", "clamp"):
            raise ValueError(f"illu_out must be None, 'sigmoid' or 'clamp', got {self.illu_out!r}")
        if self.resolved_fusion not in ("iaicd", "iaicd_paper", "guide", "add"):
            raise ValueError(f"unknown fusion {self.fusion!r}")
        if self.first_stride not in (1, 2):
            raise ValueError(f"first_stride must be 1 or 2, got {self.first_stride}")
        if self.size_policy not in ("error", "pad"):
            raise ValueError(f"size_policy must be 'error' or 'pad', got {self.size_policy!r}")
        if self.conv_impl not in CONV_IMPLS:
            raise ValueError(f"conv_impl must be one of {', '.join(CONV_IMPLS)}; got {self.conv_impl!r}")
        for name in ("dtype", "param_dtype"):
            if getattr(self, name) not in _DTYPES:
                raise ValueError(f"{name} must be one of {sorted(_DTYPES)}, got {getattr(self, name)!r}")
        object.__setattr__(self, "ricd_kernels", tuple(int(k) for k in self.ricd_kernels))

    @property
    def resolved_fusion(self) -> str:
        if self.fusion is not None:
            return self.fusion
        return "iaicd" if self.variant == "official" else "iaicd_paper"

    @property
    def multiple(self) -> int:
        return 16 * self.first_stride

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any]) -> "LDCNetConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(cfg) - names)
        if unknown:
            raise ValueError(f"unknown LDCNet config fields {unknown}; known: {sorted(names)}")
        return cls(**dict(cfg))


# The paper's ablation rows (Tables "LDCNet-i..iv" and "diverse-kernel RICD").
PRESETS: dict[str, dict[str, Any]] = {
    "official": dict(variant="official"),
    "paper": dict(variant="paper"),
    "ldcnet_i": dict(variant="paper", enhancer="sci", fusion="guide"),
    "ldcnet_ii": dict(variant="paper", enhancer="sci_ricd", fusion="guide"),
    "ldcnet_iii": dict(variant="paper", enhancer="sci", fusion="iaicd_paper"),
    "ldcnet_iv": dict(variant="paper", enhancer="sci_ricd", fusion="iaicd_paper"),
    "ricd_3_1": dict(variant="paper", enhancer="sci_ricd", fusion="guide", ricd_kernels=(3, 1)),
    "ricd_5_3": dict(variant="paper", enhancer="sci_ricd", fusion="guide", ricd_kernels=(5, 3)),
    "ricd_7_5": dict(variant="paper", enhancer="sci_ricd", fusion="guide", ricd_kernels=(7, 5)),
    "ricd_7_3": dict(variant="paper", enhancer="sci_ricd", fusion="guide", ricd_kernels=(7, 3)),
}


def preset(name: str, **overrides: Any) -> LDCNetConfig:
    """A named configuration (``PRESETS``) with field overrides, e.g. ``preset("ldcnet_iv", bc=4)``."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; known: {sorted(PRESETS)}")
    return LDCNetConfig(**{**PRESETS[name], **overrides})


# The segments ``LDCNet`` can recompute in the backward pass (grouped by module, in
# forward order within each), with N for the resolution 1/N of each one's output
# (relative to ``first_stride``). Widths at most double a level while pixels fall 4x, so
# the finest segments hold most of the activations for a small share of the FLOPs
# (``benchmarks/README.md``, "Recomputing only the full-resolution segments").
REMAT_SEGMENTS: dict[str, int] = {
    **{f"img_encoder.{k}": 2**k for k in range(5)},
    **{f"img_decoder.{k}": 2 ** (3 - k) for k in range(4)},
    **{f"depth_encoder.{k}": 2**k for k in range(5)},
    **{f"fusion.{k}": 2**k for k in range(4)},
    **{f"depth_decoder.{k}": 2 ** (3 - k) for k in range(4)},
}


def select_remat_segments(spec: str) -> tuple[str, ...]:
    """The ``REMAT_SEGMENTS`` names that ``spec`` picks, in that dict's order.

    ``spec`` is a comma-separated list of shell-style patterns over the names
    (``fnmatch``: ``"*"`` is all 22; ``"*encoder.0,fusion.0,*decoder.3"`` is the
    full-resolution ones), or ``"level<=1/2"``-style resolution filters
    (``level<=1/N``: every segment whose output is at 1/N or finer).

    Raises:
      ValueError: an empty spec, or a pattern or filter that picks no segment
        (the message lists the names).
    """
    chosen: set[str] = set()
    entries = [e.strip() for e in spec.split(",") if e.strip()]
    if not entries:
        raise ValueError("train.remat_segments is empty; use '*' for all segments or list patterns")
    for entry in entries:
        if entry.startswith("level<="):
            denom = entry.removeprefix("level<=").strip().removeprefix("1/")
            if not denom.isdigit():
                raise ValueError(f"remat segment filter {entry!r} is not of the form level<=1/N")
            picked = {n for n, level in REMAT_SEGMENTS.items() if level <= int(denom)}
        else:
            picked = set(fnmatch.filter(REMAT_SEGMENTS, entry))
        if not picked:
            raise ValueError(
                f"remat segment pattern {entry!r} matches none of LDCNet's segments: "
                f"{', '.join(REMAT_SEGMENTS)}"
            )
        chosen |= picked
    return tuple(n for n in REMAT_SEGMENTS if n in chosen)


def _make_fusion(cfg: LDCNetConfig, channels: int, level: int, kw: dict) -> nnx.Module:
    kind = cfg.resolved_fusion
    if kind in ("iaicd", "iaicd_paper"):
        form = "released" if kind == "iaicd" else "paper"
        return IAICDFusion(channels, level, form=form, attention=cfg.attention, **kw)
    if kind == "guide":
        return GuideFusion(channels, kernel_size=cfg.guide_kernel_size, **kw)
    return AddFusion()


class LDCNet(nnx.Module):
    """The whole network. ``model(rgb, gray, sparse)`` returns a dict:

    - ``depth``: (N, H, W, 1) metres (float32);
    - ``illumination``: (N, H, W, 1) the first stage's m (ones without enhancer);
    - ``enhanced``: (N, H, W, 3) ``clamp(rgb / illumination, 0, 1)``;
    - ``stage_inputs``, ``stage_illuminations``: lists of (N, H, W, 1), one per stage.

    ``model.train()`` uses and updates batch statistics; ``model.eval()`` the running ones.
    """

    def __init__(self, config: LDCNetConfig | Mapping[str, Any] | None = None, *, rngs: nnx.Rngs):
        if config is None:
            config = LDCNetConfig()
        elif not isinstance(config, LDCNetConfig):
            config = LDCNetConfig.from_mapping(config)
        self.config = config
        cfg = config
        kw = dict(dtype=_DTYPES[cfg.dtype], param_dtype=_DTYPES[cfg.param_dtype], rngs=rngs)
        bc, s = cfg.bc, cfg.first_stride
        w1, w2, w3, w4 = 4 * bc, 8 * bc, 16 * bc, 16 * bc

        self.enhancer: StagedEnhancer | None = (
            ldcnet_enhancer(
                cfg.enhancer, ricd_kernels=cfg.ricd_kernels, ricd_form=cfg.variant, stages=cfg.stages,
                illu_out=cfg.illu_out, use_scan=cfg.use_scan, param_dtype=kw["param_dtype"], rngs=rngs,
            )
            if cfg.enhancer != "none"
            else None
        )

        def encoder():
            return nnx.List([
                ResLayer(2 * bc, w1, stride=1, **kw),
                ResLayer(w1, w2, stride=2, **kw),
                ResLayer(w2, w3, stride=2, **kw),
                ResLayer(w3, w4, stride=2, **kw),
                ResLayer(w4, w4, stride=2, **kw),
            ])

        def decoder():
            # Applied deepest first: 1/16 -> 1/8 -> 1/4 -> 1/2 -> 1/1 (relative to first_stride).
            return nnx.List([DeconvBN(w4, w4, **kw), DeconvBN(w4, w3, **kw), DeconvBN(w3, w2, **kw), DeconvBN(w2, w1, **kw)])

        self.conv_img = ConvBN(3, 2 * bc, 5, stride=s, use_bias=False, **kw)
        self.img_encoder = encoder()
        self.img_decoder = decoder()
        self.conv_lidar = Conv(1, 2 * bc, 5, stride=s, use_bias=True, **kw)
        self.depth_encoder = encoder()
        self.fusions = nnx.List([_make_fusion(cfg, w, s * lvl, kw) for w, lvl in zip((w1, w2, w3, w4), (1, 2, 4, 8))])
        self.depth_decoder = decoder()
        self.dec1 = ConvBN(w1, 2 * bc, 3, use_bias=True, **kw)
        self.refine = BasicBlock(2 * bc, 2 * bc, final_relu=False, **kw)
        self.out_conv = Conv(2 * bc, 1, 3, use_bias=True, **kw)
        if cfg.conv_impl != "auto":  # the layers' own default
            self.set_attributes(conv_impl=cfg.conv_impl, raise_if_not_found=False)
        # Train-time switches (``train.remat`` / ``train.remat_impl`` /
        # ``train.remat_segments``, set by ``train_step.make_train_step``): False, or how
        # the encoder layers, decoder steps and fusions are recomputed in the backward
        # pass, "checkpoint" (True) or "tied"; and which of them (``REMAT_SEGMENTS``
        # names; None: all).
        self.remat: bool | str = False
        self.remat_segments: tuple[str, ...] | None = None

    def _segment(self, name: str, module: nnx.Module, *args: jax.Array) -> jax.Array:
        """``module(*args)``; with ``remat``, and ``name`` among ``remat_segments``, the
        backward pass keeps only the segment's inputs and recomputes what is inside it:
        under ``nnx.remat`` ("checkpoint" or True), or under
        ``models.remat.tied_remat_call`` ("tied"; the form XLA:CPU keeps)."""
        if not self.remat or (self.remat_segments is not None and name not in self.remat_segments):
            return module(*args)
        if self.remat == "tied":
            return tied_remat_call(module, *args)
        if self.remat is True or self.remat == "checkpoint":
            return nnx.remat(lambda m, *a: m(*a))(module, *args)
        raise ValueError(f"LDCNet.remat must be False, True, 'checkpoint' or 'tied'; got {self.remat!r}")

    def _check_inputs(self, rgb: jax.Array, gray: jax.Array, sparse: jax.Array) -> None:
        for name, a, c in (("rgb", rgb, 3), ("gray", gray, 1), ("sparse", sparse, 1)):
            if a.ndim != 4 or a.shape[-1] != c:
                raise ValueError(f"{name} must be (N, H, W, {c}), got shape {tuple(a.shape)}")
        if not (rgb.shape[:3] == gray.shape[:3] == sparse.shape[:3]):
            raise ValueError(
                f"rgb, gray and sparse must share N, H, W; got {rgb.shape}, {gray.shape}, {sparse.shape}"
            )

    def __call__(self, rgb: jax.Array, gray: jax.Array, sparse: jax.Array) -> dict[str, Any]:
        self._check_inputs(rgb, gray, sparse)
        h, w = rgb.shape[1:3]
        m = self.config.multiple
        if h % m or w % m:
            if self.config.size_policy == "error":
                raise ValueError(
                    f"LDCNet needs H and W divisible by {m}, got {h}x{w}; pad the inputs or set "
                    f"size_policy='pad'"
                )
            ph, pw = -h % m, -w % m
            pad = lambda a: jnp.pad(a, ((0, 0), (0, ph), (0, pw), (0, 0)), mode="edge")
            zpad = lambda a: jnp.pad(a, ((0, 0), (0, ph), (0, pw), (0, 0)))
            out = self._forward(pad(rgb), pad(gray), zpad(sparse))
            crop = lambda a: a[:, :h, :w]
            return {
                k: [crop(e) for e in v] if isinstance(v, list) else crop(v) for k, v in out.items()
            }
        return self._forward(rgb, gray, sparse)

    def _forward(self, rgb: jax.Array, gray: jax.Array, sparse: jax.Array) -> dict[str, Any]:
        if self.enhancer is not None:
            stage_inputs, stage_illus = self.enhancer(gray.astype(jnp.float32))
            illumination = stage_illus[0]
        else:
            stage_inputs, stage_illus = [], []
            illumination = jnp.ones_like(gray, jnp.float32)
        enhanced = jnp.clip(rgb / illumination, 0.0, 1.0)

        img_feats = []
        f = self.conv_img(enhanced)
        for k, layer in enumerate(self.img_encoder):
            f = self._segment(f"img_encoder.{k}", layer, f)
            img_feats.append(f)
        # Additive skips: mix_4 = up(c5) + c4, ..., mix_1 = up(mix_2) + c1.
        mixes = []
        f = img_feats[4]
        for k, (up, skip) in enumerate(zip(self.img_decoder, img_feats[3::-1])):
            f = self._segment(f"img_decoder.{k}", up, f) + skip
            mixes.append(f)
        mixes = mixes[::-1]  # mix_1 .. mix_4

        c0_lidar = jax.nn.relu(self.conv_lidar(sparse))
        d = c0_lidar
        fused = []
        for k, layer in enumerate(self.depth_encoder):
            d = self._segment(f"depth_encoder.{k}", layer, d)
            if k < 4:
                d = self._segment(f"fusion.{k}", self.fusions[k], d, mixes[k], illumination)
                fused.append(d)
        f = img_feats[4] + d
        for k, (up, skip) in enumerate(zip(self.depth_decoder, fused[::-1])):
            f = self._segment(f"depth_decoder.{k}", up, f) + skip
        f = self.dec1(f) + c0_lidar
        depth = self.out_conv(self.refine(f)).astype(jnp.float32)
        if self.config.first_stride != 1:
            n, h, w, _ = rgb.shape
            depth = jax.image.resize(depth, (n, h, w, 1), method="bilinear")
        return {
            "depth": depth,
            "illumination": illumination,
            "enhanced": enhanced,
            "stage_inputs": list(stage_inputs),
            "stage_illuminations": list(stage_illus),
        }


def count_params(model: nnx.Module) -> int:
    """Number of trainable parameters (shared blocks counted once)."""
    return sum(int(x.size) for x in jax.tree.leaves(nnx.state(model, nnx.Param)))
