"""Self-supervised training of SCI and SCI+RICD (the paper's generalisation study).

    python -m ldc_jax.enhance train --config configs/enhance_sci.py --workdir runs/sci
    python -m ldc_jax.enhance train --config configs/enhance_sci_ricd.py --workdir runs/sci_ricd \\
        --config.data.name=folder --config.data.root=/data/LOL/low

SCI's recipe (``vis-opt-group/SCI`` ``train.py``): the weight-shared 3-stage
cascade, loss per stage ``1.5 * L_f + L_s`` summed over the stages, gradients
clipped to global norm 5, then Adam (lr 3e-4, betas 0.9/0.999) with L2 weight
decay 3e-4 added to the gradient (PyTorch's ``Adam(weight_decay=...)``, not
AdamW), convolutions initialised N(0, 0.02) with zero bias and BN scales
N(1, 0.02). SCI+RICD is the same with the RICD branch in the illumination
estimator (its convolutions keep LDCNet's released initialisation).

The loop is ``ldc_jax.train.loop.run_loop`` (checkpoints with the data iterator,
``metrics.jsonl``, TensorBoard, progress bar, SIGTERM save, resume); at the end
the test-time network (the illumination estimator alone, as SCI's
``Finetunemodel``) is exported to ``WORKDIR/model``, which
``python -m ldc_jax.enhance run --weights WORKDIR/model`` reads.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import numpy as np
import optax
from flax import nnx

from ldc_jax import losses, sharding
from ldc_jax.data.image_io import to_uint8, write_rgb
from ldc_jax.data.images import CropFlip, ImageFolderSource, SyntheticNightImages, image_dataset
from ldc_jax.data.pipeline import train_iterator
from ldc_jax.enhance.inference import enhance_image
from ldc_jax.models import checkpoint as model_checkpoint
from ldc_jax.models import functional
from ldc_jax.models.enhancer import SCITestModel, StagedEnhancer, sci_enhancer, sci_init_
from ldc_jax.step_cache import StepCache, run_context
from ldc_jax.train import step as ts
from ldc_jax.train.checkpoint import TrainCheckpointer
from ldc_jax.train.loop import Logger, run_loop

KINDS = ("sci", "sci_ricd")


def make_enhancer(model_cfg: Any, seed: int) -> StagedEnhancer:
    """SCI (``kind="sci"``) or SCI+RICD, with SCI's training initialisation."""
    if model_cfg.kind not in KINDS:
        raise ValueError(f"model.kind must be one of {KINDS}, got {model_cfg.kind!r}")
    model = sci_enhancer(
        ricd=model_cfg.kind == "sci_ricd", ricd_kernels=tuple(model_cfg.ricd_kernels),
        stages=model_cfg.stages, rngs=nnx.Rngs(seed),
    )
    sci_init_(model, seed)
    return model


def make_optimizer(optim_cfg: Any) -> optax.GradientTransformation:
    """Clip to global norm, L2 weight decay added to the gradient, then Adam (PyTorch ``Adam``)."""
    parts = []
    if optim_cfg.clip_norm > 0:
        parts.append(optax.clip_by_global_norm(optim_cfg.clip_norm))
    if optim_cfg.weight_decay > 0:
        parts.append(optax.add_decayed_weights(optim_cfg.weight_decay))
    parts.append(optax.adam(optim_cfg.lr, b1=optim_cfg.b1, b2=optim_cfg.b2, eps=optim_cfg.eps))
    return optax.chain(*parts)


def enhance_loss(loss_cfg: Any):
    """``compute_loss(model, batch)`` for ``train_step.make_train_step``: SCI's loss over the stages."""

    def compute_loss(model: StagedEnhancer, batch: dict) -> dict[str, jax.Array]:
        inputs, illus = model(batch["rgb"])
        terms = losses.sci_loss(
            illus, inputs, fidelity_weight=loss_cfg.fidelity, smooth_weight=loss_cfg.smoothness,
            sigma=loss_cfg.sigma, ycbcr_mode=loss_cfg.ycbcr_mode,
        )
        return {"total": terms["total"], "fidelity": terms["fidelity"], "smoothness": terms["smoothness"]}

    return compute_loss


def make_source(data_cfg: Any, split: str) -> Any:
    """``data.name``: "synthetic" (night renders; the test split has day references) or
    "folder" (``data.root``, or ``data.test_root`` for the test split)."""
    if data_cfg.name == "synthetic":
        num = data_cfg.train_size if split == "train" else data_cfg.test_size
        return SyntheticNightImages(num, data_cfg.seed, split, data_cfg.height, data_cfg.width,
                                    noise_scale=data_cfg.get("noise_scale", 1.0),
                                    darkness=data_cfg.get("darkness", 0.0))
    if data_cfg.name == "folder":
        root = data_cfg.root if split == "train" else (data_cfg.test_root or data_cfg.root)
        if not root:
            raise ValueError("data.name='folder' needs data.root (a folder of low-light images)")
        return ImageFolderSource(root)
    raise ValueError(f"data.name must be 'synthetic' or 'folder', got {data_cfg.name!r}")


def test_model(enhancer: StagedEnhancer) -> SCITestModel:
    """The test-time network of a trained cascade, in eval mode (running BN statistics)."""
    model = SCITestModel(enhancer.enhance)
    model.eval()
    return model


def export(directory: Path, graphdef: nnx.GraphDef, state: ts.TrainState, config: Any) -> Path:
    enhancer = nnx.merge(graphdef, *jax.device_get((state.params, state.batch_stats)))
    meta = {
        "model": "sci", "channels": 3, "layers": 1, "ricd": config.model.kind == "sci_ricd",
        "ricd_kernels": list(config.model.ricd_kernels), "kind": config.model.kind, "step": int(state.step),
    }
    return model_checkpoint.save_model(directory, test_model(enhancer), metadata=meta)


def _write_samples(path: Path, graphdef: nnx.GraphDef, state: ts.TrainState, images: list[np.ndarray]) -> None:
    """One row per image: input, enhanced, illumination (process 0's preview during training)."""
    model = test_model(nnx.merge(graphdef, *jax.device_get((state.params, state.batch_stats))))
    rows = []
    for rgb in images:
        illu, enhanced = enhance_image(model, rgb)
        rows.append(np.concatenate([to_uint8(rgb), to_uint8(enhanced), to_uint8(illu)], axis=1))
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]
    path.parent.mkdir(parents=True, exist_ok=True)
    write_rgb(path, np.concatenate(rows, axis=0))


def train(config: Any, workdir: str | Path) -> dict[str, Any]:
    """Train (resuming from ``workdir``'s checkpoints), export ``WORKDIR/model``; returns the last metrics."""
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    log = Logger(workdir)
    if jax.process_index() == 0:
        (workdir / "config.json").write_text(config.to_json(indent=2))
    mesh = sharding.make_mesh(config.train.num_devices or None)
    if config.train.batch_size % mesh.size:
        raise ValueError(f"train.batch_size={config.train.batch_size} must be a multiple of the {mesh.size} devices")
    source = make_source(config.data, "train")
    augment = CropFlip(config.data.crop_height, config.data.crop_width, config.data.flip)
    data = train_iterator(
        image_dataset(source, batch_size=config.train.batch_size // jax.process_count(), augment=augment,
                      seed=config.seed),
        workers=config.data.workers, read_threads=config.data.read_threads,
        prefetch_batches=config.data.prefetch_batches,
    )

    model = make_enhancer(config.model, config.seed)
    graphdef_train, params, batch_stats = functional.split_model(model, train=True)
    graphdef_eval, _, _ = functional.split_model(model, train=False)
    tx = make_optimizer(config.optim)
    rep, bat = sharding.replicated(mesh), sharding.batch_sharding(mesh)
    params, batch_stats = sharding.replicate(mesh, (params, batch_stats))
    state = jax.jit(lambda p, b: ts.create_train_state(p, b, tx), out_shardings=rep)(params, batch_stats)
    step = jax.jit(
        ts.make_train_step(graphdef_train, tx, None, compute_loss=enhance_loss(config.loss),
                           schedule=optax.constant_schedule(config.optim.lr)),
        in_shardings=(rep, bat, rep), out_shardings=(rep, rep), donate_argnums=0,
    )
    ckpt = TrainCheckpointer(workdir / "checkpoints", keep=config.train.keep_checkpoints)
    if ckpt.latest_step() is not None:
        start, state = ckpt.restore(state, data)
        log.info(f"resumed from step {start}")

    preview_source = make_source(config.data, "test")
    previews = [preview_source[i]["rgb"] for i in range(min(config.train.num_previews, len(preview_source)))]

    def on_eval(state: ts.TrainState, done: int) -> None:
        if jax.process_index() == 0 and previews:
            _write_samples(workdir / "samples" / f"step_{done:06d}.png", graphdef_eval, state, previews)

    try:
        state, stopped_at = run_loop(
            state=state, step_fn=step, data=data, mesh=mesh, ckpt=ckpt, log=log,
            total_steps=config.train.num_steps, train_cfg=config.train, seed=config.seed, on_eval=on_eval,
            step_cache=StepCache.for_jax_cache(run_context(config)),
        )
    finally:
        ckpt.close()
    if stopped_at is None:  # every process: orbax saves collectively (save_model writes the JSON once)
        export(workdir / "model", graphdef_eval, state, config)
        on_eval(state, int(jax.device_get(state.step)))
        log.info(f"exported the test-time network to {workdir / 'model'}")
    log.close()
    return {"step": int(jax.device_get(state.step)), "stopped_at": stopped_at}
