"""Config-driven depth-estimation sources: the synthetic clips on the fly and as written
(read back by the RobotCar-layout reader), and one-line errors for an absent subset."""

from __future__ import annotations

import numpy as np
import pytest

from ldc_jax.data.image_io import DataError
from ldc_jax.data.synthetic import SyntheticNightConfig, render_clip, write_clips
from ldc_jax.data.video.pipeline import sequence_train_dataset
from ldc_jax.data.video.sources import data_config, make_sequence_sources, train_augment

H, W = 32, 48


def _cfg(**kw):
    c = data_config()
    c.height, c.width, c.train_size, c.test_size, c.seed = H, W, 3, 2, 0
    c.update(kw)
    return c


def test_written_clips_read_back_through_the_robotcar_reader(tmp_path):
    cfg = SyntheticNightConfig(height=H, width=W)
    write_clips(tmp_path, 2, 4, "train", seed=6, config=cfg, log=lambda *_: None)
    write_clips(tmp_path, 1, 2, "test", seed=6, config=cfg, log=lambda *_: None)
    night, day = make_sequence_sources(_cfg(name="synthetic_clips", root=str(tmp_path)), "train")
    assert len(night) == len(day) == 2 * (4 - 2)  # centres 1 and 2 of each 4-frame clip
    clip = render_clip(1, seed=6, split="train", frames=4, config=cfg)
    item, day_item = night[3], day[3]  # clip 1, centre frame 2: frames (2, 1, 3)
    assert item["name"] == f"{clip.name}_002"
    np.testing.assert_array_equal(item["frames"], clip.night[[2, 1, 3]])
    np.testing.assert_array_equal(day_item["frames"], clip.day[[2, 1, 3]])
    np.testing.assert_allclose(item["K"][:3, :3], clip.K, rtol=1e-6)
    np.testing.assert_array_equal(item["pose"], clip.poses[[2, 1, 3]])
    test, none = make_sequence_sources(_cfg(name="synthetic_clips", root=str(tmp_path)), "test")
    assert none is None and len(test) == 2
    np.testing.assert_array_equal(test[1]["depth"],
                                  render_clip(0, 6, "test", 2, cfg).depth[1])
    batch = sequence_train_dataset(night, day, batch_size=2, seed=0, shard_index=0,
                                   shard_count=1, augment=train_augment(_cfg(num_scales=3)))[0]
    assert batch["night"].shape == batch["day"].shape == (2, 3, H, W, 3)
    assert batch["night_2"].shape == (2, 3, H // 4, W // 4, 3) and batch["K"].shape == (2, 3, 4, 4)


def test_synthetic_on_the_fly():
    night, day = make_sequence_sources(_cfg(seed=-1), "train", seed=4)
    assert (len(night), night.seed, day.seed, day.view) == (3, 4, 5, "day")
    test, none = make_sequence_sources(_cfg(seed=9), "test")
    assert none is None and test.frame_ids == (0,) and test.seed == 9 and len(test) == 2
    night, day = make_sequence_sources(_cfg(use_day=False), "train")
    assert day is None


def test_synthetic_night_knobs_reach_the_clips():
    """``data.darkness`` / ``data.noise_scale`` render darker nights of the same streets:
    the same depth, the night frames dimmer; the day view is untouched."""
    base, base_day = make_sequence_sources(_cfg(), "train")
    dark, dark_day = make_sequence_sources(_cfg(darkness=3.0, noise_scale=0.02), "train")
    assert dark.config == SyntheticNightConfig.night(H, W, darkness=3.0, noise_scale=0.02)
    assert dark.config.read_noise == pytest.approx(0.004 * 0.02)
    lit, night = base[1], dark[1]
    np.testing.assert_array_equal(night["depth"], lit["depth"])
    np.testing.assert_array_equal(dark_day[1]["frames"], base_day[1]["frames"])
    assert night["frames"].mean() < 0.8 * lit["frames"].mean()


@pytest.mark.parametrize("missing, field", [("synthetic-day", "day_package"),
                                            ("synthetic-night", "night_package")])
def test_absent_subset_is_one_line_naming_folder_and_field(tmp_path, missing, field):
    write_clips(tmp_path, 1, 3, "train", config=SyntheticNightConfig(height=H, width=W),
                log=lambda *_: None)
    for f in sorted((tmp_path / missing).rglob("*"), reverse=True):
        f.unlink() if f.is_file() else f.rmdir()
    (tmp_path / missing).rmdir()
    with pytest.raises(DataError) as e:
        make_sequence_sources(_cfg(name="synthetic_clips", root=str(tmp_path)), "train")
    message = str(e.value)
    assert "\n" not in message and missing in message and f"data.{field}" in message
    if missing == "synthetic-day":  # without the day prior it opens
        night, day = make_sequence_sources(_cfg(name="synthetic_clips", root=str(tmp_path),
                                                use_day=False), "train")
        assert day is None and len(night) == 1


def test_bad_names():
    with pytest.raises(ValueError, match="unknown depth-estimation dataset"):
        make_sequence_sources(_cfg(name="kitti", root="x"), "train")
    with pytest.raises(ValueError, match="needs data.root"):
        make_sequence_sources(_cfg(name="robotcar"), "train")
    with pytest.raises(DataError, match="day_list_file"):
        make_sequence_sources(_cfg(name="list", root="/nonexistent", list_file=__file__), "train")
