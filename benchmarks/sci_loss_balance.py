"""SCI's training crops set by set: brightness, bright parts, saturation, and what its loss charges (issue #31).

    python benchmarks/sci_loss_balance.py [--fixtures ../shared/fixtures] [--crop 96] [--crops 64]
        [--synthetic 128x224:1,128x224:0.02,...] [--num 16] [--shrink-to 240]
        [--folder DIR ...] [--seed 0] [--out benchmarks/results/sci_loss_balance.json]

For each set, on ``--crops`` random ``--crop`` squares (SCI's training crops, drawn in turn
from the set's images), ``ldc_jax.losses.sci_collapse_balance``: the smoothness of an
illumination that equals its input (``follow``), the fidelity of the collapsed one at 1
everywhere (``collapse``), and their ratio, for SCI's fidelity weight 1.5 and LDCNet's 0.5.
A ratio above 1 says the flat map is the cheaper of the two extremes. Also how bright the
crops' bright parts are (``crop p99``: the median over crops of a crop's 99th percentile, the
brightest channel's), the illumination's floor, as the map is never below its input; and the share of
pixel channels at 254/255 or above (``saturated``): there SCI's illumination,
``clamp(x + sigmoid(.), 1e-4, 1)``, is 1 whatever the network computes.

Sets: SCI's ten low-light test images (``fixtures/sci/input``), the same shrunk (area) so
that the longer side is ``--shrink-to`` px, the two real night frames
(``fixtures/night_rgb``), every ``--folder``, and ``--num`` synthetic training nights per
``HEIGHTxWIDTH:noise_scale[:darkness]`` setting (``ldc_jax.data.images.SyntheticNightImages``,
seed 0, the renders ``python -m ldc_jax.enhance train`` draws its crops from).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import cv2
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import cpu_description, git_head, write_results  # noqa: E402
from ldc_jax.data.image_io import list_images, read_rgb, to_float  # noqa: E402
from ldc_jax.data.images import SyntheticNightImages  # noqa: E402
from ldc_jax.losses import sci_collapse_balance  # noqa: E402

WEIGHTS = {"SCI (1.5)": 1.5, "LDCNet (0.5)": 0.5}
# A channel this bright pins SCI's clamp(x + sigmoid(.), 1e-4, 1) at 1 whatever the network says.
SATURATED = 254.0 / 255.0


def random_crops(images: list[np.ndarray], count: int, size: int, seed: int) -> np.ndarray:
    """(count, size, size, 3) float32: crop k from image k mod len(images), at a random place."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        im = images[k % len(images)]
        h, w = im.shape[:2]
        if h < size or w < size:
            raise ValueError(f"image {k % len(images)} is {h} x {w}, smaller than the {size} px crop")
        y, x = rng.integers(0, h - size + 1), rng.integers(0, w - size + 1)
        out.append(im[y:y + size, x:x + size])
    return np.stack(out).astype(np.float32)


def shrink(image: np.ndarray, longer_side: int) -> np.ndarray:
    scale = longer_side / max(image.shape[:2])
    if scale >= 1:
        return image
    size = (round(image.shape[1] * scale), round(image.shape[0] * scale))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def folder_images(folder: Path) -> list[np.ndarray]:
    return [to_float(read_rgb(p)) for p in list_images(folder)]


def parse_synthetic(spec: str) -> list[tuple[int, int, float, float]]:
    """``"128x224:1,384x672:0.02:2"`` -> [(128, 224, 1.0, 0.0), (384, 672, 0.02, 2.0)]."""
    out = []
    for item in filter(None, (s.strip() for s in spec.split(","))):
        size, *rest = item.split(":")
        try:
            h, w = (int(v) for v in size.split("x"))
            noise = float(rest[0]) if rest else 1.0
            dark = float(rest[1]) if len(rest) > 1 else 0.0
        except ValueError:
            raise SystemExit(f"--synthetic: {item!r} is not HEIGHTxWIDTH:noise_scale[:darkness]") from None
        out.append((h, w, noise, dark))
    return out


def balance_row(name: str, images: list[np.ndarray], args: argparse.Namespace) -> dict[str, Any]:
    crops = jnp.asarray(random_crops(images, args.crops, args.crop, args.seed))
    top = jnp.quantile(crops.reshape(crops.shape[0], -1, 3), 0.99, axis=1).max(axis=-1)
    costs = sci_collapse_balance(crops, fidelity_weight=1.0)  # collapse = L_f(1, x) at weight 1
    follow, fidelity_at_1 = float(costs["follow"]), float(costs["collapse"])
    return {"images": name, "n": len(images), "mean": float(crops.mean()), "crop_p99": float(jnp.median(top)),
            "saturated": float(jnp.mean(crops >= SATURATED)), "follow": follow, "fidelity_at_1": fidelity_at_1,
            "balance": {label: follow / (w * fidelity_at_1) for label, w in WEIGHTS.items()}}


def markdown(rows: list[dict[str, Any]]) -> str:
    heads = ["images", "n", "mean", "bright: crop p99", "saturated", "follow: L_s(x, x)", "collapse: L_f(1, x)"]
    heads += [f"balance, {label}" for label in WEIGHTS]
    lines = ["| " + " | ".join(heads) + " |", "|---|" + "---:|" * (len(heads) - 1)]
    for r in rows:
        cells = [r["images"], str(r["n"]), f"{r['mean']:.3f}", f"{r['crop_p99']:.2f}", f"{100 * r['saturated']:.2f} %",
                 f"{r['follow']:.3f}", f"{r['fidelity_at_1']:.3f}"]
        cells += [f"{r['balance'][label]:.2f}" for label in WEIGHTS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--fixtures", type=Path, default=ROOT.parent / "shared" / "fixtures")
    p.add_argument("--crop", type=int, default=96, help="square crop, px (SCI's training crop in released_sci.py)")
    p.add_argument("--crops", type=int, default=64, help="crops per set")
    p.add_argument("--synthetic", default="128x224:1,128x224:0.02,384x672:1,384x672:0.02,128x224:0.02:3,"
                   "128x224:0.02:5",
                   help="HEIGHTxWIDTH:noise_scale[:darkness] settings, comma-separated")
    p.add_argument("--num", type=int, default=16, help="synthetic nights per setting")
    p.add_argument("--shrink-to", type=int, default=240, help="longer side of the shrunk SCI images, px")
    p.add_argument("--folder", type=Path, action="append", default=[], help="another set: a folder of images")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args()
    sci_dir, night_dir = a.fixtures / "sci" / "input", a.fixtures / "night_rgb"
    if not sci_dir.is_dir() or not night_dir.is_dir():
        raise SystemExit(f"{a.fixtures}: needs sci/input and night_rgb (pass --fixtures)")
    sci = folder_images(sci_dir)
    rows = [
        balance_row("SCI's low-light test images (real)", sci, a),
        balance_row(f"the same, shrunk to {a.shrink_to} px", [shrink(im, a.shrink_to) for im in sci], a),
        balance_row("RobotCar and nuScenes night frames (real)", folder_images(night_dir), a),
    ]
    rows += [balance_row(str(f), folder_images(f), a) for f in a.folder]
    for h, w, noise, dark in parse_synthetic(a.synthetic):
        src = SyntheticNightImages(a.num, 0, "train", h, w, noise_scale=noise, darkness=dark)
        name = f"synthetic {h} x {w}, noise_scale {noise:g}" + (f", darkness {dark:g}" if dark else "")
        rows.append(balance_row(name, [src[i]["rgb"] for i in range(len(src))], a))
    print(markdown(rows))
    write_results(a.out, dict(args={**vars(a), "fixtures": str(a.fixtures), "out": str(a.out),
                                    "folder": [str(f) for f in a.folder]},
                              commit=git_head(ROOT), **cpu_description(), rows=rows))


if __name__ == "__main__":
    main()
