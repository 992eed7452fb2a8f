"""Does SCI's released training code learn on this project's synthetic nights? (issue #31, part 1)

    python benchmarks/released_sci.py --repo PATH [--steps 800] [--batch 4] [--crop 96]
        [--train-size 400 | --train-folder DIR] [--height 128 --width 224] [--seed 0] [--log-every 50]
        [--eval-images 8] [--eval-max-side 640] [--fixtures DIR] [--ours-set KEY=VALUE ...] [--threads N]
        [--ours-only | --released-only] [--out benchmarks/results/released_sci.json]
        [--figure docs/sci_released_vs_ours.png]

``PATH`` is the released code (vis-opt-group/SCI): a checkout or a bare git
directory, whose ``HEAD`` is then extracted to a temporary folder. Nothing of
it is copied here: its ``model.py`` (``Network``, ``Finetunemodel``) and
``loss.py`` (``LossFunction``) are imported from there, with PyTorch, on the CPU.

Both runs see the same images in the same order: the synthetic night renders
of ``configs/enhance_sci.py`` (``data.seed`` 0, ``--train-size`` renders of
``--height`` x ``--width``, made by ``ldc_jax.enhance.train.make_source``; or,
with ``--train-folder``, that folder's images, ``data.name="folder"``),
batched by ``ldc_jax.data.images.image_dataset`` with ``--seed`` (random
``--crop`` squares, horizontal flips, ``--batch`` per step).

- Released: what its ``train.py`` does per step (lines 82-92 and 122-126):
  ``Network(stage=3)``, ``weights_init`` applied to the six submodules it names,
  ``Adam(lr=3e-4, betas=(0.9, 0.999), weight_decay=3e-4)``; each step
  ``zero_grad``, ``model._loss(x)``, ``backward``, ``clip_grad_norm_(5)``,
  ``step``, in ``train()`` mode. ``torch.manual_seed(--seed)`` before building
  the network. Only device placement is adapted: its ``loss.py`` calls
  ``.cuda()`` on two constants, which on a machine without CUDA returns the
  tensor itself while this harness runs. Evaluation is its ``test.py``: a
  ``Finetunemodel`` built from the current state dict, ``eval()``, ``no_grad``,
  ``(i, r) = model(x)``, i.e. the first stage, ``r = clamp(x / i, 0, 1)``.
- Ours: ``ldc_jax.enhance.train.train`` with ``configs/enhance_sci.py`` (the
  sizes above and ``--ours-set`` overrides), a checkpoint every ``--log-every``
  steps; each checkpoint's test-time network (``train.test_model``) is run with
  ``enhance.inference.enhance_image``; the exported ``WORKDIR/model`` is loaded
  with ``enhance.compare.load_method`` and checked against the last checkpoint.

At step 0 (the initialisation) and every ``--log-every`` steps: the step's loss
(total, and its fidelity and smoothness sums over the stages) and, on every
evaluation image, ``ldc_jax.metrics.illumination``'s brightening gain, light
following (rho) and spread of the first stage. Evaluation images: ``--eval-images``
renders of the test split (``configs/enhance_sci.py``'s previews), and the real
night frames of ``FIXTURES/night_rgb`` and ``FIXTURES/sci/input`` (SCI's
``data/medium``), shrunk (area) so that the longer side is at most ``--eval-max-side``.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import jax
import numpy as np
from flax import nnx

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import cpu_description, git_head, released_checkout  # noqa: E402
from benchmarks.train_step import set_value  # noqa: E402
from configs import enhance_sci  # noqa: E402
from ldc_jax.data.image_io import list_images, read_rgb, to_float  # noqa: E402
from ldc_jax.data.images import CropFlip, image_dataset  # noqa: E402
from ldc_jax.data.pipeline import train_iterator  # noqa: E402
from ldc_jax.enhance import train as enhance_train  # noqa: E402
from ldc_jax.enhance.compare import load_method  # noqa: E402
from ldc_jax.enhance.inference import enhance_image  # noqa: E402
from ldc_jax.enhance.train import make_source  # noqa: E402
from ldc_jax.metrics.illumination import illumination_metrics, mean_of_defined  # noqa: E402
from ldc_jax.models import functional  # noqa: E402
from ldc_jax.train import step as ts  # noqa: E402
from ldc_jax.train.checkpoint import TrainCheckpointer  # noqa: E402

RELEASED_FILES = ("model.py", "loss.py")
METRICS = ("gain", "rho", "spread")
DEFAULT_FIXTURES = Path(os.environ.get("LDC_SHARED", ROOT.parent / "shared")) / "fixtures"
FIGURE_FRAME = "robotcar_night_1418756721422679"
SIDES = ("released", "ours")


def log(msg: str) -> None:
    print(f"[released_sci.py {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------- the released code


@contextlib.contextmanager
def sci_tree(path: str | Path) -> Iterator[tuple[Path, str | None]]:
    """``(folder holding SCI's model.py and loss.py, commit or None)``: ``path`` itself when it
    holds them, else ``HEAD`` of the bare git directory ``path`` extracted to a temporary folder."""
    with released_checkout(path, marker="model.py", required=RELEASED_FILES, what="SCI",
                           url="https://github.com/vis-opt-group/SCI") as tree:
        yield tree, git_head(Path(path).expanduser().resolve())


def import_released(tree: Path) -> Any:
    """SCI's ``model`` module (it imports ``loss``), imported from ``tree`` and taken out of
    ``sys.modules`` again so that its generic names shadow nothing afterwards."""
    saved = {name: sys.modules.pop(name) for name in ("model", "loss") if name in sys.modules}
    sys.path.insert(0, str(tree))
    try:
        return importlib.import_module("model")
    finally:
        sys.path.remove(str(tree))
        for name in ("model", "loss"):
            sys.modules.pop(name, None)
        sys.modules.update(saved)


@contextlib.contextmanager
def cuda_is_here(torch: Any) -> Iterator[bool]:
    """Without CUDA, ``Tensor.cuda()`` returns the tensor itself (the release's ``loss.py``
    moves two constants with it). Yields whether the stand-in was installed."""
    if torch.cuda.is_available():
        yield False
        return
    original = torch.Tensor.cuda
    torch.Tensor.cuda = lambda self, *args, **kwargs: self
    try:
        yield True
    finally:
        torch.Tensor.cuda = original


def recording_criterion(torch: Any, criterion: Any) -> Any:
    """A ``torch.nn.Module`` around the release's ``LossFunction``: returns its value unchanged
    and, while ``record`` is on, appends ``(total, L_f, L_s)`` of each stage to ``terms``, with
    ``L_f`` and ``L_s`` recomputed by its own members (``l2_loss``, ``smooth_loss``) under ``no_grad``."""

    class RecordingCriterion(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.criterion = criterion
            self.record = False
            self.terms: list[tuple[float, float, float]] = []

        def forward(self, stage_input: Any, illu: Any) -> Any:
            total = self.criterion(stage_input, illu)
            if self.record:
                with torch.no_grad():
                    fid = float(self.criterion.l2_loss(illu, stage_input))
                    smooth = float(self.criterion.smooth_loss(stage_input, illu))
                self.terms.append((float(total.detach()), fid, smooth))
            return total

    return RecordingCriterion()


# ---------------------------------------------------------------- data


class ListSource:
    """A random-access source over images already in memory: ``{"rgb": (H, W, 3) float32}``."""

    def __init__(self, images: list[np.ndarray]):
        self.images = images

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, index: int) -> dict[str, Any]:
        return {"rgb": self.images[index]}


def ours_config(args: argparse.Namespace, workdir: Path) -> Any:
    """``configs/enhance_sci.py`` at this run's sizes, a checkpoint every ``--log-every`` steps,
    then ``--ours-set`` overrides."""
    c = enhance_sci.get_config()
    c.seed = args.seed
    c.data.train_size, c.data.test_size = args.train_size, args.eval_images
    c.data.height, c.data.width = args.height, args.width
    c.data.crop_height = c.data.crop_width = args.crop
    if args.train_folder:
        c.data.name, c.data.root = "folder", str(Path(args.train_folder).resolve())
        c.data.test_root = ""
    c.train.batch_size = args.batch
    c.train.num_steps = args.steps
    c.train.log_every = c.train.checkpoint_every = args.log_every
    c.train.keep_checkpoints = args.steps // args.log_every + 2
    c.train.eval_every = 0
    c.train.num_previews = 1
    for item in args.ours_set:
        try:
            set_value(c, item)
        except (ValueError, KeyError) as e:
            raise SystemExit(f"--ours-set: {e}") from None
    return c


def training_images(config: Any) -> list[np.ndarray]:
    """The renders ``ldc_jax.enhance.train.train`` trains on, (H, W, 3) float32 in [0, 1]."""
    source = make_source(config.data, "train")
    return [source[i]["rgb"] for i in range(len(source))]


def training_batches(images: list[np.ndarray], config: Any) -> Iterator[np.ndarray]:
    """The batches ``train`` draws, in its order: (batch, crop, crop, 3) float32 NHWC."""
    augment = CropFlip(config.data.crop_height, config.data.crop_width, config.data.flip)
    ds = image_dataset(ListSource(images), batch_size=config.train.batch_size, augment=augment, seed=config.seed)
    it = train_iterator(ds, workers=0, read_threads=config.data.read_threads,
                        prefetch_batches=config.data.prefetch_batches)
    for batch in it:
        yield np.asarray(batch["rgb"], np.float32)


def shrink(rgb: np.ndarray, max_side: int) -> np.ndarray:
    h, w = rgb.shape[:2]
    if max_side <= 0 or max(h, w) <= max_side:
        return rgb
    s = max_side / max(h, w)
    return cv2.resize(rgb, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)


def _synthetic(data_cfg: Any) -> Any:
    c = data_cfg.copy_and_resolve_references()
    c.name = "synthetic"
    return c


def eval_sets(config: Any, fixtures: Path | None, max_side: int) -> dict[str, list[dict[str, Any]]]:
    """``{set name: [{"name", "rgb" (H, W, 3) float32 in [0, 1]}]}``: the synthetic test split and
    the real night folders of ``fixtures`` that exist."""
    test = make_source(_synthetic(config.data), "test")
    sets = {"synthetic_test": [{"name": test[i]["name"], "rgb": test[i]["rgb"]} for i in range(len(test))]}
    for name, folder in (("night_rgb", "night_rgb"), ("sci_medium", "sci/input")):
        root = fixtures / folder if fixtures else None
        if root is None or not root.is_dir():
            log(f"no {root}: the {name} set is left out")
            continue
        sets[name] = [{"name": p.stem, "rgb": shrink(to_float(read_rgb(p)), max_side)} for p in list_images(root)]
    return sets


# ---------------------------------------------------------------- evaluation


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None


def evaluate(enhance: Any, sets: dict[str, list[dict[str, Any]]], keep: tuple[str, ...] = ()) -> dict[str, Any]:
    """Metrics of ``enhance: rgb -> (illumination (H, W, C), enhanced (H, W, 3))`` on every set.

    Returns ``{set: {"gain", "rho", "spread" (means over the set; rho over its finite values),
    "rho_undefined" (images whose map is constant), "per_image": {name: {...}}}, "all": {...},
    "kept": {name: (illumination, enhanced)}}`` for the images named in ``keep``."""
    out: dict[str, Any] = {"kept": {}}
    pooled: dict[str, list[float]] = {k: [] for k in METRICS}
    for set_name, items in sets.items():
        per_image = {}
        for item in items:
            illu, enhanced = enhance(item["rgb"])
            per_image[item["name"]] = illumination_metrics(item["rgb"], illu, enhanced)
            if item["name"] in keep:
                out["kept"][item["name"]] = (illu, enhanced)
        summary: dict[str, Any] = {}
        for k in METRICS:
            vals = [m[k] for m in per_image.values()]
            pooled[k] += vals
            summary[k] = _finite(mean_of_defined(vals))
        summary["rho_undefined"] = int(sum(not math.isfinite(m["rho"]) for m in per_image.values()))
        summary["per_image"] = {n: {k: _finite(v) for k, v in m.items()} for n, m in per_image.items()}
        out[set_name] = summary
    out["all"] = {}
    for k in METRICS:
        out["all"][k] = _finite(mean_of_defined(pooled[k]))
    return out


def _record(step: int, loss: dict[str, float] | None, metrics: dict[str, Any], final: bool) -> dict[str, Any]:
    rec: dict[str, Any] = {"step": step, **(loss or {})}
    rec["metrics"] = {
        s: (v if final else {k: x for k, x in v.items() if k != "per_image"})
        for s, v in metrics.items() if s != "kept"
    }
    return rec


# ---------------------------------------------------------------- the two runs


def run_released(args: argparse.Namespace, config: Any, images: list[np.ndarray],
                 sets: dict[str, list[dict[str, Any]]], keep: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """Train the released ``Network`` on the shared batches; ``(JSON record, {keep: (illumination,
    enhanced)} at the last step)``."""
    import torch  # noqa: PLC0415

    if args.threads:
        torch.set_num_threads(args.threads)
    with sci_tree(args.repo) as (tree, commit), cuda_is_here(torch) as stand_in:
        sci = import_released(tree)
        torch.manual_seed(args.seed)
        np.random.seed(args.seed)
        model = sci.Network(stage=3)
        for part in (model.enhance.in_conv, model.enhance.conv, model.enhance.out_conv,
                     model.calibrate.in_conv, model.calibrate.convs, model.calibrate.out_conv):
            part.apply(model.weights_init)
        criterion = recording_criterion(torch, model._criterion)
        model._criterion = criterion
        optimizer = torch.optim.Adam(model.parameters(), lr=3e-4, betas=(0.9, 0.999), weight_decay=3e-4)
        tmp = Path(tempfile.mkdtemp(prefix="sci_state_"))

        def enhancer() -> Any:
            """Its test.py's model from the current weights: ``Finetunemodel``, eval mode."""
            path = tmp / "weights.pt"
            torch.save(model.state_dict(), path)
            with torch.random.fork_rng(devices=[]):
                test = sci.Finetunemodel(str(path))
            test.eval()

            def enhance(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
                x = torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1)[None], np.float32))
                with torch.no_grad():
                    i, r = test(x)
                return i[0].numpy().transpose(1, 2, 0), r[0].numpy().transpose(1, 2, 0)

            return enhance

        log_rows = [_record(0, None, evaluate(enhancer(), sets), False)]
        batches = training_batches(images, config)
        t0 = time.perf_counter()
        train_s = 0.0
        kept: dict[str, Any] = {}
        for step in range(1, args.steps + 1):
            x = torch.from_numpy(np.ascontiguousarray(next(batches).transpose(0, 3, 1, 2)))
            logged = step % args.log_every == 0 or step == args.steps
            criterion.record, criterion.terms = logged, []
            t_step = time.perf_counter()
            model.train()
            optimizer.zero_grad()
            loss = model._loss(x)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 5)
            optimizer.step()
            train_s += time.perf_counter() - t_step
            if logged:
                terms = np.array(criterion.terms)
                row_loss = {"loss": loss.item(), "fidelity": float(terms[:, 1].sum()),
                            "smoothness": float(terms[:, 2].sum()),
                            "fidelity_weight_implied": float((terms[:, 0] - terms[:, 2]).sum() / terms[:, 1].sum())}
                metrics = evaluate(enhancer(), sets, keep=(keep,) if step == args.steps else ())
                kept = metrics["kept"]
                log_rows.append(_record(step, row_loss, metrics, step == args.steps))
                log(f"released step {step}: loss {row_loss['loss']:.4f} "
                    + " ".join(f"{k} {_fmt(metrics['all'][k])}" for k in METRICS))
        record = {
            "repo": str(Path(args.repo).resolve()), "commit": commit, "cuda_stand_in": stand_in,
            "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
            "procedure": {
                "network": "model.Network(stage=3)",
                "init": "Network.weights_init on enhance.in_conv/conv/out_conv, calibrate.in_conv/convs/out_conv",
                "optimizer": "torch.optim.Adam(lr=3e-4, betas=(0.9, 0.999), weight_decay=3e-4)",
                "clip": "nn.utils.clip_grad_norm_(model.parameters(), 5)",
                "loss": "model._loss: sum over stages of LossFunction(in_list[s], i_list[s])",
                "eval": "Finetunemodel(state dict).eval(): stage 1, r = clamp(x / i, 0, 1)",
            },
            "train_seconds": train_s, "seconds": time.perf_counter() - t0, "log": log_rows,
        }
    return record, kept


def run_ours(args: argparse.Namespace, config: Any, sets: dict[str, list[dict[str, Any]]], workdir: Path,
             keep: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """Train ours with ``ldc_jax.enhance.train.train``; evaluate each checkpoint and the export.
    Returns ``(JSON record, {keep: (illumination, enhanced)} at the last step)``."""


    if workdir.exists() and any(workdir.iterdir()):
        raise SystemExit(f"{workdir} is not empty: ours would resume from its checkpoints")
    model = enhance_train.make_enhancer(config.model, config.seed)
    graphdef, params, batch_stats = functional.split_model(model, train=False)
    template = ts.create_train_state(params, batch_stats, enhance_train.make_optimizer(config.optim))

    def enhancer_of(p: Any, b: Any) -> Any:
        test = enhance_train.test_model(nnx.merge(graphdef, *jax.device_get((p, b))))
        return lambda rgb: enhance_image(test, rgb)

    log_rows = [_record(0, None, evaluate(enhancer_of(params, batch_stats), sets), False)]
    t0 = time.perf_counter()
    enhance_train.train(config, workdir)
    train_s = time.perf_counter() - t0
    losses = {}
    for line in (workdir / "metrics.jsonl").read_text().splitlines():
        rec = json.loads(line)
        losses[rec["step"]] = {"loss": rec["loss"], "fidelity": rec.get("fidelity"),
                               "smoothness": rec.get("smoothness")}
    ckpt = TrainCheckpointer(workdir / "checkpoints", keep=config.train.keep_checkpoints)
    kept: dict[str, Any] = {}
    last = None
    try:
        for step in sorted(losses):
            _, state = ckpt.restore(template, None, step=step)
            final = step == args.steps
            metrics = evaluate(enhancer_of(state.params, state.batch_stats), sets,
                               keep=(keep,) if final else ())
            if final:
                kept, last = metrics["kept"], metrics
            log_rows.append(_record(step, losses[step], metrics, final))
            log(f"ours step {step}: loss {losses[step]['loss']:.4f} "
                + " ".join(f"{k} {_fmt(metrics['all'][k])}" for k in METRICS))
    finally:
        ckpt.close()
    export_check = None
    if last is not None:
        exported = evaluate(load_method(str(workdir / "model")), sets)
        export_check = max(abs((exported["all"][k] or 0.0) - (last["all"][k] or 0.0)) for k in METRICS)
    record = {
        "workdir": str(workdir), "config": json.loads(config.to_json()), "overrides": list(args.ours_set),
        "train_seconds": train_s, "seconds": time.perf_counter() - t0,
        "export_vs_last_checkpoint_max_abs_diff": export_check, "log": log_rows,
    }
    return record, kept


# ---------------------------------------------------------------- report


def _fmt(v: float | None, spec: str = ".3f") -> str:
    return "-" if v is None else format(v, spec)


def table(results: dict[str, Any]) -> str:
    """The per-step table (metrics: mean over all evaluation images) and the final rows per set."""
    rows: dict[int, dict[str, dict]] = {}
    for side in SIDES:
        for rec in results.get(side, {}).get("log", []):
            rows.setdefault(rec["step"], {})[side] = rec
    head = ("step", "rel loss", "ours loss", "rel gain", "rel rho", "rel spread", "ours gain", "ours rho",
            "ours spread")
    lines = ["| " + " | ".join(head) + " |", "|" + "---:|" * len(head)]
    for step in sorted(rows):
        r, o = rows[step].get("released", {}), rows[step].get("ours", {})
        cells = [str(step), _fmt(r.get("loss"), ".4f"), _fmt(o.get("loss"), ".4f")]
        for rec in (r, o):
            m = rec.get("metrics", {}).get("all", {})
            cells += [_fmt(m.get(k)) for k in METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "| set (last step) | side | loss fid / smooth | gain | rho | spread | rho undefined |",
              "|---|---|---:|---:|---:|---:|---:|"]
    for side in SIDES:
        log_rows = results.get(side, {}).get("log", [])
        if not log_rows:
            continue
        last = log_rows[-1]
        for set_name, m in last["metrics"].items():
            if set_name == "all":
                continue
            terms = f"{_fmt(last.get('fidelity'))} / {_fmt(last.get('smoothness'))}"
            lines.append(f"| {set_name} ({len(m['per_image'])}) | {side} | {terms} | "
                         + " | ".join(_fmt(m[k]) for k in METRICS) + f" | {m['rho_undefined']} |")
    return "\n".join(lines)


def draw(results: dict[str, Any], kept: dict[str, dict], frame: dict[str, Any] | None, out: Path) -> Path:
    """Loss and metric curves of both runs (top); the frame's input, outputs and maps (bottom)."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, axes = plt.subplots(2, 5, figsize=(20, 7.5))
    styles = {"released": dict(color="tab:red"), "ours": dict(color="tab:blue")}
    for side in SIDES:
        rows = results.get(side, {}).get("log", [])
        if not rows:
            continue
        trained = [r for r in rows if "loss" in r]
        steps = [r["step"] for r in trained]
        axes[0, 0].plot(steps, [r["loss"] for r in trained], label=f"{side}: total", **styles[side])
        axes[0, 1].plot(steps, [r["fidelity"] for r in trained], label=f"{side}: fidelity", **styles[side])
        axes[0, 1].plot(steps, [r["smoothness"] for r in trained], ls="--", label=f"{side}: smoothness",
                        **styles[side])
        for ax, k in zip(axes[0, 2:], METRICS):
            for set_name, ls in (("synthetic_test", "-"), ("night_rgb", "--"), ("sci_medium", ":")):
                vals = [r["metrics"].get(set_name, {}).get(k) for r in rows]
                if any(v is not None for v in vals):
                    ax.plot([r["step"] for r in rows], [np.nan if v is None else v for v in vals], ls=ls,
                            label=f"{side}: {set_name}", **styles[side])
    axes[0, 0].set_yscale("log")
    axes[0, 1].set_yscale("log")
    for ax, title in zip(axes[0], ("loss (the step's batch)", "sum over stages", "brightening gain",
                                   "light following (Spearman rho)", "illumination p95 / p5")):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("step")
        ax.legend(fontsize=7)
    for ax in axes[1]:
        ax.axis("off")
    if frame is not None:
        panels = [(frame["rgb"], f"input ({frame['name']})")]
        for side in SIDES:
            if frame["name"] in kept.get(side, {}):
                panels.append((kept[side][frame["name"]][1], f"{side}: output (stage 1)"))
        for side in SIDES:
            if frame["name"] in kept.get(side, {}):
                panels.append((kept[side][frame["name"]][0], f"{side}: illumination"))
        for ax, (img, title) in zip(axes[1], panels):
            ax.imshow(np.clip(img, 0, 1))
            ax.set_title(title, fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repo", help="the released SCI code: a checkout or a bare git directory")
    p.add_argument("--steps", type=int, default=800)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--crop", type=int, default=96, help="square random crop, px")
    p.add_argument("--train-size", type=int, default=400, help="synthetic training renders")
    p.add_argument("--train-folder", help="train both on this folder of images instead of the synthetic renders "
                   "(the evaluation sets stay the same)")
    p.add_argument("--height", type=int, default=128, help="render height, px")
    p.add_argument("--width", type=int, default=224, help="render width, px")
    p.add_argument("--seed", type=int, default=0, help="batches, flips, both networks' initialisation")
    p.add_argument("--log-every", type=int, default=50)
    p.add_argument("--eval-images", type=int, default=8, help="synthetic test renders to evaluate on")
    p.add_argument("--eval-max-side", type=int, default=640, help="real frames are shrunk to this, px (0: not)")
    p.add_argument("--fixtures", default=str(DEFAULT_FIXTURES), help="the shared fixtures folder ('' for none)")
    p.add_argument("--ours-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override configs/enhance_sci.py for ours, e.g. loss.ycbcr_mode=released")
    p.add_argument("--threads", type=int, default=0, help="PyTorch's CPU threads (0: its default)")
    p.add_argument("--workdir", help="ours' training folder (must be empty; default: a temporary one)")
    side = p.add_mutually_exclusive_group()
    side.add_argument("--ours-only", action="store_true")
    side.add_argument("--released-only", action="store_true")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "released_sci.json")
    p.add_argument("--figure", type=Path, default=None)
    args = p.parse_args(argv)
    if not args.ours_only and not args.repo:
        p.error("--repo is needed unless --ours-only")
    if min(args.steps, args.batch, args.crop, args.log_every) < 1:
        p.error("--steps, --batch, --crop and --log-every must be positive")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    t0 = time.perf_counter()
    fixtures = Path(args.fixtures) if args.fixtures else None
    with tempfile.TemporaryDirectory(prefix="sci_ours_") as tmp:
        workdir = Path(args.workdir) if args.workdir else Path(tmp) / "workdir"
        config = ours_config(args, workdir)
        log(f"rendering {config.data.train_size} training images and the evaluation sets")
        images = training_images(config) if not args.ours_only else []
        sets = eval_sets(config, fixtures, args.eval_max_side)
        results: dict[str, Any] = {
            "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
            "cpu": {**cpu_description(), "cpu_count": os.cpu_count()},
            "eval_sets": {name: [item["name"] for item in items] for name, items in sets.items()},
            "metrics_of": "stage 1 of each network: illumination i and r = clamp(x / i, 0, 1)",
            "table_metrics": "mean over all evaluation images (rho over those with a non-constant map)",
        }
        frame = next((item for items in sets.values() for item in items if item["name"] == FIGURE_FRAME),
                     sets["synthetic_test"][0] if sets["synthetic_test"] else None)
        keep = frame["name"] if frame is not None else ""
        kept: dict[str, dict] = {}
        if not args.ours_only:
            results["released"], kept["released"] = run_released(args, config, images, sets, keep)
        if not args.released_only:
            results["ours"], kept["ours"] = run_ours(args, config, sets, workdir, keep)
    results["seconds"] = time.perf_counter() - t0
    text = table(results)
    print(text)
    results["table"] = text
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(_jsonable(results), indent=2) + "\n")
        print(f"wrote {args.out}")
    if args.figure:
        print(f"wrote {draw(results, kept, frame, args.figure)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
