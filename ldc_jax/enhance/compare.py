"""The enhancement comparison table (the paper's NIQE / DE / PSNR / SSIM layout) for any methods.

    python -m ldc_jax.enhance compare \\
        --method identity \\
        --method "SCI (released)=../shared/fixtures/sci/medium.pt" \\
        --method "SCI (ours)=runs/enhance_sci/model" \\
        --method "SCI+RICD (ours)=runs/enhance_sci_ricd/model" \\
        --synthetic 24 --folder ../shared/fixtures/night_rgb --folder ../shared/fixtures/sci/input \\
        --figure ../shared/fixtures/night_rgb/robotcar_night_1418756721422679.png --out runs/enhance_compare

A method is ``identity`` (the input itself) or ``LABEL=WEIGHTS`` with WEIGHTS a
released SCI state dict or a model directory of ``enhance train``. Data sets:
``--synthetic N`` night renders with their day renders as the full reference
(PSNR and SSIM against the day image; NIQE and DE on the output), and each
``--folder`` of real images without reference (NIQE and DE only). The image
scores are means over the set's images, computed on the 8-bit outputs exactly
as ``enhance run`` writes them. NIQE: lower is better; DE, PSNR, SSIM: higher.
Beside them, whether the illumination learned (``ldc_jax.metrics.illumination``,
on the method's float output and map): the brightening gain, the map's rank
correlation ρ with the blurred input luma (undefined, "-", for a constant map,
left out of the mean) and its 95th / 5th percentile spread.
``--synthetic-darkness`` and ``--synthetic-noise-scale`` render the synthetic
nights as ``data.darkness`` and ``data.noise_scale`` do in training.

Writes ``compare.md``, ``compare.json`` and, with ``--figure``, ``figure.png``
(input and each method's output, with the illumination maps below).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import numpy as np
from absl import flags

from ldc_jax.cli import exit_with, parse_command, print_error
from ldc_jax.data.image_io import DataError, read_rgb, to_float, to_uint8
from ldc_jax.data.images import ImageFolderSource, SyntheticNightImages
from ldc_jax.enhance.inference import enhance_image, load_weights
from ldc_jax.metrics import image as iq
from ldc_jax.metrics.illumination import illumination_metrics, mean_of_defined
from ldc_jax.models.convert import ConversionError

Enhancer = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
COLUMNS: tuple[tuple[str, str], ...] = (("niqe", "NIQE ↓"), ("de", "DE ↑"), ("psnr", "PSNR ↑"), ("ssim", "SSIM ↑"),
                                        ("gain", "gain"), ("rho", "ρ"), ("spread", "spread"))


def parse_method(spec: str) -> tuple[str, str | None]:
    """``"identity"`` -> ("identity", None); ``"LABEL=PATH"`` -> (LABEL, PATH); ``"PATH"`` -> (stem, PATH)."""
    if spec == "identity":
        return "identity (input)", None
    if "=" in spec:
        label, path = spec.split("=", 1)
        return label.strip(), path.strip()
    return Path(spec).stem, spec


def load_method(path: str | None) -> Enhancer:
    """``rgb (H, W, 3) float in [0, 1] -> (illumination (H, W, C), enhanced (H, W, 3))``."""
    if path is None:
        return lambda rgb: (np.ones_like(rgb), rgb)
    model = load_weights(path)
    return lambda rgb: enhance_image(model, rgb)


def image_scores(enhanced_u8: np.ndarray, reference_u8: np.ndarray | None) -> dict[str, float]:
    """NIQE and DE of the 8-bit output; PSNR (dB) and SSIM against the 8-bit reference if any."""
    scores = {"niqe": iq.niqe(enhanced_u8), "de": iq.entropy(enhanced_u8)}
    if reference_u8 is not None:
        scores["psnr"] = iq.psnr(enhanced_u8, reference_u8)
        scores["ssim"] = iq.ssim(enhanced_u8, reference_u8)
    return scores


def datasets(synthetic: int, synthetic_size: tuple[int, int], folders: Sequence[str], seed: int, *,
             darkness: float = 0.0, noise_scale: float = 1.0) -> dict[str, list[dict]]:
    """Name -> list of ``{"name", "rgb" float (H, W, 3) in [0, 1], "reference" uint8 or None}``."""
    out: dict[str, list[dict]] = {}
    if synthetic:
        src = SyntheticNightImages(synthetic, seed, "test", *synthetic_size, noise_scale=noise_scale, darkness=darkness)
        knobs = (f", darkness {darkness:g}" if darkness else "") + (
            f", noise_scale {noise_scale:g}" if noise_scale != 1.0 else "")
        out[f"synthetic night/day ({synthetic}, {synthetic_size[0]}x{synthetic_size[1]}{knobs})"] = [
            {"name": ex["name"], "rgb": ex["rgb"], "reference": to_uint8(ex["day_rgb"])}
            for ex in (src[i] for i in range(len(src)))
        ]
    for folder in folders:
        src = ImageFolderSource(folder)
        out[f"{Path(folder).name} ({len(src)} images, no reference)"] = [
            {**src[i], "reference": None} for i in range(len(src))
        ]
    return out


def compare(methods: dict[str, Enhancer], sets: dict[str, list[dict]], *, log=print) -> dict[str, dict[str, dict]]:
    """``{set: {method: {metric: mean over images, "per_image": {...}}}}``."""
    results: dict[str, dict[str, dict]] = {}
    for set_name, items in sets.items():
        results[set_name] = {}
        for label, enhance in methods.items():
            t0 = time.perf_counter()
            per_image = {}
            for item in items:
                illumination, enhanced = enhance(item["rgb"])
                per_image[item["name"]] = {**image_scores(to_uint8(enhanced), item["reference"]),
                                           **illumination_metrics(item["rgb"], illumination, enhanced)}
            keys = per_image[next(iter(per_image))].keys()
            means = {k: mean_of_defined([s[k] for s in per_image.values()]) for k in keys}
            results[set_name][label] = {**means, "per_image": per_image}
            log(f"{set_name} | {label}: " + ", ".join(f"{k} {v:.3f}" for k, v in means.items())
                + f"  ({time.perf_counter() - t0:.1f} s)")
    return results


def markdown(results: dict[str, dict[str, dict]]) -> str:
    """One table per data set in the paper's column order; '-' where there is no reference."""
    lines = []
    for set_name, rows in results.items():
        lines += [f"**{set_name}**", "", "| method | " + " | ".join(c for _, c in COLUMNS) + " |",
                  "|---|" + "---:|" * len(COLUMNS)]
        for label, r in rows.items():
            cells = [f"{r[k]:.3f}" if k in r and np.isfinite(r[k]) else "-" for k, _ in COLUMNS]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def figure(methods: dict[str, Enhancer], image_path: str | Path, out_png: Path, *, max_width: int = 640) -> Path:
    """Input and each method's output in the top row, their illumination maps below."""
    import matplotlib  # noqa: PLC0415 (here, not at the top: matplotlib is slow to import)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    rgb = to_float(read_rgb(image_path))
    h, w = rgb.shape[:2]
    if w > max_width:  # the figure's resolution, not the methods': they run on the full image
        size = (max_width, round(h * max_width / w))
    else:
        size = None
    shown = {label: m(rgb) for label, m in methods.items() if label != "identity (input)"}
    cols = 1 + len(shown)
    fig, axes = plt.subplots(2, cols, figsize=(3.6 * cols, 2 * 3.6 * h / w + 0.6), squeeze=False)

    def show(ax, img, title):
        img = np.clip(img, 0, 1)
        if size is not None:
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        ax.imshow(img if img.ndim == 3 and img.shape[-1] == 3 else img.squeeze(), cmap="gray", vmin=0, vmax=1)
        ax.set_title(title, fontsize=9)
        ax.axis("off")

    show(axes[0, 0], rgb, f"input ({Path(image_path).name})")
    axes[1, 0].axis("off")
    for j, (label, (illu, enhanced)) in enumerate(shown.items(), 1):
        show(axes[0, j], enhanced, label)
        show(axes[1, j], illu, f"{label}: illumination")
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
    return out_png


PROG = "python -m ldc_jax.enhance compare"


def main(argv: Sequence[str] | None = None) -> int:
    fv = flags.FlagValues()
    flags.DEFINE_multi_string("method", None, "'identity' or LABEL=WEIGHTS (released .pt/.pth/.npz or an "
                              "'enhance train' model dir); repeat for several", flag_values=fv, required=True)
    flags.DEFINE_integer("synthetic", 0, "number of synthetic night/day test pairs", flag_values=fv, lower_bound=0)
    flags.DEFINE_string("synthetic-size", "320x576", "HxW of the synthetic renders", flag_values=fv)
    flags.DEFINE_integer("seed", 0, "synthetic scenes' seed", flag_values=fv)
    flags.DEFINE_float("synthetic-darkness", 0.0, "the synthetic nights' data.darkness (light / 2**darkness)",
                       flag_values=fv, lower_bound=-2.0, upper_bound=6.0)
    flags.DEFINE_float("synthetic-noise-scale", 1.0, "the synthetic nights' data.noise_scale (times the camera noise)",
                       flag_values=fv, lower_bound=0.0)
    flags.DEFINE_multi_string("folder", [], "folder of real images (no reference); repeat for several",
                              flag_values=fv)
    flags.DEFINE_string("figure", None, "an image to show every method's output and illumination on",
                        flag_values=fv)
    flags.DEFINE_string("out", None, "output directory", flag_values=fv, required=True)
    args = parse_command(PROG, __doc__.split("\n\n")[0], fv, argv)
    try:
        hw = tuple(int(v) for v in args.synthetic_size.lower().split("x"))
        if len(hw) != 2:
            raise ValueError
    except ValueError:
        exit_with(PROG, f"--synthetic-size must be HxW, got {args.synthetic_size!r}")
    if not args.synthetic and not args.folder:
        exit_with(PROG, "give --synthetic N and/or --folder DIR")
    out = Path(args.out)
    try:
        methods = {}
        for spec in args.method:
            label, path = parse_method(spec)
            if label in methods:
                raise DataError(f"two methods are labelled {label!r}")
            methods[label] = load_method(path)
        sets = datasets(args.synthetic, hw, args.folder, args.seed, darkness=args.synthetic_darkness,
                        noise_scale=args.synthetic_noise_scale)
        results = compare(methods, sets)
    except (DataError, ConversionError, FileNotFoundError) as e:
        return print_error(PROG, e, 1)
    out.mkdir(parents=True, exist_ok=True)
    table = markdown(results)
    (out / "compare.md").write_text(table)
    (out / "compare.json").write_text(json.dumps(results, indent=2))
    if args.figure:
        figure(methods, args.figure, out / "figure.png")
    print(table)
    print(f"wrote {out / 'compare.md'}, compare.json" + (", figure.png" if args.figure else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
