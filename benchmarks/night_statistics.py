"""Real night frames against the synthetic ones, in the numbers of ``ldc_jax.metrics.night``.

    python benchmarks/night_statistics.py [--fixtures ../shared/fixtures] [--num 24]
        [--settings 0:1,1:1,2:1,0:0.02] [--height 320 --width 576] [--out night_statistics.json]

Rows:

- the real night driving frames of ``fixtures/night_rgb`` (RobotCar, nuScenes), one row each;
- SCI's ten low-light test images (``fixtures/sci/input``), averaged;
- the released SCI's output on them (``fixtures/sci/expected``, written by its ``test.py``);
- the released SCI weights (``fixtures/sci/medium.pt``) on the night driving frames, run by
  ``load_released_sci`` (which reproduces ``expected/`` above 60 dB on the PNG inputs);
- the synthetic nights, ``--num`` test-split frames per ``darkness:noise_scale`` setting
  (``SyntheticNightConfig.night``), averaged.

Columns: mean luma and its 5 / 50 / 95 % quantiles, the dark (< 0.1) and over-exposed (> 0.9)
shares, the noise in dark flat regions (8-bit grey levels), saturated lamps per megapixel and
the glare share (the module docstring of ``ldc_jax.metrics.night``). The table is printed;
``--out`` writes every row's full statistics as JSON.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import cpu_description, git_head, write_results  # noqa: E402
from ldc_jax.data.image_io import list_images, read_rgb, to_float  # noqa: E402
from ldc_jax.data.synthetic import SyntheticNightConfig, render  # noqa: E402
from ldc_jax.enhance.inference import enhance_image  # noqa: E402
from ldc_jax.metrics.night import mean_statistics, night_statistics  # noqa: E402
from ldc_jax.models.convert import load_released_sci  # noqa: E402

COLUMNS = (("mean", "mean", 3), ("q5", "5 %", 3), ("q50", "50 %", 3), ("q95", "95 %", 3),
           ("dark_share", "dark", 3), ("bright_share", "over", 3), ("dark_noise", "noise (grey levels)", 2),
           ("lamps_per_mpix", "lamps / Mpix", 1), ("glare_share", "glare", 3))


def parse_settings(text: str) -> list[tuple[float, float]]:
    """``"0:1,1:0.5"`` -> ``[(0.0, 1.0), (1.0, 0.5)]`` (darkness, noise_scale)."""
    out = []
    for entry in (e.strip() for e in text.split(",") if e.strip()):
        darkness, sep, noise = entry.partition(":")
        if not sep:
            raise SystemExit(f"--settings entry {entry!r} is not darkness:noise_scale")
        out.append((float(darkness), float(noise)))
    return out


_CAMERAS = {"robotcar": "RobotCar", "nuscenes": "nuScenes"}


def _camera(path: Path) -> str:
    prefix = path.stem.split("_")[0]
    return _CAMERAS.get(prefix, prefix)


def real_rows(fixtures: Path) -> list[dict]:
    rows = []
    night = fixtures / "night_rgb"
    frames = list_images(night) if night.is_dir() else []
    for path in frames:
        rows.append({"name": f"{_camera(path)} night frame (real)", "images": 1,
                     **night_statistics(read_rgb(path))})
    sci = fixtures / "sci"
    for folder, label in (("input", "SCI's low-light test images (real)"),
                          ("expected", "released SCI's output on them (its test.py)")):
        if (sci / folder).is_dir():
            images = list_images(sci / folder)
            rows.append({"name": label, "images": len(images),
                         **mean_statistics([night_statistics(read_rgb(p)) for p in images])})
    weights = sci / "medium.pt"
    if frames and weights.is_file():
        model = load_released_sci(weights)
        for path in frames:
            _, enhanced = enhance_image(model, to_float(read_rgb(path)))
            rows.append({"name": f"released SCI (medium.pt) on the {_camera(path)} frame", "images": 1,
                         **night_statistics(enhanced)})
    return rows


def synthetic_rows(settings: list[tuple[float, float]], num: int, height: int, width: int) -> list[dict]:
    rows = []
    for darkness, noise_scale in settings:
        cfg = SyntheticNightConfig.night(height, width, darkness=darkness, noise_scale=noise_scale)
        stats = [night_statistics(render(i, 0, "test", cfg).rgb) for i in range(num)]
        rows.append({"name": f"synthetic, darkness {darkness:g}, noise_scale {noise_scale:g}", "images": num,
                     "darkness": darkness, "noise_scale": noise_scale, **mean_statistics(stats)})
        print(f"[night_statistics] rendered {num} frames at darkness {darkness:g}, noise_scale {noise_scale:g}",
              file=sys.stderr, flush=True)
    return rows


def markdown(rows: list[dict]) -> str:
    lines = ["| images | n | " + " | ".join(label for _, label, _ in COLUMNS) + " |",
             "|---|---:|" + "---:|" * len(COLUMNS)]
    for r in rows:
        cells = " | ".join("-" if not np.isfinite(r[key]) else f"{r[key]:.{digits}f}" for key, _, digits in COLUMNS)
        lines.append(f"| {r['name']} | {r['images']} | {cells} |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--fixtures", type=Path, default=ROOT.parent / "shared" / "fixtures")
    p.add_argument("--num", type=int, default=24, help="synthetic frames per setting")
    p.add_argument("--settings", default="0:1,1:1,2:1,0:0.02", help="darkness:noise_scale pairs, comma-separated")
    p.add_argument("--height", type=int, default=320)
    p.add_argument("--width", type=int, default=576)
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args()
    if not a.fixtures.is_dir():
        raise SystemExit(f"{a.fixtures}: no fixtures folder (pass --fixtures); the real rows need it")
    rows = real_rows(a.fixtures) + synthetic_rows(parse_settings(a.settings), a.num, a.height, a.width)
    print(markdown(rows))
    write_results(a.out, dict(args={**vars(a), "fixtures": str(a.fixtures), "out": str(a.out)},
                              commit=git_head(ROOT), **cpu_description(), rows=rows))


if __name__ == "__main__":
    main()
