"""The side-by-side benchmark of the released PyTorch code (benchmarks/released_pytorch.py)
and how benchmarks/train_step.py turns its measurements into ratios.

The released code is not part of this repository. The test that runs it against the
fixture's numbers needs a copy: set LDC_RELEASED_REPO to a checkout or bare git
directory of yanzq95/LDCNet; without one it skips.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from benchmarks import released_pytorch as rp
from benchmarks import train_step as tsb

torch = pytest.importorskip("torch", reason="torch is not installed: the released-code benchmark is untested here")

FIXTURE = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "ldcnet_official"
MAT = [[0.257, -0.148, 0.439], [0.564, -0.291, -0.368], [0.098, 0.439, -0.071]]


class RowsOfThree:
    """Has the released loss's row-of-three colour transform's contract: x (N, 1, H, W) is
    read as rows of 3 consecutive values, each row mapped by a 3 x 3 matrix, and the
    result read back as (N, 1, H, W); it raises unless N*H*W is a multiple of 3."""

    def to_rows(self, x):
        rows = x.contiguous().view(-1, 3) @ torch.tensor(MAT) + torch.tensor([0.1, 0.2, 0.3])
        return rows.view(x.shape[0], 1, x.shape[2], x.shape[3])


def rows_by_loop(values: np.ndarray) -> np.ndarray:
    """The same map on a flat array, one row of three at a time, the last row zero-padded."""
    padded = np.concatenate([values, np.zeros((-len(values)) % 3)])
    out = []
    for k in range(len(padded) // 3):
        row = padded[3 * k:3 * k + 3]
        out.extend(sum(row[j] * MAT[j][i] for j in range(3)) + (0.1, 0.2, 0.3)[i] for i in range(3))
    return np.asarray(out[:len(values)])


@pytest.mark.parametrize("shape", [(1, 1, 4, 5), (1, 1, 7, 7), (2, 1, 5, 4)])
def test_padded_rows_runs_where_the_release_raises_and_keeps_its_rows(shape):
    x = torch.rand(shape, dtype=torch.float64)
    assert x.numel() % 3 != 0
    with pytest.raises(RuntimeError):
        RowsOfThree().to_rows(x.float())
    out = rp.padded_rows(RowsOfThree.to_rows)(RowsOfThree(), x.float())
    assert out.shape == x.shape
    np.testing.assert_allclose(out.reshape(-1).numpy(), rows_by_loop(x.reshape(-1).numpy()), rtol=1e-6, atol=1e-6)


def test_padded_rows_leaves_multiples_of_three_alone():
    x = torch.rand((3, 1, 4, 5))
    wrapped = rp.padded_rows(RowsOfThree.to_rows)
    np.testing.assert_array_equal(wrapped(RowsOfThree(), x).numpy(), RowsOfThree().to_rows(x).numpy())


def test_released_tree_names_the_path_that_is_not_the_release(tmp_path):
    with pytest.raises(FileNotFoundError, match=str(tmp_path)):
        with rp.released_tree(tmp_path):
            pass
    (tmp_path / "models.py").write_text("")
    with pytest.raises(FileNotFoundError, match="lacks criteria.py, SCI_loss.py"):
        with rp.released_tree(tmp_path):
            pass


@pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")
def test_released_tree_extracts_head_of_a_bare_git_directory(tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    for i, name in enumerate(rp.RELEASED_FILES):
        (work / name).write_text(f"# {i}\n")
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-c", "init.defaultBranch=main"]
    subprocess.run(git + ["init", "-q", str(work)], check=True)
    subprocess.run(git + ["-C", str(work), "add", "."], check=True)
    subprocess.run(git + ["-C", str(work), "commit", "-q", "-m", "x"], check=True)
    subprocess.run(["git", "clone", "-q", "--bare", str(work), str(tmp_path / "bare.git")], check=True)
    with rp.released_tree(tmp_path / "bare.git") as tree:
        assert tree != tmp_path / "bare.git"
        assert [(tree / n).read_text() for n in rp.RELEASED_FILES] == [f"# {i}\n" for i in range(len(rp.RELEASED_FILES))]
    assert not tree.exists()
    with rp.released_tree(work) as tree:
        assert tree == work


def test_measure_refuses_sizes_the_release_cannot_run(tmp_path):
    with pytest.raises(ValueError, match="320x640 only"):
        rp.measure(tmp_path, "infer", batch=1, height=64, width=128, bc=4, runs=1)
    with pytest.raises(ValueError, match="mode"):
        rp.measure(tmp_path, "eval", batch=1, height=320, width=640, bc=4, runs=1)


def test_adamw_like_release_keeps_one_dimensional_parameters_out_of_weight_decay():
    net = torch.nn.Sequential(torch.nn.Conv2d(1, 2, 3), torch.nn.BatchNorm2d(2))
    groups = rp.adamw_like_release(net).param_groups
    assert [g["weight_decay"] for g in groups] == [0.0, 0.05]
    assert sorted(p.ndim for p in groups[0]["params"]) == [1, 1, 1]
    assert [p.ndim for p in groups[1]["params"]] == [4]
    assert all(g["lr"] == 1e-3 for g in groups)


# A stand-in for the released code with its interface (what the harness calls), tiny and
# ours: GuideNet(norm_layer, guide, weight_ks, bc) returning pred / in_list / i_list, the
# MSE_and_SCI loss, and a SmoothLoss whose rows-of-three view raises unless N*H*W % 3 == 0.
FAKE_RELEASE = {
    "models.py": """
import torch
import torch.nn as nn
import encoding  # as the release does; only its nn.SyncBatchNorm is named


class Guide(nn.Module):
    pass


class GuideNet(nn.Module):
    def __init__(self, norm_layer=nn.BatchNorm2d, guide=None, weight_ks=3, bc=16):
        super().__init__()
        assert norm_layer is nn.BatchNorm2d and guide is Guide and weight_ks == 1
        self.conv = nn.Conv2d(5, bc, 3, padding=1)
        self.bn = norm_layer(bc)
        self.out = nn.Conv2d(bc, 1, 1)
        self.illu = nn.Conv2d(1, 1, 1)

    def forward(self, img, gray, lidar):
        i = torch.sigmoid(self.illu(gray)) + gray
        pred = self.out(torch.relu(self.bn(self.conv(torch.cat([img, gray, lidar], 1)))))
        return {"pred": pred, "in_list": [gray] * 3, "i_list": [i] * 3}
""",
    "criteria.py": """
import torch.nn as nn
from SCI_loss import SmoothLoss


class MSE_and_SCI(nn.Module):
    def __init__(self):
        super().__init__()
        self.smooth = SmoothLoss()

    def forward(self, outputs, target, inlist, ilist):
        loss = (((outputs - target) ** 2) * (target > 0)).mean()
        for x, i in zip(inlist, ilist):
            loss = loss + self.smooth(x, i)
        return loss
""",
    "SCI_loss.py": """
import torch.nn as nn


class SmoothLoss(nn.Module):
    def rgb2yCbCr(self, x):
        rows = x.contiguous().view(-1, 3).cuda()
        return rows.view(x.shape[0], 1, x.shape[2], x.shape[3])

    def forward(self, x, illu):
        return (self.rgb2yCbCr(x) - illu).abs().mean()
""",
    "enhancer.py": "",
    "IAICD.py": "",
}


@pytest.fixture
def fake_release(tmp_path):
    for name, text in FAKE_RELEASE.items():
        (tmp_path / name).write_text(text)
    return tmp_path


@pytest.mark.parametrize("mode", ["train", "infer"])
def test_measure_runs_a_release_shaped_tree_on_the_cpu(fake_release, mode):
    start = time.perf_counter()
    result = rp.measure(fake_release, mode, batch=1, height=320, width=640, bc=2, runs=2)
    wall_s = time.perf_counter() - start
    assert result["setting"] == {"batch": 1, "height": 320, "width": 640, "bc": 2, "dtype": "float32"}
    # against this test's own clock: the two timed calls fit inside the whole measurement
    assert result["runs"] == 2 and 0 < 2 * result["median_ms"] / 1e3 < wall_s, (result, wall_s)
    assert 0 < result["s_per_image"] < wall_s / 2
    # 320 * 640 is not a multiple of 3: only the train step's loss needs the padded view.
    assert result["sci_rows_padded"] is (mode == "train")
    # Our stand-in for PyTorch-Encoding is reported as such, in every call of a process.
    assert result["encoding_stand_in"] is bool(getattr(sys.modules["encoding"], "ldc_stand_in", False))
    if mode == "train":
        assert np.isfinite(result["last_loss"])


def test_spawn_released_measures_at_our_setting(fake_release):
    opts = tsb.Options(released_repo=str(fake_release), runs=1, infer_runs=1, released_glibc="tuned")
    ours = {"setting": {"batch": 3, "height": 320, "width": 640, "model": {"bc": 2}}}
    result = tsb.spawn_released("train", opts, ours, timeout=300)
    assert "error" not in result, result
    assert result["setting"] == {"batch": 3, "height": 320, "width": 640, "bc": 2, "dtype": "float32"}
    assert result["sci_rows_padded"] is False  # 3 * 320 * 640 is a multiple of 3
    assert result["GLIBC_TUNABLES"] == tsb.GLIBC_TUNED
    failed = tsb.spawn_released("train", tsb.Options(released_repo=str(fake_release / "nowhere"), runs=1), ours,
                                timeout=300)
    assert "not the released LDCNet code" in failed["error"]


def _ours(s_per_image: float, rss: float, bc: int = 16) -> dict:
    model = {"variant": "official", "bc": bc, "dtype": "float32", "param_dtype": "float32"}
    return {"setting": {"batch": 1, "height": 320, "width": 640, "model": model}, "platform": "cpu",
            "device": "cpu", "devices": 1, "compile_s": 1.0, "median_ms": 1e3 * s_per_image,
            "min_ms": 1e3 * s_per_image, "images_per_s": 1 / s_per_image, "s_per_image": s_per_image,
            "peak_rss_gib": rss, "peak_rss_gib_after_compile": rss}


def _theirs(s_per_image: float, rss: float, bc: int = 16) -> dict:
    return {"setting": {"batch": 1, "height": 320, "width": 640, "bc": bc}, "s_per_image": s_per_image,
            "median_ms": 1e3 * s_per_image, "min_ms": 1e3 * s_per_image, "peak_rss_gib": rss,
            "torch": "2.x", "threads": 2, "GLIBC_TUNABLES": None}


def test_reference_rows_use_the_release_measured_in_the_same_run():
    results = {"train": _ours(10.0, 4.0), "released_train": _theirs(12.5, 7.0),
               "infer": _ours(2.0, 1.0), "released_infer": _theirs(3.0, 1.5)}
    rows = {r["quantity"]: r for r in tsb.reference_rows(results) if r["source"] == "this run"}
    assert rows["train step s/image (batch 1; released batch 1)"]["ratio"] == (1.25, 1.25)
    assert rows["train step peak RSS GiB"]["ratio"] == (1.75, 1.75)
    assert rows["inference s/image (batch 1; released batch 1)"]["ratio"] == (1.5, 1.5)
    assert rows["inference peak RSS GiB"]["ratio"] == (1.5, 1.5)
    # The issue's figures are still there, marked as such.
    issue = [r for r in tsb.reference_rows(results) if r["source"] == "issue"]
    assert any(r["quantity"] == "train s/image (batch 1)" and r["reference"] == (11.2, 13.9) for r in issue)
    text = tsb.markdown({**results, "env": {"jax": "x", "GLIBC_TUNABLES": None, "loadavg": [0.0]},
                         "reference_rows": tsb.reference_rows(results)})
    assert "| train step peak RSS GiB | 4 | 7 | 1.75 | this run |" in text
    assert "| released PyTorch train step (torch 2.x, 2 threads, GLIBC_TUNABLES=-) | - | 12500.0 |" in text


def test_reference_rows_skip_a_release_measured_at_another_width():
    results = {"train": _ours(10.0, 4.0, bc=16), "released_train": _theirs(12.5, 7.0, bc=4)}
    assert not [r for r in tsb.reference_rows(results) if r["source"] == "this run"]


def _released_repo() -> str:
    repo = os.environ.get("LDC_RELEASED_REPO", "")
    if not repo:
        pytest.skip("LDC_RELEASED_REPO is not set (a checkout or bare git dir of yanzq95/LDCNet)")
    if not (FIXTURE / "io.npz").exists():
        pytest.skip(f"{FIXTURE} is absent")
    return repo


def test_the_benchmarked_network_and_loss_are_the_fixture_s():
    """What the harness builds (GNS at bc=4, plain BN, the released loss) reproduces the
    released run of the fixture: its train-mode prediction and loss at batch 3."""
    repo = _released_repo()
    with rp.released_tree(repo) as tree:
        released = rp.import_released(tree)
        net = rp.build_released(released, bc=4)
    state = np.load(FIXTURE / "state_dict.npz")
    net.load_state_dict({k: torch.from_numpy(state[k]) for k in state.files})
    io = np.load(FIXTURE / "io.npz")
    rgb, gray, sparse, gt = (torch.from_numpy(io[k]) for k in ("rgb", "gray", "sparse", "gt"))
    net.train()
    out = net(rgb, gray, sparse)
    loss = released.criteria.MSE_and_SCI()(out["pred"], gt, out["in_list"], out["i_list"])
    np.testing.assert_allclose(out["pred"].detach().numpy(), io["train_pred"], rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(float(loss.detach()), float(io["train_loss_total"]), rtol=1e-5)
