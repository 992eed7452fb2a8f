"""Self-supervised SCI / SCI+RICD training, the image pipeline, and the comparison command."""

from __future__ import annotations

import json

import cv2
import jax
import numpy as np
import pytest
from flax import nnx

from configs import enhance_sci, enhance_sci_ricd
from ldc_jax.data import image_io
from ldc_jax.data.images import CropFlip, ImageFolderSource, SyntheticNightImages, crop_flip, image_dataset
from ldc_jax.enhance import compare as enhance_compare
from ldc_jax.enhance import inference as enhance
from ldc_jax.enhance import train as enhance_train
from ldc_jax.models import checkpoint
from ldc_jax.models.enhancer import sci_enhancer


def _tiny(kind: str = "sci"):
    c = (enhance_sci if kind == "sci" else enhance_sci_ricd).get_config()
    c.data.train_size, c.data.test_size = 4, 1
    c.data.height, c.data.width = 48, 64
    c.data.crop_height, c.data.crop_width = 32, 32
    c.train.batch_size = 2
    c.train.num_steps = 2
    c.train.log_every = 1
    c.train.checkpoint_every = 1
    c.train.eval_every = 1
    c.train.num_previews = 1
    return c


def test_crop_flip_covers_small_images_and_keeps_content():
    rng = np.random.default_rng(0)
    img = np.tile(np.linspace(0, 1, 20, dtype=np.float32)[None, :, None], (10, 1, 3))  # 10 x 20 ramp
    out = crop_flip(img, rng, CropFlip(16, 16, flip=False))
    assert out.shape == (16, 16, 3)  # enlarged to 16 x 32, then cropped
    assert np.all(np.diff(out[0, :, 0]) >= 0)  # an unflipped ramp stays increasing
    big = rng.random((40, 50, 3), np.float32)
    crop = crop_flip(big, np.random.default_rng(1), CropFlip(8, 12, flip=False))
    # a crop of an image that needs no resizing is a window of it, exactly
    hits = [(y, x) for y in range(33) for x in range(39) if np.array_equal(big[y:y + 8, x:x + 12], crop)]
    assert len(hits) == 1
    flipped = [crop_flip(big, np.random.default_rng(s), CropFlip(0, 0, flip=True)) for s in range(8)]
    assert any(np.array_equal(f, big[:, ::-1]) for f in flipped) and any(np.array_equal(f, big) for f in flipped)


def test_image_folder_source_mixes_formats_and_sizes(tmp_path):
    rng = np.random.default_rng(0)
    cv2.imwrite(str(tmp_path / "a.png"), rng.integers(0, 255, (30, 40, 3), dtype=np.uint8))
    cv2.imwrite(str(tmp_path / "b.jpg"), rng.integers(0, 255, (50, 20, 3), dtype=np.uint8))
    cv2.imwrite(str(tmp_path / "c.png"), rng.integers(0, 255, (24, 24), dtype=np.uint8))  # grey
    src = ImageFolderSource(tmp_path)
    assert [src[i]["name"] for i in range(len(src))] == ["a", "b", "c"]
    assert src[2]["rgb"].shape == (24, 24, 3)
    batch = next(iter(image_dataset(src, batch_size=3, augment=CropFlip(32, 32), seed=0)))
    assert batch["rgb"].shape == (3, 32, 32, 3) and batch["rgb"].dtype == np.float32
    assert 0.0 <= batch["rgb"].min() and batch["rgb"].max() <= 1.0


def test_sci_init_follows_sci_train_py():
    model = enhance_train.make_enhancer(_tiny("sci_ricd").model, seed=0)
    kernels = np.concatenate([np.ravel(c.kernel[...]) for c in (
        model.enhance.in_conv, model.enhance.block.conv, model.enhance.out_conv,
        model.calibrate.in_conv.conv, model.calibrate.block_a.conv, model.calibrate.block_b.conv,
        model.calibrate.out_conv)])
    assert abs(kernels.std() - 0.02) < 0.002 and abs(kernels.mean()) < 0.002
    assert float(np.abs(model.enhance.in_conv.bias[...]).max()) == 0.0
    # RICD keeps LDCNet's released init (truncated normal, std sqrt(2.6 / fan_in) ~ 0.18 for 5x5x3)
    assert np.ravel(model.enhance.ricd.conv_large.kernel[...]).std() > 0.1


def test_optimizer_is_pytorch_adam_with_l2_and_clipping():
    cfg = _tiny().optim
    tx = enhance_train.make_optimizer(cfg)
    params = {"w": np.array([1.0, -2.0], np.float32)}
    grads = {"w": np.array([30.0, 40.0], np.float32)}  # norm 50 -> clipped to 5: (3, 4)
    updates, _ = tx.update(grads, tx.init(params), params)
    g = np.array([3.0, 4.0]) + cfg.weight_decay * params["w"]  # L2 added after clipping
    # Adam's first step moves by lr * m_hat / (sqrt(v_hat) + eps) = lr * sign(g) (up to eps)
    expected = -cfg.lr * g / (np.abs(g) + cfg.eps)
    np.testing.assert_allclose(np.asarray(updates["w"]), expected, rtol=1e-5)


@pytest.mark.parametrize("kind", ["sci", "sci_ricd"])
def test_two_step_training_exports_a_runnable_model(tmp_path, kind):
    config = _tiny(kind)
    result = enhance_train.train(config, tmp_path / "run")
    assert result == {"step": 2, "stopped_at": None}
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records] == [1, 2]
    for r in records:
        assert np.isfinite(r["loss"]) and r["finite"] == 1.0
        assert r["loss"] == pytest.approx(1.5 * r["fidelity"] + r["smoothness"], rel=1e-5)
    assert (tmp_path / "run" / "samples" / "step_000002.png").exists()
    meta = checkpoint.read_metadata(tmp_path / "run" / "model")
    assert meta["ricd"] == (kind == "sci_ricd") and meta["step"] == 2

    # the exported test-time network is the trained cascade's illumination estimator
    from ldc_jax.train.checkpoint import TrainCheckpointer

    model = enhance.load_weights(tmp_path / "run" / "model")
    rgb = np.random.default_rng(0).random((24, 40, 3)).astype(np.float32)
    illu, out = enhance.enhance_image(model, rgb)
    ref = sci_enhancer(ricd=kind == "sci_ricd", rngs=nnx.Rngs(0))
    ref.eval()
    _, p, b = nnx.split(ref, nnx.Param, nnx.BatchStat)
    from ldc_jax.train import step as ts

    state = ts.create_train_state(p, b, enhance_train.make_optimizer(config.optim))
    ckpt = TrainCheckpointer(tmp_path / "run" / "checkpoints")
    _, state = ckpt.restore(state, None)
    ckpt.close()
    nnx.update(ref, state.params, state.batch_stats)
    np.testing.assert_allclose(illu, np.asarray(ref.enhance(rgb[None]))[0], atol=1e-6)
    np.testing.assert_allclose(out, np.clip(rgb / illu, 0, 1), atol=1e-6)

    written = enhance.run(tmp_path / "run" / "model", tmp_path / "run" / "samples", tmp_path / "out", log=None)
    assert len(written) == 4 and all(p.exists() for p in written)  # two previews in, two files each


def test_training_resumes_exactly(tmp_path):
    straight = _tiny()
    straight.train.num_steps = 3
    enhance_train.train(straight, tmp_path / "a")
    first = _tiny()
    first.train.num_steps = 2
    enhance_train.train(first, tmp_path / "b")
    enhance_train.train(straight, tmp_path / "b")  # resumes at step 2
    a = json.loads((tmp_path / "a" / "metrics.jsonl").read_text().splitlines()[-1])
    b = json.loads((tmp_path / "b" / "metrics.jsonl").read_text().splitlines()[-1])
    assert a["step"] == b["step"] == 3 and a["loss"] == b["loss"]
    ma = checkpoint.load_model(tmp_path / "a" / "model")
    mb = checkpoint.load_model(tmp_path / "b" / "model")
    for x, y in zip(jax.tree.leaves(nnx.state(ma)), jax.tree.leaves(nnx.state(mb))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_compare_table_and_figure(tmp_path):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    rng = np.random.default_rng(0)
    dark = (rng.random((100, 120, 3)) * 60).astype(np.uint8)
    cv2.imwrite(str(imgs / "dark.png"), dark)
    code = enhance_compare.main([
        "--method", "identity", "--method", "halve=half", "--synthetic", "2", "--synthetic-size", "96x192",
        "--folder", str(imgs), "--figure", str(imgs / "dark.png"), "--out", str(tmp_path / "cmp"),
    ])
    assert code == 1  # 'half' is no weights file: a one-line error, no traceback

    methods = {"identity (input)": enhance_compare.load_method(None),
               "brighten": lambda rgb: (np.full_like(rgb, 0.5), np.clip(rgb * 2, 0, 1))}
    sets = enhance_compare.datasets(2, (96, 192), [str(imgs)], seed=0)
    results = enhance_compare.compare(methods, sets, log=lambda s: None)
    syn, real = list(results)
    ident = results[syn]["identity (input)"]
    # identity against the day reference: the metrics of the night image itself
    ex = sets[syn][0]
    from ldc_jax.metrics import image as iq

    first = ident["per_image"][ex["name"]]
    assert first["psnr"] == pytest.approx(iq.psnr(image_io.to_uint8(ex["rgb"]), ex["reference"]))
    assert first["de"] == pytest.approx(iq.entropy(image_io.to_uint8(ex["rgb"])))
    assert "psnr" not in results[real]["identity (input)"]
    # doubling a dark image spreads its histogram: one more bit of entropy, up to rounding
    assert results[real]["brighten"]["de"] > results[real]["identity (input)"]["de"] + 0.5
    # the illumination's scores: a flat map at 0.5 doubles a dark image; a constant map has no rho
    assert results[real]["brighten"]["gain"] == pytest.approx(2.0, rel=1e-6)
    assert results[real]["brighten"]["spread"] == 1.0 and np.isnan(results[real]["brighten"]["rho"])
    assert results[syn]["identity (input)"]["gain"] == pytest.approx(1.0)
    table = enhance_compare.markdown(results)
    assert "| identity (input) |" in table and "NIQE" in table and "| - | - |" in table
    assert "| 2.000 | - | 1.000 |" in table  # brighten's gain, rho, spread on the folder
    png = enhance_compare.figure(methods, imgs / "dark.png", tmp_path / "fig.png")
    assert cv2.imread(str(png)) is not None


def test_compare_renders_the_synthetic_nights_with_the_training_knobs():
    plain = enhance_compare.datasets(2, (48, 80), [], seed=0)
    dark = enhance_compare.datasets(2, (48, 80), [], seed=0, darkness=2.0, noise_scale=0.5)
    (name_plain, items_plain), (name_dark, items_dark) = *plain.items(), *dark.items()
    assert name_plain == "synthetic night/day (2, 48x80)"
    assert name_dark == "synthetic night/day (2, 48x80, darkness 2, noise_scale 0.5)"
    for a, b in zip(items_plain, items_dark):
        assert b["rgb"].mean() < 0.9 * a["rgb"].mean()
        np.testing.assert_array_equal(a["reference"], b["reference"])  # the same day scenes


def test_noise_scale_scales_the_night_noise_only():
    renders = {s: SyntheticNightImages(2, 0, "train", 48, 80, noise_scale=s)[1] for s in (0.0, 0.25, 1.0)}
    for s in (0.25, 1.0):
        np.testing.assert_array_equal(renders[s]["day_rgb"], renders[0.0]["day_rgb"])
    away = {s: float(np.abs(renders[s]["rgb"] - renders[0.0]["rgb"]).mean()) for s in (0.25, 1.0)}
    assert 0.0 < away[0.25] < 0.5 * away[1.0], away
    with pytest.raises(ValueError, match="noise_scale"):
        SyntheticNightImages(1, 0, "train", 48, 80, noise_scale=-1.0)
