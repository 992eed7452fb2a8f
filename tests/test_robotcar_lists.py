"""RobotCar-Night-DC lists in the released (RNW) format: '<stamp> <chunk>', '#' and '-----' lines."""

from __future__ import annotations

import numpy as np
import pytest

from ldc_jax.data.image_io import DataError, write_depth, write_rgb
from ldc_jax.data.readers import RobotCarNightDC, open_dataset

STAMPS = ["1418755543145271", "1418755543207761", "1418757102496195"]


def _write(root, stamp: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    write_rgb(root / "rgb" / f"{stamp}.png", rng.integers(0, 256, (8, 12, 3), dtype=np.uint8))
    for sub, p in (("sparse", 0.1), ("gt", 0.5)):
        d = np.where(rng.random((8, 12)) < p, rng.integers(256, 20000, (8, 12)) / 256, 0)
        write_depth(root / sub / f"{stamp}.png", d)


def test_released_train_and_video_list_format(tmp_path):
    for i, s in enumerate(STAMPS):
        _write(tmp_path, s, i)
    lists = tmp_path / "carla_datalist"
    lists.mkdir()
    # as robotcar_train.txt: '<stamp> <chunk>' (CRLF as robotcar_test.txt)
    (lists / "robotcar_train.txt").write_text(
        "".join(f"{s} {c}\r\n" for s, c in zip(STAMPS, (1, 1, 5), strict=True)))
    # as robotcar_train_video.txt: chunks separated by a line of dashes, and RNW's comment line
    (lists / "robotcar_train_video.txt").write_text(
        f"# train split\n{STAMPS[0]} 1\n{STAMPS[1]} 1\n{'-' * 30}\n{STAMPS[2]} 5\n")
    for split in ("train", "train_video"):
        ds = open_dataset("robotcar", tmp_path, split, depth_scale=None, density_range=None)
        assert isinstance(ds, RobotCarNightDC)
        assert ds.names == STAMPS
        assert ds[2]["rgb"].shape == (8, 12, 3)
    (tmp_path / "only_dashes.txt").write_text(f"{'-' * 30}\n")
    with pytest.raises(DataError, match="no samples"):
        RobotCarNightDC(tmp_path, "x", list_file=tmp_path / "only_dashes.txt")
