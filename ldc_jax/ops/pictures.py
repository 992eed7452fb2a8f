"""The operator demo: RICD, the learnable centre and IAICD on a night image, as pictures.

    python -m ldc_jax.ops.pictures --out runs/operators [--image PATH]

Writes ``ricd.png`` (responses of the paper's RICD kernel pairs), ``centre.png``
(image, illumination-like map, affinity-weighted centre, IAICD vs CDC) and
``report.md``. Without ``--image`` it uses the RobotCar night frame from
``../shared/fixtures/night_rgb`` when present, else a procedural night scene.
The operators need no training, so this runs in seconds on a CPU.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from absl import flags

from ldc_jax import ops
from ldc_jax.cli import parse_command

DEFAULT_IMAGE = Path(__file__).resolve().parents[2] / "shared/fixtures/night_rgb/robotcar_night_1418756721422679.png"
KERNEL_PAIRS = ((3, 1), (5, 3), (7, 5), (7, 3))


def procedural_night(height: int = 180, width: int = 240, seed: int = 0) -> np.ndarray:
    """A dark street-like picture with a few lamps: (H, W, 3) float32 in [0, 1]."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    img = np.full((height, width, 3), 0.02, np.float32)
    for _ in range(4):
        cy, cx = rng.uniform(0.2, 0.6) * height, rng.uniform(0, width)
        glow = 30.0 / (1.0 + ((yy - cy) ** 2 + (xx - cx) ** 2) / 60.0)
        img += glow[..., None] * np.array([1.0, 0.6, 0.25], np.float32) * 0.02
    img += rng.normal(0, 0.01, img.shape).astype(np.float32)
    return np.clip(img, 0, 1)


def load_image(path: Path | None, width: int = 240) -> tuple[np.ndarray, str]:
    if path is None and DEFAULT_IMAGE.exists():
        path = DEFAULT_IMAGE
    if path is None:
        return procedural_night(), "procedural night scene (fixtures absent)"
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FileNotFoundError(f"cannot read image {path}")
    h = round(bgr.shape[0] * width / bgr.shape[1])
    rgb = cv2.cvtColor(cv2.resize(bgr, (width, h), interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB)
    return rgb.astype(np.float32) / 255.0, str(path)


def _box(k: int) -> jnp.ndarray:
    return jnp.full((k, k, 1, 1), 1.0 / (k * k), jnp.float32)


def _to_u8(a: np.ndarray, symmetric: bool = False) -> np.ndarray:
    a = np.asarray(a, np.float32)
    if symmetric:
        s = np.percentile(np.abs(a), 99) + 1e-8
        a = 0.5 + 0.5 * np.clip(a / s, -1, 1)
    else:
        lo, hi = np.percentile(a, 1), np.percentile(a, 99) + 1e-8
        a = np.clip((a - lo) / (hi - lo), 0, 1)
    return (a * 255).astype(np.uint8)


def _label(tile: np.ndarray, text: str) -> np.ndarray:
    tile = tile if tile.ndim == 3 else cv2.cvtColor(tile, cv2.COLOR_GRAY2BGR)
    tile = tile.copy()
    cv2.putText(tile, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def run(out: Path, image: Path | None = None) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rgb, source = load_image(image)
    luma = rgb @ np.array([0.299, 0.587, 0.114], np.float32)
    x = jnp.asarray(luma)[None, ..., None]

    # RICD responses: large box minus small box, a centre-surround difference.
    ricd = jax.jit(ops.ricd_step)
    responses = {f"{k1}/{k2}": np.asarray(ricd(x, _box(k1), _box(k2)))[0, ..., 0] for k1, k2 in KERNEL_PAIRS}
    tiles = [_label(_to_u8(luma), "luma")] + [
        _label(cv2.applyColorMap(_to_u8(r, symmetric=True), cv2.COLORMAP_TWILIGHT_SHIFTED), f"RICD {name}")
        for name, r in responses.items()
    ]
    cv2.imwrite(str(out / "ricd.png"), np.concatenate(tiles, axis=1))

    # An illumination-like map and affinities from its 3x3 neighbourhood.
    m = jnp.asarray(cv2.GaussianBlur(luma, (0, 0), 3.0))[None, ..., None]
    onehots = jnp.eye(9)[:, None, :]  # 9 per-image one-hot affinities -> the 9 neighbours
    neighbours = jnp.concatenate([ops.neighbour_centre(m, oh) for oh in onehots], axis=-1)
    affinity = ops.normalise_affinity(jnp.exp(-jnp.abs(neighbours - m) / 0.01))
    img = jnp.asarray(rgb)[None]
    centre = ops.neighbour_centre(img, affinity)
    w = jax.random.normal(jax.random.key(0), (3, 3, 3, 3)) * 0.2
    y_iaicd = ops.iaicd(img, w, affinity, 0.7)
    y_cdc = ops.cdc(img, w, 0.7)
    grad_theta = jax.grad(lambda t: jnp.mean(ops.iaicd(img, w, affinity, t) ** 2))(0.7)
    tiles = [
        _label(cv2.cvtColor(_to_u8(rgb), cv2.COLOR_RGB2BGR), "night image"),
        _label(_to_u8(np.asarray(m)[0, ..., 0]), "illumination-like m"),
        _label(cv2.cvtColor(_to_u8(np.asarray(centre)[0]), cv2.COLOR_RGB2BGR), "affinity centre"),
        _label(_to_u8(np.abs(np.asarray(y_iaicd - y_cdc))[0].mean(-1)), "|IAICD - CDC|"),
    ]
    cv2.imwrite(str(out / "centre.png"), np.concatenate(tiles, axis=1))

    seconds = time.perf_counter() - t0
    lines = [
        "# ldc_jax operator demo",
        "",
        f"Image: {source}, {rgb.shape[1]} x {rgb.shape[0]}. Ran in {seconds:.1f} s on {jax.devices()[0].platform}.",
        "",
        "![RICD](ricd.png)",
        "",
        "| RICD pair k1/k2 | mean | std | min | max |",
        "|---|---|---|---|---|",
        *(f"| {n} | {r.mean():.4f} | {r.std():.4f} | {r.min():.4f} | {r.max():.4f} |" for n, r in responses.items()),
        "",
        "![centre](centre.png)",
        "",
        f"- mean |IAICD - CDC| (same kernel, theta 0.7): {float(jnp.abs(y_iaicd - y_cdc).mean()):.5f}",
        f"- d mean(IAICD^2) / d theta at 0.7: {float(grad_theta):.6f}",
    ]
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n")
    print(f"wrote {report}, {out / 'ricd.png'}, {out / 'centre.png'} in {seconds:.1f} s")
    return report


def main(argv: list[str] | None = None) -> None:
    fv = flags.FlagValues()
    flags.DEFINE_string("out", "runs/operators", "folder for the pictures and report.md", flag_values=fv)
    flags.DEFINE_string("image", None, "a night image to run the operators on (default: a RobotCar frame)",
                        flag_values=fv)
    args = parse_command("python -m ldc_jax.ops.pictures", "Pictures of the differencing operators.", fv, argv)
    run(Path(args.out), Path(args.image) if args.image else None)


if __name__ == "__main__":
    main()
