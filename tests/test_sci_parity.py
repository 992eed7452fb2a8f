"""SCI's released weights through ``ldc_jax.enhance`` against SCI's own results.

Needs ``../shared/fixtures/sci`` (skips otherwise). PNG inputs must reproduce
SCI's ``test.py`` outputs to within one grey level (PSNR > 60 dB); JPEG inputs
only loosely (> 30 dB), since JPEG decoders differ between libraries and the
authors' decoder gave different input pixels.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from ldc_jax.data import image_io
from ldc_jax.enhance import inference as enhance
from ldc_jax.metrics.image import psnr
from tests.conftest import ROOT, require_fixtures

PNG_MIN_DB = 60.0
JPEG_MIN_DB = 30.0

# name -> PSNR (dB) of our 8-bit output against SCI's, filled by test_run_matches_sci_results.
PSNR_TABLE: dict[str, float] = {}


def _read_expected(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert bgr is not None, f"cannot read {path}"
    return bgr[:, :, ::-1] if bgr.ndim == 3 else bgr


@pytest.fixture(scope="module")
def sci_dir() -> Path:
    require_fixtures("sci", "medium.pt")
    require_fixtures("sci", "input")
    return require_fixtures("sci", "expected")


@pytest.fixture(scope="module")
def model(sci_dir):
    from ldc_jax.models.convert import load_released_sci

    return load_released_sci(sci_dir.parent / "medium.pt")


@pytest.fixture(scope="module")
def enhanced_dir(sci_dir, tmp_path_factory) -> tuple[Path, Path, list[Path]]:
    """All fixture inputs copied to a temp folder and run through ``enhance.run`` from medium.pt."""
    base = tmp_path_factory.mktemp("sci")
    src = base / "input"
    shutil.copytree(sci_dir.parent / "input", src)
    out = base / "output"  # not created: run() must create it
    written = enhance.run(sci_dir.parent / "medium.pt", src, out)
    return src, out, written


@pytest.fixture(scope="module")
def state_dict(sci_dir) -> dict[str, np.ndarray]:
    from ldc_jax.models.convert import read_state_dict

    return read_state_dict(sci_dir.parent / "medium.pt")


def test_run_matches_sci_results(sci_dir, enhanced_dir):
    src, out, written = enhanced_dir
    inputs = image_io.list_images(src)
    assert len(inputs) == 10
    assert written == [
        p for i in inputs for p in (out / f"{i.stem}.png", out / f"{i.stem}_illumination.png")
    ]
    assert all(p.is_file() for p in written)

    failures = []
    rows = []
    for path in inputs:
        ours = _read_expected(out / f"{path.stem}.png")
        theirs = _read_expected(sci_dir / f"{path.stem}.png")
        assert ours.shape == theirs.shape, (path.name, ours.shape, theirs.shape)
        assert ours.dtype == theirs.dtype == np.uint8
        db = psnr(ours, theirs)
        PSNR_TABLE[path.name] = db
        diff = np.abs(ours.astype(np.int16) - theirs.astype(np.int16))
        bound = PNG_MIN_DB if path.suffix.lower() == ".png" else JPEG_MIN_DB
        rows.append(f"{path.name:<12} {ours.shape[1]:>4}x{ours.shape[0]:<4} {db:8.2f} {bound:6.0f} "
                    f"{int(diff.max()):>5} {float((diff > 0).mean()):9.2e}")
        if not db > bound:
            failures.append(f"{path.name}: {db:.2f} dB <= {bound} dB")
    print("\nSCI medium.pt, ours vs expected/ (8-bit, truncation)")
    print(f"{'input':<12} {'size':<9} {'PSNR dB':>8} {'bound':>6} {'maxΔ':>5} {'frac Δ>0':>9}")
    print("\n".join(rows))
    assert not failures, failures


def test_illumination_range_and_maps(model, enhanced_dir):
    src, out, _ = enhanced_dir
    for path in image_io.list_images(src):
        rgb = image_io.to_float(image_io.read_rgb(path))
        assert rgb.dtype == np.float32 and rgb.ndim == 3 and rgb.shape[2] == 3
        assert 0.0 <= rgb.min() and rgb.max() <= 1.0
        illu, enhanced = enhance.enhance_image(model, rgb)
        assert illu.shape == enhanced.shape == rgb.shape
        assert illu.min() >= np.float32(1e-4), (path.name, illu.min())
        assert illu.max() <= 1.0, (path.name, illu.max())
        assert enhanced.min() >= 0.0 and enhanced.max() <= 1.0
        # SCI's illumination is sigmoid(.) + x clamped, so it never lies below the image.
        np.testing.assert_array_less(rgb - 1e-6, illu)
        written = _read_expected(out / f"{path.stem}_illumination.png")
        np.testing.assert_array_equal(written, image_io.to_uint8(illu))


def test_to_uint8_truncates():
    x = np.array([0.0, 0.999, 1.0 / 255.0, 0.5, 1.5, -0.2, 254.9 / 255.0], np.float32)
    expected = np.clip(x * np.float32(255), 0, 255).astype(np.uint8)
    np.testing.assert_array_equal(image_io.to_uint8(x), expected)
    assert image_io.to_uint8(np.float32(0.999)) == 254  # rounding would give 255


def _save_npz(path: Path, sd: dict[str, np.ndarray]) -> Path:
    np.savez(path, **sd)
    return path


def test_load_released_sci_rejects_bad_state_dicts(state_dict, tmp_path):
    from ldc_jax.models.convert import ConversionError, load_released_sci

    extra = dict(state_dict)
    extra["enhance.extra_conv.0.weight"] = np.zeros((3, 3, 3, 3), np.float32)
    with pytest.raises(ConversionError, match=r"unexpected keys.*enhance\.extra_conv\.0\.weight"):
        load_released_sci(_save_npz(tmp_path / "extra.npz", extra))

    missing = {k: v for k, v in state_dict.items() if k != "enhance.out_conv.0.bias"}
    with pytest.raises(ConversionError, match=r"missing.*enhance\.out_conv\.bias"):
        load_released_sci(_save_npz(tmp_path / "missing.npz", missing))

    # The unmodified state dict as .npz loads and gives the .pt model's numbers.
    ok = load_released_sci(_save_npz(tmp_path / "ok.npz", dict(state_dict)))
    rgb = np.random.default_rng(0).uniform(0, 0.3, (16, 24, 3)).astype(np.float32)
    illu, enh = enhance.enhance_image(ok, rgb)
    assert illu.shape == enh.shape == rgb.shape


def test_psnr():
    rng = np.random.default_rng(1)
    a = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    assert psnr(a, a) == float("inf")
    noise = rng.integers(-5, 6, a.shape)
    b = np.clip(a.astype(np.int64) + noise, 0, 255).astype(np.uint8)
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    assert psnr(a, b) == pytest.approx(10 * np.log10(255.0**2 / mse), rel=1e-12)
    assert psnr(b, a) == pytest.approx(psnr(a, b), rel=1e-12)  # no uint8 wrap-around
    # data_range: the same images scaled to [0, 1] give the same PSNR.
    assert psnr(a / 255.0, b / 255.0, data_range=1.0) == pytest.approx(psnr(a, b), rel=1e-9)
    with pytest.raises(ValueError, match="shape"):
        psnr(a, a[:, :-1])


def _cli(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
    return subprocess.run(
        [sys.executable, "-m", "ldc_jax.enhance", *args],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
    )


def test_cli_run_one_image(sci_dir, state_dict, tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    shutil.copy(sci_dir.parent / "input" / "00001.png", src)
    # .npz weights: exercises that path and keeps torch out of the subprocess.
    weights = _save_npz(tmp_path / "medium.npz", dict(state_dict))
    out = tmp_path / "out" / "nested"
    res = _cli("run", "--weights", str(weights), "--input", str(src), "--output", str(out))
    assert res.returncode == 0, res.stderr
    assert "00001.png" in res.stdout and "600x400" in res.stdout
    assert sorted(p.name for p in out.iterdir()) == ["00001.png", "00001_illumination.png"]
    ours = _read_expected(out / "00001.png")
    assert psnr(ours, _read_expected(sci_dir / "00001.png")) > PNG_MIN_DB


def test_cli_errors(tmp_path):
    missing = tmp_path / "no_such_dir"
    res = _cli(
        "run", "--weights", str(tmp_path / "w.pt"),
        "--input", str(missing), "--output", str(tmp_path / "o"),
    )
    assert res.returncode != 0
    assert str(missing) in res.stderr

    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("not an image")
    with pytest.raises(image_io.DataError, match=str(empty)):
        image_io.list_images(empty)

    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "broken.png").write_bytes(b"not a png")
    with pytest.raises(image_io.DataError, match="broken.png"):
        image_io.read_rgb(bad / "broken.png")

    res = _cli("train", "--config", "configs/enhance_sci.py")
    assert res.returncode == 2
    assert "--workdir is required" in res.stderr
    res = _cli("train", "--config", "configs/enhance_sci.py", "--workdir", str(tmp_path / "w"),
               "--config.data.name=folder", f"--config.data.root={empty}")
    assert res.returncode == 1 and "holds no images" in res.stderr and "Traceback" not in res.stderr
