"""Time the released PyTorch LDCNet on this machine, so ratios come from one run (issue #10).

    python benchmarks/released_pytorch.py --repo PATH [--mode train|infer] [--batch 1]
        [--height 320 --width 640] [--bc 16] [--runs 3] [--threads 0] [--seed 0] [--out F.json]

``PATH`` is the released code (yanzq95/LDCNet): a checkout (``git clone
https://github.com/yanzq95/LDCNet``) or a bare git directory of it, whose
``HEAD`` is then extracted to a temporary folder. Nothing of it is copied into
this repository; it is imported from there, with PyTorch (the ``torch`` extra of
``pyproject.toml``). ``benchmarks/train_step.py --released-repo PATH`` runs this
in child processes beside its own measurements and prints the ratios.

What runs, on the CPU, float32:

- the network of the released ``GNS`` config: ``models.GuideNet(guide=Guide,
  weight_ks=1, bc=...)`` with ``torch.nn.BatchNorm2d`` where the release names
  PyTorch-Encoding's ``SyncBatchNorm`` (the same layer on one device; a stand-in
  ``encoding`` module is installed when that package is absent). Inputs are
  NCHW: ``rgb`` normalised with the release's mean and std, ``gray`` in [0, 1],
  ``lidar`` (5 % of pixels) and ``gt`` (30 %) in metres, drawn at random.
- ``infer``: ``net.eval()`` under ``torch.no_grad()``, as its ``test.py``.
- ``train``: one step of its ``train.py``: ``zero_grad``, forward, the released
  loss ``criteria.MSE_and_SCI``, ``backward``, and ``AdamW(lr=1e-3,
  weight_decay=0.05)`` with one-dimensional parameters out of weight decay, as
  its ``utils.config_param`` groups them.

The released SCI smoothness loss views its one-channel input as rows of three
values, so it raises unless batch x H x W is divisible by 3 (it is for the
release's batch 3, not for batch 1 at 320 x 640). Then, and only then, that view
is given the flattened image padded with zeros to the next multiple of three
(``padded_rows``; recorded as ``sci_rows_padded``). The loss changes by the
padded row; the work is the same.

Timing is ``benchmarks.common.time_calls`` (one warm-up, then ``--runs``; median
and min), peak memory the process's ``ru_maxrss``: run each mode in its own
process (``train_step.py`` does) so each peak is its own.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import math
import os
import sys
import time
import types
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import peak_rss_gib, released_checkout, time_calls, write_results  # noqa: E402

# The release's input normalisation (configs/GNS.yaml, 8-bit RGB).
RGB_MEAN = (90.995, 96.2278, 94.3213)
RGB_STD = (79.2382, 80.5267, 82.1483)
RELEASED_FILES = ("models.py", "criteria.py", "SCI_loss.py", "enhancer.py", "IAICD.py")
# The size the release's PAM pooling windows are fixed to.
RELEASED_SIZE = (320, 640)


def log(msg: str) -> None:
    print(f"[released_pytorch.py {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def released_tree(path: str | Path) -> contextlib.AbstractContextManager[Path]:
    """The folder holding the released code's files: ``path`` itself when it has them,
    else ``HEAD`` of the bare git directory ``path`` extracted to a temporary folder."""
    return released_checkout(path, marker="models.py", required=RELEASED_FILES, what="LDCNet",
                             url="https://github.com/yanzq95/LDCNet")


def _install_encoding_stand_in(torch: Any) -> bool:
    """Make ``import encoding`` work without PyTorch-Encoding: the release only takes
    ``encoding.nn.SyncBatchNorm`` from it at import (and its data-parallel wrappers in
    ``utils.py``, which this benchmark does not import). Returns whether it was needed."""
    try:
        return bool(getattr(importlib.import_module("encoding"), "ldc_stand_in", False))
    except ImportError:
        pass
    encoding = types.ModuleType("encoding")
    encoding.nn = types.SimpleNamespace(SyncBatchNorm=torch.nn.BatchNorm2d)
    encoding.ldc_stand_in = True
    sys.modules["encoding"] = encoding
    return True


def padded_rows(to_rows: Callable[[Any, Any], Any]) -> Callable[[Any, Any], Any]:
    """Wrap the release's ``SmoothLoss.rgb2yCbCr(self, x)`` (x: N x 1 x H x W) so that it runs
    when N*H*W is not a multiple of 3: it then sees the flattened x padded with zeros to the
    next multiple, as a 1 x 1 x 1 x L tensor, and the first N*H*W values of its result come
    back as N x 1 x H x W. Inputs that are a multiple of 3 go through unchanged."""
    import torch

    def wrapped(self: Any, x: Any) -> Any:
        count = x.numel()
        if count % 3 == 0:
            return to_rows(self, x)
        flat = x.contiguous().reshape(-1)
        padded = torch.cat([flat, flat.new_zeros(3 - count % 3)]).reshape(1, 1, 1, -1)
        return to_rows(self, padded).reshape(-1)[:count].reshape(x.shape[0], 1, x.shape[2], x.shape[3])

    wrapped.__wrapped__ = to_rows  # type: ignore[attr-defined]
    return wrapped


def import_released(tree: Path) -> types.SimpleNamespace:
    """Import the release's ``models``, ``criteria`` and ``SCI_loss`` from ``tree`` on the CPU.

    Its loss moves constants with ``.cuda()``; without CUDA, ``torch.Tensor.cuda``
    returns the tensor itself (the benchmark runs on the CPU by design)."""
    import torch

    stand_in = _install_encoding_stand_in(torch)
    if not torch.cuda.is_available():
        torch.Tensor.cuda = lambda self, *args, **kwargs: self  # type: ignore[method-assign]
    names = ("models", "criteria", "SCI_loss", "enhancer", "IAICD")
    for name in names:  # an earlier import_released's modules would shadow this tree's
        sys.modules.pop(name, None)
    sys.path.insert(0, str(tree))
    try:
        modules = {name: importlib.import_module(name) for name in ("models", "criteria", "SCI_loss")}
    finally:
        sys.path.remove(str(tree))
    return types.SimpleNamespace(**modules, encoding_stand_in=stand_in)


def build_released(released: types.SimpleNamespace, bc: int) -> Any:
    """The released GNS network (``weight_ks=1``) at base width ``bc``, with plain batch norm."""
    import torch

    return released.models.GuideNet(norm_layer=torch.nn.BatchNorm2d, guide=released.models.Guide, weight_ks=1, bc=bc)


def adamw_like_release(net: Any) -> Any:
    """AdamW(lr=1e-3, weight_decay=0.05) of configs/GNS.yaml, biases and norms (1-D) undecayed."""
    import torch

    flat = [p for p in net.parameters() if p.ndim == 1]
    rest = [p for p in net.parameters() if p.ndim != 1]
    return torch.optim.AdamW([{"params": flat, "weight_decay": 0.0}, {"params": rest}], lr=1e-3, weight_decay=0.05)


def synthetic_inputs(batch: int, height: int, width: int, seed: int) -> dict[str, Any]:
    """Random NCHW float32 inputs of the release's kinds: ``rgb`` (normalised), ``gray`` [0, 1],
    ``lidar`` and ``gt`` metres (0 = none)."""
    import torch

    g = torch.Generator().manual_seed(seed)
    shape = (batch, 1, height, width)
    rgb8 = torch.rand((batch, 3, height, width), generator=g) * 255.0
    mean = torch.tensor(RGB_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(RGB_STD).view(1, 3, 1, 1)

    def depth(fraction: float) -> Any:
        keep = torch.rand(shape, generator=g) < fraction
        return torch.where(keep, 1.0 + 79.0 * torch.rand(shape, generator=g), torch.zeros(shape))

    return {
        "rgb": (rgb8 - mean) / std,
        "gray": torch.rand(shape, generator=g),
        "lidar": depth(0.05),
        "gt": depth(0.3),
    }


def measure(repo: str | Path, mode: str, *, batch: int, height: int, width: int, bc: int, runs: int,
            seed: int = 0, threads: int = 0) -> dict[str, Any]:
    """Build the released network and time ``mode`` ("train" or "infer") in this process.

    Returns ``median_ms``, ``min_ms``, ... (``time_calls``), ``s_per_image``,
    ``peak_rss_gib`` (and after building), the setting, and the versions."""
    if mode not in ("train", "infer"):
        raise ValueError(f"mode must be 'train' or 'infer', got {mode!r}")
    if (height, width) != RELEASED_SIZE:
        raise ValueError(
            f"the released network runs at {RELEASED_SIZE[0]}x{RELEASED_SIZE[1]} only (its PAM pooling "
            f"windows are fixed to that input), got {height}x{width}"
        )
    import torch

    if threads > 0:
        torch.set_num_threads(threads)
    torch.manual_seed(seed)
    with released_tree(repo) as tree:
        released = import_released(tree)
        net = build_released(released, bc)
    inputs = synthetic_inputs(batch, height, width, seed)
    padded = (batch * height * width) % 3 != 0 and mode == "train"
    result: dict[str, Any] = {
        "mode": mode,
        "setting": {"batch": batch, "height": height, "width": width, "bc": bc, "dtype": "float32"},
        "params": int(sum(p.numel() for p in net.parameters())),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "encoding_stand_in": released.encoding_stand_in,
        "sci_rows_padded": padded,
        "GLIBC_TUNABLES": os.environ.get("GLIBC_TUNABLES"),
        "loadavg": list(os.getloadavg()),
    }
    rgb, gray, lidar, gt = (inputs[k] for k in ("rgb", "gray", "lidar", "gt"))
    losses: list[float] = []
    if mode == "infer":
        net.eval()

        def call() -> None:
            with torch.no_grad():
                net(rgb, gray, lidar)["pred"]
    else:
        net.train()
        smooth = released.SCI_loss.SmoothLoss
        if padded:
            smooth.rgb2yCbCr = padded_rows(smooth.rgb2yCbCr)
        criterion = released.criteria.MSE_and_SCI()
        optimizer = adamw_like_release(net)

        def call() -> None:
            optimizer.zero_grad()
            out = net(rgb, gray, lidar)
            loss = criterion(out["pred"], gt, out["in_list"], out["i_list"])
            loss.backward()
            optimizer.step()
            losses.append(float(loss.detach()))

    result["peak_rss_gib_after_build"] = peak_rss_gib()
    log(f"{mode}: released GNS bc={bc}, batch {batch} x {height} x {width}, {result['threads']} threads; "
        f"warm-up and {runs} timed calls")
    result.update(time_calls(call, runs))
    result["s_per_image"] = result["median_ms"] / 1e3 / batch
    result["peak_rss_gib"] = peak_rss_gib()
    result["loadavg_end"] = list(os.getloadavg())
    if losses:
        result["last_loss"] = losses[-1]
        if not all(math.isfinite(v) for v in losses):
            raise FloatingPointError(f"the released train step gave a non-finite loss: {losses}")
    log(f"{mode}: median {result['median_ms']:.1f} ms a call, peak RSS {result['peak_rss_gib']:.2f} GiB")
    return result


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repo", required=True, help="the released code: a checkout, or a bare git directory")
    p.add_argument("--mode", default="train", choices=["train", "infer"])
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--height", type=int, default=RELEASED_SIZE[0])
    p.add_argument("--width", type=int, default=RELEASED_SIZE[1])
    p.add_argument("--bc", type=int, default=16)
    p.add_argument("--runs", type=int, default=3, help="timed calls after the warm-up")
    p.add_argument("--threads", type=int, default=0, help="torch.set_num_threads (0: PyTorch's default)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="write the result as JSON here")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        result = measure(args.repo, args.mode, batch=args.batch, height=args.height, width=args.width,
                         bc=args.bc, runs=args.runs, seed=args.seed, threads=args.threads)
    except Exception as e:  # the parent (train_step.py) reads why from the JSON
        write_results(args.out, {"mode": args.mode, "error": f"{type(e).__name__}: {str(e)[:500]}"})
        raise
    write_results(args.out, result)
    print(f"released {args.mode}: {result['s_per_image']:.3f} s/image (median of {result['runs']}), "
          f"peak RSS {result['peak_rss_gib']:.2f} GiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
