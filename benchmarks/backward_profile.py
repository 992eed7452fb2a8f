"""Forward vs forward+backward time of every part of LDCNet's train step (issue #10).

    python benchmarks/backward_profile.py [--height 96 --width 192] [--bc 16] [--batch 1]
        [--conv-transpose model|xla|fast_wgrad|fast_wgrad_xla|subpixel] [--conv-impl xla|fast_wgrad]
        [--components all|whole,enhancer,...] [--runs 3] [--trace] [--top 15] [--out r.json]

Examples (2-core CPU; the full-size table of ``benchmarks/README.md`` is these at --height 320 --width 640)::

    # the model as it stands (ConvTranspose through conv_transpose2d_fast_wgrad, XLA kernel gradient)
    python benchmarks/backward_profile.py --height 96 --width 192 --trace
    # before the fix: XLA's own gradient of ops.conv_transpose2d
    python benchmarks/backward_profile.py --height 96 --width 192 --conv-transpose xla
    # plain and IAICD convolutions with the custom weight gradient (LDCNetConfig.conv_impl)
    python benchmarks/backward_profile.py --height 96 --width 192 --conv-impl fast_wgrad

Components: the model is run once (train mode, jitted) recording the real
input of every part (``record``, which mirrors ``LDCNet._forward`` and is
checked against the model's own depth), then each part is timed in isolation
as a pure function of its own parameters, batch statistics and inputs:

- ``enhancer`` (3 SCI+RICD stages on the grey image), ``conv_img`` (ConvBN
  3 -> 2bc, 5x5), ``img_encoder`` (5 ResLayers), ``img_decoder`` (4 DeconvBN
  with the additive skips), ``conv_lidar`` (Conv 1 -> 2bc, 5x5, ReLU),
  ``depth_encoder`` (the 5 ResLayers, each on its recorded input),
  ``fusion.1 .. fusion.8`` (IAICDFusion at levels 1/1 .. 1/8: illumination
  gates, IAICD, conv_rgbd, position attention), ``depth_decoder``, ``head``
  (dec1 + skip, refine BasicBlock, out_conv), ``loss`` (``ldcnet_loss``);
- ``whole``: the real objective, ``ldcnet_loss(model(...))["total"]``:
  forward vs ``jax.value_and_grad`` in the parameters (what the train step
  differentiates; the optimiser update is not included).

"fwd" is the jitted forward (train-mode BN); "fwd+bwd" is the jitted
``jax.vjp`` in the parameters and every differentiable input (the image
and depth inputs are data; the enhanced image, illumination and all features
are not) followed by the pullback of a fixed random cotangent. Each is
compiled, run once, then the two are called alternately ``--runs`` times
(load from other processes falls on both alike); the table shows the minimum
(median in the JSON). GFLOP from ``compiled.cost_analysis()`` (XLA counts a
``lax.scan`` body once, so with ``--conv-impl fast_wgrad`` or
``--conv-transpose fast_wgrad`` the fwd+bwd count is an undercount).

``--trace`` additionally profiles one fwd+bwd of ``whole`` with
``jax.profiler.trace`` and sums the time of every XLA op (thunk) by kind,
reading the compiled HLO: convolution forward / input gradient / weight
gradient (and whether that convolution has window reversal, the form XLA:CPU
runs in its generic loop), dot, reduce and the rest; then the ``--top``
slowest ops. Times there are summed over XLA's threads; control-flow ops
(``while``: the scans of the custom weight gradients) are left out, the ops
inside them counted instead.

``--conv-transpose`` other than ``model`` replaces ``layers.ConvTranspose``'s
operator in this process only (no file is changed): ``xla``
(``ops.conv_transpose2d`` with JAX's own gradient, the code before the fix),
``fast_wgrad`` / ``fast_wgrad_xla`` (``ops.conv_fast.conv_transpose2d_fast_wgrad``
with a blocked-matmul / XLA strided-convolution kernel gradient) or
``subpixel`` (``conv_transpose2d_subpixel``). ``--conv-impl`` is
``LDCNetConfig.conv_impl`` (every plain ``Conv`` layer, the IAICD convolutions,
and the transposed convolutions' kernel gradient).
"""

from __future__ import annotations

import argparse
import collections
import functools
import glob
import gzip
import json
import os
import platform
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from flax import nnx  # noqa: E402

from benchmarks.common import cpu_description, interleaved_medians, write_results  # noqa: E402
from benchmarks.model_forward import make_batch  # noqa: E402
from ldc_jax import ops  # noqa: E402
from ldc_jax.losses import ldcnet_loss  # noqa: E402
from ldc_jax.models import layers  # noqa: E402
from ldc_jax.models.ldcnet import LDCNet, preset  # noqa: E402
from ldc_jax.ops import conv_fast  # noqa: E402

CONV_TRANSPOSE = {
    "xla": ops.conv_transpose2d,
    "fast_wgrad": conv_fast.conv_transpose2d_fast_wgrad,
    "fast_wgrad_xla": functools.partial(conv_fast.conv_transpose2d_fast_wgrad, wgrad="xla"),
    "subpixel": conv_fast.conv_transpose2d_subpixel,
}

COMPONENTS = (
    "enhancer", "conv_img", "img_encoder", "img_decoder", "conv_lidar", "depth_encoder",
    "fusion.1", "fusion.2", "fusion.4", "fusion.8", "depth_decoder", "head", "loss", "whole",
)


def patch_conv_transpose(kind: str) -> None:
    """Make every ``layers.ConvTranspose`` in this process call ``CONV_TRANSPOSE[kind]``
    (``"model"``: leave the layer as it is)."""
    if kind == "model":
        return
    fn = CONV_TRANSPOSE[kind]

    def call(self, x):
        dtype = self.dtype or x.dtype
        return fn(
            x.astype(dtype), self.kernel[...], stride=self.stride, padding=self.padding,
            output_padding=self.output_padding,
        )

    layers.ConvTranspose.__call__ = call


class Group(nnx.Module):
    """Several submodules as one module, so that they split into one state."""

    def __init__(self, **modules):
        for name, module in modules.items():
            setattr(self, name, module)


# --------------------------------------------------------------------------- the model's parts


def record(model: LDCNet, rgb, gray, sparse) -> dict[str, Any]:
    """Every part's input (and the depth), mirroring ``LDCNet._forward`` (first_stride 1)."""
    r: dict[str, Any] = {}
    stage_inputs, stage_illus = model.enhancer(gray.astype(jnp.float32))
    illumination = stage_illus[0]
    enhanced = jnp.clip(rgb / illumination, 0.0, 1.0)
    r.update(gray=gray, illumination=illumination, enhanced=enhanced,
             stage_inputs=list(stage_inputs), stage_illus=list(stage_illus))
    f = model.conv_img(enhanced)
    r["img_c0"] = f
    img_feats = []
    for layer in model.img_encoder:
        f = layer(f)
        img_feats.append(f)
    r["img_feats"] = img_feats
    mixes = []
    f = img_feats[4]
    for up, skip in zip(model.img_decoder, img_feats[3::-1]):
        f = up(f) + skip
        mixes.append(f)
    mixes = mixes[::-1]
    r["mixes"] = mixes
    c0 = jax.nn.relu(model.conv_lidar(sparse))
    r["c0_lidar"] = c0
    d, enc_in, fusion_in, fused = c0, [], [], []
    for k, layer in enumerate(model.depth_encoder):
        enc_in.append(d)
        d = layer(d)
        if k < 4:
            fusion_in.append(d)
            d = model.fusions[k](d, mixes[k], illumination)
            fused.append(d)
    r.update(enc_in=enc_in, fusion_in=fusion_in, fused=fused)
    f = img_feats[4] + d
    r["dec_in"] = f
    for up, skip in zip(model.depth_decoder, fused[::-1]):
        f = up(f) + skip
    r["head_in"] = f
    f = model.dec1(f) + c0
    r["depth"] = model.out_conv(model.refine(f)).astype(jnp.float32)
    return r


def components(model: LDCNet, rec: dict[str, Any], rgb, gray, sparse, gt) -> dict[str, tuple]:
    """name -> (module, fn(module, diff_inputs, data_inputs) -> outputs, diff_inputs,
    data_inputs)."""

    def enc(m, xs, _):
        return [layer(x) for layer, x in zip(m, xs)] if isinstance(xs, list) else _chain(m, xs)

    def _chain(m, x):
        outs = []
        for layer in m:
            x = layer(x)
            outs.append(x)
        return outs

    def dec(m, xs, _):
        f, skips = xs
        for up, skip in zip(m, skips):
            f = up(f) + skip
        return f

    def fusion(m, xs, _):
        d, mix, illu = xs
        return m(d, mix, illu)

    def head(m, xs, _):
        f, c0 = xs
        return m.out_conv(m.refine(m.dec1(f) + c0)).astype(jnp.float32)

    def loss(m, xs, data):
        depth, inputs, illus = xs
        out = {"depth": depth, "stage_inputs": inputs, "stage_illuminations": illus}
        return ldcnet_loss(out, data)["total"]

    def whole(m, xs, data):
        rgb_, gray_, sparse_, gt_ = data
        return ldcnet_loss(m(rgb_, gray_, sparse_), gt_)["total"]

    parts = {
        "enhancer": (model.enhancer, lambda m, xs, g: m(g), (), gray.astype(jnp.float32)),
        "conv_img": (model.conv_img, lambda m, x, _: m(x), rec["enhanced"], ()),
        "img_encoder": (model.img_encoder, enc, rec["img_c0"], ()),
        "img_decoder": (model.img_decoder, dec, (rec["img_feats"][4], rec["img_feats"][3::-1]), ()),
        "conv_lidar": (model.conv_lidar, lambda m, xs, s: jax.nn.relu(m(s)), (), sparse),
        "depth_encoder": (model.depth_encoder, enc, rec["enc_in"], ()),
        "depth_decoder": (model.depth_decoder, dec, (rec["dec_in"], rec["fused"][::-1]), ()),
        "head": (Group(dec1=model.dec1, refine=model.refine, out_conv=model.out_conv), head,
                 (rec["head_in"], rec["c0_lidar"]), ()),
        "loss": (Group(), loss, (rec["depth"], rec["stage_inputs"], rec["stage_illus"]), gt),
        "whole": (model, whole, (), (rgb, gray, sparse, gt)),
    }
    for k, lvl in enumerate((1, 2, 4, 8)):
        parts[f"fusion.{lvl}"] = (
            model.fusions[k], fusion,
            (rec["fusion_in"][k], rec["mixes"][k], rec["illumination"]), (),
        )
    return parts


# --------------------------------------------------------------------------- timing


def _flops(compiled) -> float | None:
    try:
        cost = compiled.cost_analysis()
        cost = cost[0] if isinstance(cost, (list, tuple)) else cost
        return float(cost.get("flops", 0.0)) or None
    except Exception:  # noqa: BLE001 - not every backend reports costs
        return None


def build_pair(module, fn, diff, data, *, whole: bool, seed: int = 0):
    """(fwd, fwd_args, fwd+bwd, fb_args) jitted functions of one part."""
    graphdef, params, stats = nnx.split(module, nnx.Param, nnx.BatchStat)

    def apply(params, stats, diff, data):
        m = nnx.merge(graphdef, params, jax.tree.map(jnp.asarray, stats))
        return fn(m, diff, data)

    fwd = jax.jit(apply)
    out_shape = jax.eval_shape(apply, params, stats, diff, data)
    if whole:
        def fb(params, stats, diff, data, ct):
            return jax.value_and_grad(lambda p: apply(p, stats, diff, data))(params)
        ct = ()
    else:
        rng = np.random.default_rng(seed)
        ct = jax.tree.map(
            lambda s: (jnp.asarray(rng.standard_normal(s.shape), s.dtype) if s.shape
                       else jnp.ones((), s.dtype)),
            out_shape,
        )

        def fb(params, stats, diff, data, ct):
            out, pullback = jax.vjp(lambda p, x: apply(p, stats, x, data), params, diff)
            return out, pullback(ct)
    return fwd, (params, stats, diff, data), jax.jit(fb), (params, stats, diff, data, ct)


def time_pair(fwd, fargs, fb, bargs, runs: int) -> dict:
    res = {}
    compiled = {}
    for name, f, a in (("fwd", fwd, fargs), ("fwd_bwd", fb, bargs)):
        t0 = time.perf_counter()
        c = f.lower(*a).compile()
        res[f"{name}_compile_s"] = time.perf_counter() - t0
        compiled[name] = (c, a)
        res[f"{name}_gflop"] = (_flops(c) or 0.0) / 1e9
    timed = interleaved_medians(
        {name: (lambda c=c, a=a: jax.block_until_ready(c(*a))) for name, (c, a) in compiled.items()}, runs
    )
    for name, t in timed.items():
        res[f"{name}_ms"] = t["min_ms"]
        res[f"{name}_median_ms"] = t["median_ms"]
    res["ratio"] = res["fwd_bwd_ms"] / res["fwd_ms"]
    res["_compiled_fb"] = compiled["fwd_bwd"]
    return res


# --------------------------------------------------------------------------- op-level trace


def _hlo_index(text: str):
    comps: dict[str, list[str]] = {}
    cur = None
    for line in text.splitlines():
        m = re.match(r"^(?:ENTRY )?%?([\w.\-]+) .*\{\s*$", line)
        if m:
            cur = m.group(1)
            comps[cur] = []
            continue
        if cur:
            comps[cur].append(line)
    instrs = {}
    for line in text.splitlines():
        m = re.match(r"\s*(?:ROOT )?%?([\w.\-]+) = (.*)", line)
        if m:
            instrs.setdefault(m.group(1), m.group(2))
    return comps, instrs


def op_kind(instr: str, comps: dict[str, list[str]]) -> str:
    """Classify one HLO instruction (or the fusion it calls) for the trace summary."""
    body = instr
    m = re.search(r"calls=%?([\w.\-]+)", instr)
    if m and m.group(1) in comps:
        body = "\n".join(comps[m.group(1)])
    conv = re.search(r"[a-z]+\d*\[([\d,]*)\]\S* convolution\((.*)", body)
    if conv:
        shape = [int(v) for v in conv.group(1).split(",") if v]
        rest = conv.group(2)
        rev = " (window reversal: XLA generic loop)" if "rhs_reversal" in rest else ""
        win = re.search(r"window=\{size=([\dx]+)", rest)
        window = [int(v) for v in win.group(1).split("x")] if win else [1]
        labels = re.search(r"dim_labels=\S+->(\w+)", rest)
        if labels and len(shape) == len(labels.group(1)):
            spatial = [shape[i] for i, c in enumerate(labels.group(1)) if c.isdigit()]
            # A weight gradient's output is a kernel (small) and its window an activation;
            # XLA's rewrite of a transposed convolution's one has window dilation too.
            big_window = max(window) > 7 or ("rhs_dilate" in rest and max(window) >= max(spatial))
            if spatial and max(spatial) <= 7 and big_window:
                return "conv weight gradient" + rev
        bwd = "transpose(jvp" in instr or "transpose(jvp" in body
        return ("conv input gradient" if bwd else "conv forward") + rev
    if re.search(r"\bdot\(", body):
        return "dot"
    if re.search(r"\breduce(-window)?\(", body):
        return "reduce"
    if re.search(r"\b(gather|scatter|dynamic-slice|dynamic-update-slice)\(", body):
        return "gather/scatter/dynamic-slice"
    return "elementwise/copy/other"


def trace_ops(compiled, args, top: int) -> dict:
    """Profile one call; sum op (thunk) times by kind; the ``top`` slowest ops."""
    comps, instrs = _hlo_index(compiled.as_text())
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
            jax.block_until_ready(compiled(*args))
        files = glob.glob(os.path.join(d, "**", "perfetto_trace.json.gz"), recursive=True)
        if not files:
            return {"error": "no perfetto trace written"}
        data = json.load(gzip.open(files[0]))
    events = data["traceEvents"] if isinstance(data, dict) else data
    dur: dict[str, float] = collections.defaultdict(float)
    for e in events:
        if "dur" in e and e.get("name") in instrs:
            dur[e["name"]] += e["dur"] / 1e3
    kinds: dict[str, list] = collections.defaultdict(lambda: [0.0, 0])
    for name in [n for n in dur if re.search(r"\b(while|conditional|call)\(", instrs[n])]:
        del dur[name]  # control flow: its time is that of the ops inside, counted themselves
    for name, ms in dur.items():
        k = op_kind(instrs[name], comps)
        kinds[k][0] += ms
        kinds[k][1] += 1
    total = sum(dur.values())
    slow = sorted(dur.items(), key=lambda kv: -kv[1])[:top]
    return {
        "total_op_ms": total,
        "by_kind": {k: {"ms": v[0], "ops": v[1], "share": v[0] / total if total else 0.0}
                    for k, v in sorted(kinds.items(), key=lambda kv: -kv[1][0])},
        "top": [{"op": n, "ms": ms, "kind": op_kind(instrs[n], comps), "hlo": instrs[n][:300]}
                for n, ms in slow],
    }


# --------------------------------------------------------------------------- main


def run(args) -> dict:
    patch_conv_transpose(args.conv_transpose)
    cfg = preset("official", bc=args.bc, conv_impl=args.conv_impl)
    model = LDCNet(cfg, rngs=nnx.Rngs(args.seed))
    model.train()
    rgb, gray, sparse, gt = make_batch(args.batch, args.height, args.width, args.seed)

    graphdef, state = nnx.split(model)
    rec = jax.jit(lambda s, *a: record(nnx.merge(graphdef, s), *a))(state, rgb, gray, sparse)
    out = jax.jit(lambda s, *a: nnx.merge(graphdef, s)(*a)["depth"])(state, rgb, gray, sparse)
    err = float(jnp.max(jnp.abs(out - rec["depth"])))
    if not err <= 1e-3 * (1.0 + float(jnp.max(jnp.abs(out)))):
        raise RuntimeError(f"record() no longer mirrors LDCNet._forward (max |diff| {err})")

    parts = components(model, rec, rgb, gray, sparse, gt)
    names = COMPONENTS if args.components == "all" else tuple(args.components.split(","))
    unknown = sorted(set(names) - set(parts))
    if unknown:
        raise ValueError(f"unknown components {unknown}; known: {list(parts)}")
    results: dict[str, Any] = {
        "setting": {"height": args.height, "width": args.width, "batch": args.batch, "bc": args.bc,
                    "conv_transpose": args.conv_transpose, "conv_impl": args.conv_impl,
                    "runs": args.runs, "dtype": "float32"},
        "env": {"host": platform.node(), "cpu_count": os.cpu_count(), **cpu_description(), "jax": jax.__version__,
                "backend": jax.default_backend(), "loadavg_start": os.getloadavg(),
                "XLA_FLAGS": os.environ.get("XLA_FLAGS")},
        "rows": {},
    }
    whole_fb = None
    for name in names:
        module, fn, diff, data = parts[name]
        fwd, fa, fb, ba = build_pair(module, fn, diff, data, whole=name == "whole")
        r = time_pair(fwd, fa, fb, ba, args.runs)
        compiled_fb = r.pop("_compiled_fb")
        if name == "whole":
            whole_fb = compiled_fb
        r["loadavg"] = os.getloadavg()[0]
        results["rows"][name] = r
        print(f"  {name:14s} fwd {r['fwd_ms']:9.1f} ms   fwd+bwd {r['fwd_bwd_ms']:9.1f} ms   "
              f"x{r['ratio']:5.1f}   (load {r['loadavg']:.1f})", flush=True)
    if args.trace:
        if whole_fb is None:
            module, fn, diff, data = parts["whole"]
            _, _, fb, ba = build_pair(module, fn, diff, data, whole=True)
            whole_fb = (fb.lower(*ba).compile(), ba)
            jax.block_until_ready(whole_fb[0](*ba))
        try:
            results["trace"] = trace_ops(*whole_fb, args.top)
        except Exception as e:  # noqa: BLE001 - profiling is optional
            results["trace"] = {"error": repr(e)}
    results["env"]["loadavg_end"] = os.getloadavg()
    return results


def markdown(results: dict) -> str:
    s = results["setting"]
    lines = [
        f"LDCNet official bc={s['bc']} {s['batch']}x{s['height']}x{s['width']} float32, "
        f"conv_transpose={s['conv_transpose']} conv_impl={s['conv_impl']}, "
        f"{results['env']['backend']} ({results['env']['cpu_count']} cores), load "
        f"{results['env']['loadavg_start'][0]:.1f} -> {results['env']['loadavg_end'][0]:.1f}; "
        f"min of {s['runs']} runs",
        "",
        "| component | fwd (ms) | fwd+bwd (ms) | ratio | bwd only (ms) | fwd GFLOP "
        "| fwd+bwd GFLOP |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    rows = results["rows"]
    parts_sum = {"fwd_ms": 0.0, "fwd_bwd_ms": 0.0}
    for name, r in rows.items():
        if name != "whole":
            parts_sum["fwd_ms"] += r["fwd_ms"]
            parts_sum["fwd_bwd_ms"] += r["fwd_bwd_ms"]
        lines.append(
            f"| {name} | {r['fwd_ms']:.1f} | {r['fwd_bwd_ms']:.1f} | {r['ratio']:.1f} | "
            f"{r['fwd_bwd_ms'] - r['fwd_ms']:.1f} | {r['fwd_gflop']:.2f} | "
            f"{r['fwd_bwd_gflop']:.2f} |"
        )
    if len(rows) > 1:
        f, b = parts_sum["fwd_ms"], parts_sum["fwd_bwd_ms"]
        ratio = b / f if f else 0.0
        lines.append(f"| (sum of parts) | {f:.1f} | {b:.1f} | {ratio:.1f} | {b - f:.1f} | | |")
    tr = results.get("trace")
    if tr and "error" not in tr:
        head = (f"Op time in one fwd+bwd of `whole` (summed over threads): "
                f"{tr['total_op_ms']:.0f} ms")
        lines += ["", head, "",
                  "| op kind | ms | share | ops |", "|---|---:|---:|---:|"]
        for k, v in tr["by_kind"].items():
            lines.append(f"| {k} | {v['ms']:.1f} | {100 * v['share']:.1f}% | {v['ops']} |")
        lines += ["", "| slowest ops | ms | kind |", "|---|---:|---|"]
        for t in tr["top"]:
            lines.append(f"| `{t['op']}` | {t['ms']:.1f} | {t['kind']} |")
    elif tr:
        lines += ["", f"trace: {tr['error']}"]
    return "\n".join(lines)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--height", type=int, default=96)
    p.add_argument("--width", type=int, default=192)
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--bc", type=int, default=16)
    p.add_argument("--conv-transpose", default="model", choices=["model", *sorted(CONV_TRANSPOSE)])
    p.add_argument("--conv-impl", default="xla", choices=["xla", "fast_wgrad", "auto"])
    p.add_argument("--components", default="all",
                   help=f"comma-separated subset of {','.join(COMPONENTS)}")
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--trace", action="store_true",
                   help="op-level profile of one fwd+bwd of the whole objective")
    p.add_argument("--top", type=int, default=12, help="slowest ops listed with --trace")
    p.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = p.parse_args(argv)
    if args.height % 16 or args.width % 16:
        p.error("height and width must be multiples of 16")
    results = run(args)
    print(markdown(results))
    write_results(args.out, results)


if __name__ == "__main__":
    main()
