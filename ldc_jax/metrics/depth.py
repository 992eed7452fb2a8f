"""Depth-completion metrics in NumPy (float64), released-LDCNet and KITTI-devkit forms.

Conventions (see ``shared/design/metrics.md``). For one image, over the pixels
with ground truth ``g > 0`` (and inside ``mask`` when one is given), with the
prediction first clipped at 0 as the released ``test.py`` does (``p = max(pred, 0)``):

* ``rmse = sqrt(mean (g - p)^2)``, ``mae = mean |g - p|`` (metres).
* ``irmse`` / ``imae`` (released form): on ``1 / max(p, 1)`` and ``1 / max(g, 1)``,
  i.e. both depths clamped at 1 m before inverting (1/m). Always finite.
* ``irmse_kitti`` / ``imae_kitti`` (devkit form): on ``1/g - 1/p`` with no clamp
  (1/m). A zero prediction makes them ``inf``, as the devkit would (it fills
  prediction holes first, see :func:`kitti_fill_holes`).
* ``absrel = mean |g - p| / g`` (released "mre", devkit "abs relative").
* ``sqrel = mean (g - p)^2 / g`` (Monodepth convention, metres);
  ``sqrel_kitti = mean (g - p)^2 / g^2`` (devkit "squared relative", unitless).
* ``rmse_log = sqrt(mean (ln g - ln p)^2)`` (natural log, devkit / Monodepth);
  ``rmse_log10 = sqrt(mean (log10 g - log10 p)^2)`` (the released "rmse_log").
  ``log_mae = mean |ln g - ln p|`` and ``silog = sqrt(mean d^2 - (mean d)^2)``
  with ``d = ln g - ln p`` are the devkit's other two log metrics (silog not x100).
* ``delta_k = mean(max(g/p, p/g) < 1.25^k)``, k = 1, 2, 3 (strictly less).

Logs of zero predictions: the released code takes ``log10`` of the clipped
prediction with no epsilon, so one prediction of 0 at a valid pixel makes its
``rmse_log10`` ``inf``; the devkit does the same with ``ln`` and ``1/p``. This
module does exactly that (no epsilon, no clamp): ``rmse_log``, ``rmse_log10``,
``log_mae``, ``irmse_kitti`` and ``imae_kitti`` become ``inf`` and ``silog``
``nan``, while the released ``irmse``/``imae`` stay finite and ``delta_k``
counts such pixels as failures (``g/0 = inf``). ``zero_pred`` counts those
pixels so an ``inf`` can be explained. An image with no valid pixel gives
``count = 0`` and ``nan`` metrics and is left out of the per-image mean.

``DepthMetrics`` accumulates images. Its per-image mean (every image weighs the
same) is what the paper and the devkit publish; ``pooled`` weighs every valid
pixel the same. Both come from float64 sums of per-pixel terms, so
``pooled["rmse"] = sqrt(sum (g-p)^2 / sum count)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

# Metric keys in table order; ``count`` and ``zero_pred`` come after them.
METRIC_KEYS = (
    "rmse",
    "mae",
    "irmse",
    "imae",
    "irmse_kitti",
    "imae_kitti",
    "absrel",
    "sqrel",
    "sqrel_kitti",
    "rmse_log",
    "rmse_log10",
    "log_mae",
    "silog",
    "delta1",
    "delta2",
    "delta3",
)

# Per-pixel terms whose sums give every metric.
_TERM_KEYS = (
    "sq",
    "abs",
    "inv_sq",
    "inv_abs",
    "inv_sq_kitti",
    "inv_abs_kitti",
    "rel_abs",
    "rel_sq",
    "rel_sq_kitti",
    "log_sq",
    "log_abs",
    "log_diff",
    "log10_sq",
    "delta1",
    "delta2",
    "delta3",
    "zero_pred",
)

# Keys scaled by 1000 in KITTI units: metres -> mm and 1/m -> 1/km.
_KITTI_SCALED = ("rmse", "mae", "irmse", "imae", "irmse_kitti", "imae_kitti")

DEFAULT_DARK_THRESHOLD = 0.1
DEFAULT_BRIGHT_THRESHOLD = 0.9
DEFAULT_DEPTH_EDGES = (10.0, 30.0, 80.0)
LUMA_BINS = ("dark", "normal", "overexposed")


def _pixel_terms(p: np.ndarray, g: np.ndarray) -> dict[str, np.ndarray]:
    """Per-pixel terms on 1-D float64 arrays: ``p`` clipped prediction (>= 0), ``g`` > 0."""
    err = g - p
    sq = err * err
    ab = np.abs(err)
    # Released form: both depths clamped at 1 m before inverting.
    inv_rel = 1.0 / np.maximum(g, 1.0) - 1.0 / np.maximum(p, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_kitti = 1.0 / g - 1.0 / p  # p == 0 -> -inf, as the devkit
        log_diff = np.log(g) - np.log(p)  # p == 0 -> +inf
        log10_diff = np.log10(g) - np.log10(p)
        thresh = np.maximum(g / p, p / g)  # p == 0 -> inf: a failure for every k
    return {
        "sq": sq,
        "abs": ab,
        "inv_sq": inv_rel * inv_rel,
        "inv_abs": np.abs(inv_rel),
        "inv_sq_kitti": inv_kitti * inv_kitti,
        "inv_abs_kitti": np.abs(inv_kitti),
        "rel_abs": ab / g,
        "rel_sq": sq / g,
        "rel_sq_kitti": sq / (g * g),
        "log_sq": log_diff * log_diff,
        "log_abs": np.abs(log_diff),
        "log_diff": log_diff,
        "log10_sq": log10_diff * log10_diff,
        "delta1": (thresh < 1.25).astype(np.float64),
        "delta2": (thresh < 1.25**2).astype(np.float64),
        "delta3": (thresh < 1.25**3).astype(np.float64),
        "zero_pred": (p <= 0.0).astype(np.float64),
    }


def _empty_sums() -> dict[str, float]:
    sums = {k: 0.0 for k in _TERM_KEYS}
    sums["count"] = 0.0
    return sums


def _sum_terms(terms: dict[str, np.ndarray]) -> dict[str, float]:
    sums = {k: float(np.sum(terms[k], dtype=np.float64)) for k in _TERM_KEYS}
    sums["count"] = float(terms["sq"].size)
    return sums


def _binned_sums(terms: dict[str, np.ndarray], labels: np.ndarray, nbins: int) -> list[dict]:
    """Sums of each term per label 0..nbins-1 (labels < 0 are left out)."""
    keep = labels >= 0
    lab = labels[keep]
    counts = np.bincount(lab, minlength=nbins)
    per_key = {
        k: np.bincount(lab, weights=terms[k][keep], minlength=nbins) for k in _TERM_KEYS
    }
    out = []
    for b in range(nbins):
        sums = {k: float(per_key[k][b]) for k in _TERM_KEYS}
        sums["count"] = float(counts[b])
        out.append(sums)
    return out


def _add_sums(into: dict[str, float], other: dict[str, float]) -> None:
    for k, v in other.items():
        into[k] += v


def _metrics_from_sums(s: dict[str, float]) -> dict[str, float | int]:
    """Metrics from the sums of per-pixel terms; ``nan`` when there is no pixel."""
    n = s["count"]
    out: dict[str, float | int] = {}
    if n <= 0:
        out.update({k: math.nan for k in METRIC_KEYS})
        out["count"] = 0
        out["zero_pred"] = 0
        return out
    mean = {k: s[k] / n for k in _TERM_KEYS}
    out["rmse"] = math.sqrt(mean["sq"])
    out["mae"] = mean["abs"]
    out["irmse"] = math.sqrt(mean["inv_sq"])
    out["imae"] = mean["inv_abs"]
    out["irmse_kitti"] = math.sqrt(mean["inv_sq_kitti"])
    out["imae_kitti"] = mean["inv_abs_kitti"]
    out["absrel"] = mean["rel_abs"]
    out["sqrel"] = mean["rel_sq"]
    out["sqrel_kitti"] = mean["rel_sq_kitti"]
    out["rmse_log"] = math.sqrt(mean["log_sq"])
    out["rmse_log10"] = math.sqrt(mean["log10_sq"])
    out["log_mae"] = mean["log_abs"]
    var = mean["log_sq"] - mean["log_diff"] ** 2
    if math.isnan(var) or math.isinf(mean["log_diff"]):
        out["silog"] = math.nan
    else:
        # Rounding can leave a tiny negative variance for near-constant d.
        out["silog"] = math.sqrt(max(var, 0.0))
    out["delta1"] = mean["delta1"]
    out["delta2"] = mean["delta2"]
    out["delta3"] = mean["delta3"]
    out["count"] = int(round(n))
    out["zero_pred"] = int(round(s["zero_pred"]))
    return out


def _valid_pixels(
    pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(valid mask, clipped prediction at valid pixels, gt at valid pixels), float64."""
    if not np.all(np.isfinite(pred)):
        raise ValueError("prediction holds non-finite values")
    if not np.all(np.isfinite(gt)):
        raise ValueError("ground truth holds non-finite values")
    valid = gt > 0
    if mask is not None:
        valid &= mask
    p = np.maximum(pred[valid], 0.0)  # released: pred[pred < 0] = 0
    g = gt[valid]
    return valid, p, g


def image_metrics(pred: ArrayLike, gt: ArrayLike, *, mask: ArrayLike | None = None) -> dict:
    """All metrics of one image (any shape, ``pred`` and ``gt`` equal), metres and 1/m.

    Args:
      pred: predicted depth in metres; values below 0 are clipped to 0.
      gt: ground-truth depth in metres; pixels with ``gt > 0`` count.
      mask: optional boolean array of the same shape; only pixels where it is
        true (and ``gt > 0``) count.

    Returns:
      ``{metric: float}`` for every key of :data:`METRIC_KEYS`, plus ``count``
      (valid pixels) and ``zero_pred`` (valid pixels whose clipped prediction is 0).
    """
    p_all = np.asarray(pred, dtype=np.float64)
    g_all = np.asarray(gt, dtype=np.float64)
    if p_all.shape != g_all.shape:
        raise ValueError(f"pred and gt differ in shape: {p_all.shape} vs {g_all.shape}")
    m = None
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape != g_all.shape:
            raise ValueError(f"mask has shape {m.shape}, gt {g_all.shape}")
    _, p, g = _valid_pixels(p_all, g_all, m)
    return _metrics_from_sums(_sum_terms(_pixel_terms(p, g)))


def to_kitti_units(metrics):
    """A copy with rmse/mae in mm and irmse/imae (both forms) in 1/km (x 1000).

    Takes a flat metrics dict or a whole :meth:`DepthMetrics.result` (nested
    dicts and lists are converted throughout; a top-level ``units`` entry is
    updated). Other metrics are unitless or stay in metres.
    """
    if isinstance(metrics, dict):
        out = {}
        for k, v in metrics.items():
            if isinstance(v, (dict, list)):
                out[k] = to_kitti_units(v)
            elif k in _KITTI_SCALED and isinstance(v, (int, float)) and not isinstance(v, bool):
                out[k] = float(v) * 1000.0
            elif k == "units" and v == "m":
                out[k] = "kitti"
            else:
                out[k] = v
        return out
    if isinstance(metrics, list):
        return [to_kitti_units(v) for v in metrics]
    return metrics


def _as_batch(x: ArrayLike, what: str) -> np.ndarray:
    """(H, W), (H, W, 1) or (N, H, W, 1) as (N, H, W)."""
    a = np.asarray(x)
    if a.ndim == 2:
        return a[None]
    if a.ndim == 3 and a.shape[-1] == 1:
        return a[None, ..., 0]
    if a.ndim == 4 and a.shape[-1] == 1:
        return a[..., 0]
    raise ValueError(f"{what} must be (H, W), (H, W, 1) or (N, H, W, 1), got shape {a.shape}")


def kitti_fill_holes(pred: ArrayLike) -> np.ndarray:
    """Fill prediction holes (values <= 0) the way the KITTI devkit does before scoring.

    In each row, a run of holes between two valid pixels takes the smaller of
    the two; holes before the first / after the last valid pixel of a row copy
    that pixel. Then empty rows above the first / below the last non-empty row
    copy that row. Empty rows between non-empty ones stay holes: the devkit
    leaves them at -1, this function at 0 (so the released clip at 0 gives the
    same prediction either way). A prediction with no valid pixel stays all 0.

    Args:
      pred: (H, W) or (H, W, 1) depth in metres.

    Returns:
      float64 array of the input's shape.
    """
    a = np.asarray(pred, dtype=np.float64)
    squeeze = a.ndim == 3 and a.shape[-1] == 1
    d = a[..., 0] if squeeze else a
    if d.ndim != 2:
        raise ValueError(f"kitti_fill_holes needs (H, W) or (H, W, 1), got {a.shape}")
    h, w = d.shape
    valid = d > 0
    cols = np.arange(w)
    # Index of the nearest valid pixel at or left of / right of each position.
    left = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)
    right = np.minimum.accumulate(np.where(valid, cols, w)[:, ::-1], axis=1)[:, ::-1]
    left_val = np.where(left >= 0, np.take_along_axis(d, np.clip(left, 0, w - 1), 1), np.inf)
    right_val = np.where(right < w, np.take_along_axis(d, np.clip(right, 0, w - 1), 1), np.inf)
    filled = np.minimum(left_val, right_val)  # one side missing -> the other side's value
    filled = np.where(np.isinf(filled), 0.0, filled)  # rows with no valid pixel
    filled = np.where(valid, d, filled)
    nonempty = np.flatnonzero(valid.any(axis=1))
    if nonempty.size:
        first, last = nonempty[0], nonempty[-1]
        filled[:first] = filled[first]
        filled[last + 1 :] = filled[last]
    return filled[..., None] if squeeze else filled


class DepthMetrics:
    """Accumulates depth metrics over images, with a night-aware breakdown.

    Args:
      dark_threshold: pixels whose input luma (on [0, 1]) is ``< dark_threshold``
        are ``dark``.
      bright_threshold: pixels whose luma is ``> bright_threshold`` are
        ``overexposed``; the rest are ``normal``.
      depth_edges: increasing inner edges in metres of the ground-truth depth
        bins; ``(10, 30, 80)`` gives ``[0, 10)``, ``[10, 30)``, ``[30, 80)`` and
        ``[80, inf)``, so the bins partition the valid pixels.

    Luma is the released loader's grey image (``image_io.gray_of``: OpenCV
    RGB->GRAY of the 8-bit image / 255); uint8 luma is divided by 255.
    """

    def __init__(
        self,
        *,
        dark_threshold: float = DEFAULT_DARK_THRESHOLD,
        bright_threshold: float = DEFAULT_BRIGHT_THRESHOLD,
        depth_edges: Sequence[float] = DEFAULT_DEPTH_EDGES,
    ) -> None:
        if not 0.0 <= dark_threshold <= bright_threshold <= 1.0:
            raise ValueError(
                "need 0 <= dark_threshold <= bright_threshold <= 1, got "
                f"{dark_threshold} and {bright_threshold}"
            )
        edges = tuple(float(e) for e in depth_edges)
        if any(not math.isfinite(e) or e <= 0 for e in edges) or any(
            b <= a for a, b in zip(edges, edges[1:])
        ):
            raise ValueError(f"depth_edges must be positive, finite and increasing, got {edges}")
        self.dark_threshold = float(dark_threshold)
        self.bright_threshold = float(bright_threshold)
        self.depth_edges = edges
        lows = (0.0,) + edges
        self.depth_labels = tuple(f"{lo:g}-{hi:g} m" for lo, hi in zip(lows, edges)) + (
            f">={edges[-1]:g} m" if edges else ">=0 m",
        )
        self.reset()

    def reset(self) -> None:
        self._per_image: list[dict] = []
        self._image_sums: list[dict[str, float]] = []
        self._pooled = _empty_sums()
        self._luma = [_empty_sums() for _ in LUMA_BINS]
        self._depth = [_empty_sums() for _ in self.depth_labels]
        self._luma_missing = 0

    def __len__(self) -> int:
        return len(self._per_image)

    def _luma_labels(self, luma: np.ndarray) -> np.ndarray:
        lab = np.ones(luma.shape, dtype=np.int64)  # normal
        lab[luma < self.dark_threshold] = 0
        lab[luma > self.bright_threshold] = 2
        return lab

    def add(
        self,
        pred: ArrayLike,
        gt: ArrayLike,
        *,
        luma: ArrayLike | None = None,
        mask: ArrayLike | None = None,
        name: str | Sequence[str] | None = None,
    ) -> list[dict]:
        """Add one image or a batch; returns the per-image metric dicts added.

        Args:
          pred, gt: depth in metres, (H, W), (H, W, 1) or (N, H, W, 1), one shape.
          luma: the input image's luma on [0, 1] (or uint8), same shape; without
            it the pixels are counted in ``breakdown["luma_missing_count"]``.
          mask: optional boolean array of the same shape restricting the pixels.
          name: a name per image (a sequence for a batch); a single string for
            a batch becomes ``name[i]``; default ``image_<index>``.
        """
        p_b = _as_batch(pred, "pred").astype(np.float64)
        g_b = _as_batch(gt, "gt").astype(np.float64)
        if p_b.shape != g_b.shape:
            raise ValueError(f"pred and gt differ in shape: {p_b.shape} vs {g_b.shape}")
        n = p_b.shape[0]
        m_b = None
        if mask is not None:
            m_b = _as_batch(mask, "mask").astype(bool)
            if m_b.shape != g_b.shape:
                raise ValueError(f"mask has shape {m_b.shape}, gt {g_b.shape}")
        l_b = None
        if luma is not None:
            l_raw = _as_batch(luma, "luma")
            if l_raw.shape != g_b.shape:
                raise ValueError(f"luma has shape {l_raw.shape}, gt {g_b.shape}")
            if l_raw.dtype == np.uint8:
                l_b = l_raw.astype(np.float64) / 255.0
            else:
                l_b = l_raw.astype(np.float64)
                if not np.all(np.isfinite(l_b)) or l_b.min() < 0.0 or l_b.max() > 1.0:
                    raise ValueError("luma must lie in [0, 1] (or be uint8)")
        if name is None:
            names = [f"image_{len(self._per_image) + i}" for i in range(n)]
        elif isinstance(name, str):
            names = [name] if n == 1 else [f"{name}[{i}]" for i in range(n)]
        else:
            names = [str(x) for x in name]
            if len(names) != n:
                raise ValueError(f"{len(names)} names for {n} images")

        added = []
        for i in range(n):
            valid, p, g = _valid_pixels(p_b[i], g_b[i], None if m_b is None else m_b[i])
            terms = _pixel_terms(p, g)
            sums = _sum_terms(terms)
            _add_sums(self._pooled, sums)
            depth_lab = np.searchsorted(np.asarray(self.depth_edges), g, side="right")
            for b, s in enumerate(_binned_sums(terms, depth_lab, len(self.depth_labels))):
                _add_sums(self._depth[b], s)
            if l_b is None:
                self._luma_missing += int(p.size)
            else:
                luma_lab = self._luma_labels(l_b[i][valid])
                for b, s in enumerate(_binned_sums(terms, luma_lab, len(LUMA_BINS))):
                    _add_sums(self._luma[b], s)
            entry = {"name": names[i], **_metrics_from_sums(sums)}
            self._per_image.append(entry)
            self._image_sums.append(sums)
            added.append(dict(entry))
        return added

    def result(self) -> dict:
        """Everything accumulated so far (metres and 1/m; see :func:`to_kitti_units`).

        Returns a dict with ``per_image_mean`` (each metric averaged over the
        images that have a valid pixel; its ``count`` and ``zero_pred`` are
        totals), ``pooled`` (over all valid pixels), ``per_image`` (list of
        dicts with ``name``), ``breakdown`` (``luma``: dark/normal/overexposed,
        ``depth``: one entry per gt-depth bin, both pooled over pixels;
        ``thresholds``; ``luma_missing_count``), ``n_images``,
        ``n_images_empty`` and ``units``.
        """
        scored = [e for e in self._per_image if e["count"] > 0]
        mean: dict[str, float | int] = {}
        for k in METRIC_KEYS:
            mean[k] = float(np.mean([e[k] for e in scored])) if scored else math.nan
        mean["count"] = int(sum(e["count"] for e in scored))
        mean["zero_pred"] = int(sum(e["zero_pred"] for e in scored))
        lows = (0.0,) + self.depth_edges
        return {
            "units": "m",
            "n_images": len(self._per_image),
            "n_images_empty": len(self._per_image) - len(scored),
            "per_image_mean": mean,
            "pooled": _metrics_from_sums(self._pooled),
            "per_image": [dict(e) for e in self._per_image],
            "breakdown": {
                "thresholds": {
                    "luma": "OpenCV RGB->GRAY of the 8-bit input / 255, on [0, 1]",
                    "dark_below": self.dark_threshold,
                    "overexposed_above": self.bright_threshold,
                    "depth_edges_m": list(lows) + [math.inf],
                    "depth_bins": "[lo, hi) of ground-truth depth",
                },
                "luma": {
                    lab: _metrics_from_sums(s) for lab, s in zip(LUMA_BINS, self._luma)
                },
                "depth": {
                    lab: _metrics_from_sums(s) for lab, s in zip(self.depth_labels, self._depth)
                },
                "luma_missing_count": self._luma_missing,
            },
        }


# Markdown columns: key, header, unit kind.
_COLUMNS = (
    ("rmse", "RMSE", "len"),
    ("mae", "MAE", "len"),
    ("irmse", "iRMSE", "inv"),
    ("imae", "iMAE", "inv"),
    ("irmse_kitti", "iRMSE devkit", "inv"),
    ("imae_kitti", "iMAE devkit", "inv"),
    ("absrel", "AbsRel", ""),
    ("sqrel", "SqRel (m)", ""),
    ("rmse_log", "RMSE ln", ""),
    ("rmse_log10", "RMSE log10", ""),
    ("delta1", "δ<1.25", ""),
    ("delta2", "δ<1.25²", ""),
    ("delta3", "δ<1.25³", ""),
    ("count", "pixels", "n"),
)


def _fmt(value, kind: str, units: str) -> str:
    if kind == "n":
        return str(int(value))
    v = float(value)
    if math.isnan(v):
        return "n/a"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    if kind == "len":
        return f"{v:.2f}" if units == "kitti" else f"{v:.4f}"
    if kind == "inv":
        return f"{v:.3f}" if units == "kitti" else f"{v:.6f}"
    return f"{v:.4f}"


def _table(rows: list[tuple[str, dict]], units: str, first: str) -> list[str]:
    len_u, inv_u = ("mm", "1/km") if units == "kitti" else ("m", "1/m")
    heads = [first]
    for _, head, kind in _COLUMNS:
        unit = {"len": f" ({len_u})", "inv": f" ({inv_u})"}.get(kind, "")
        heads.append(head + unit)
    lines = [
        "| " + " | ".join(heads) + " |",
        "|" + "|".join(["---"] + ["---:"] * len(_COLUMNS)) + "|",
    ]
    for label, m in rows:
        cells = [label] + [_fmt(m[key], kind, units) for key, _, kind in _COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def format_markdown(result: dict, units: str = "m", *, per_image: bool = False) -> str:
    """Markdown tables of a :meth:`DepthMetrics.result`: summary, breakdown, optionally per image.

    Args:
      result: the dict from :meth:`DepthMetrics.result` (in metres, ``units == "m"``).
      units: ``"m"`` (metres, 1/m) or ``"kitti"`` (mm, 1/km).
      per_image: also list every image.
    """
    if units not in ("m", "kitti"):
        raise ValueError(f"units must be 'm' or 'kitti', got {units!r}")
    if result.get("units", "m") != "m":
        raise ValueError("format_markdown takes the result in metres; it converts itself")
    r = to_kitti_units(result) if units == "kitti" else result
    bd = r["breakdown"]
    th = bd["thresholds"]
    n, empty = r["n_images"], r["n_images_empty"]
    lines = ["### Depth metrics", ""]
    lines += _table(
        [
            (f"per-image mean ({n - empty} images)", r["per_image_mean"]),
            ("pooled over pixels", r["pooled"]),
        ],
        units,
        "",
    )
    lines += [
        "",
        "iRMSE/iMAE: released form on 1/max(d, 1 m); devkit form on 1/d. "
        "RMSE ln: natural log (devkit); RMSE log10: the released script's rmse_log. "
        "Predictions clipped at 0; no epsilon in logs (a zero prediction gives inf).",
    ]
    if empty:
        lines.append(f"{empty} image(s) without a valid ground-truth pixel left out of the mean.")
    rows = [
        (f"luma dark (< {th['dark_below']:g})", bd["luma"]["dark"]),
        (
            f"luma normal ({th['dark_below']:g} to {th['overexposed_above']:g})",
            bd["luma"]["normal"],
        ),
        (f"luma overexposed (> {th['overexposed_above']:g})", bd["luma"]["overexposed"]),
    ]
    rows += [(f"gt depth {lab}", m) for lab, m in bd["depth"].items()]
    lines += ["", "### Breakdown (pooled over pixels)", ""]
    lines += _table(rows, units, "subset")
    if bd["luma_missing_count"]:
        lines.append("")
        lines.append(
            f"{bd['luma_missing_count']} valid pixel(s) had no input image "
            "and are not in the luma rows."
        )
    if per_image:
        lines += ["", "### Per image", ""]
        lines += _table([(e["name"], e) for e in r["per_image"]], units, "image")
    return "\n".join(lines) + "\n"


__all__ = [
    "METRIC_KEYS",
    "DepthMetrics",
    "format_markdown",
    "image_metrics",
    "kitti_fill_holes",
    "to_kitti_units",
]
