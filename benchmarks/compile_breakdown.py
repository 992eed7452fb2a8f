"""Where a cold compile of the train step goes: XLA:CPU's phases, and the kernels by part of the step.

    python benchmarks/compile_breakdown.py [--config configs/demo.py] [--set KEY=VALUE ...]
        [--keep-dump DIR] [--out benchmarks/results/compile_breakdown.json]

A fresh child process builds the config's train step (as ``train.py`` does), lowers it
and compiles it with the persistent compilation cache off and XLA's compiler log on
(``TF_CPP_VMODULE=cpu_compiler=2``); the times come from it. A second child does the same
with XLA's dump written to a temporary folder (``--xla_dump_to``, this step's module only),
for the kernels. Reported:

- the step's size: StableHLO ops, and the kernels XLA:CPU emitted;
- seconds in the child: tracing and lowering; the HLO passes (the log's own figure); the
  backend after them (its "using JIT" figure), split by the log's timestamps into the kernels'
  LLVM IR emission (up to the host module's "Compile LLVM module" line) and the rest (LLVM
  optimisation and machine code of every kernel, linking); ``compile``, the whole
  ``lowered.compile()`` call as the child timed it;
- each kernel's optimised LLVM IR (``*.ir-with-opt.ll``) summed by the part of the step its
  fusion comes from, read from the fusion's ``op_name``: the forward (``jvp(``), the backward
  (``transpose(jvp(``), the optimiser (reads the optimiser state), and the rest by the op's
  name (``sqrt``: the global gradient norm; ``is_finite`` / ``reduce_and``: the finiteness gate).

The log lines and dump names are XLA's, not an API: a part that cannot be found is reported
as missing, not guessed.
"""

from __future__ import annotations

import argparse
import collections
import datetime
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import cpu_description, cpu_words, git_head, write_results  # noqa: E402

_CHILD = """
import json, time
t0 = time.perf_counter()
import jax
jax.config.update("jax_enable_compilation_cache", False)
from benchmarks.train_step import load_config, set_value
from ldc_jax import sharding
from ldc_jax.data.pipeline import TrainAugment, train_dataset
from ldc_jax.train.run import build, initial_state
config = load_config({config!r})
for item in {overrides!r}:
    set_value(config, item)
run = build(config)
state = initial_state(config, run)
data = train_dataset(run.train_source, batch_size=config.train.batch_size,
                     augment=TrainAugment(config.data.crop_height, config.data.crop_width), seed=0)
batch = sharding.global_batch(run.mesh, data[0])
t1 = time.perf_counter()
lowered = run.step.lower(state, batch, jax.random.key(0))
t2 = time.perf_counter()
text = lowered.as_text()
ops = sum(1 for line in text.splitlines() if "= stablehlo." in line or "= func.call" in line)
lowered.compile()
t3 = time.perf_counter()
print(json.dumps({{"setup_s": t1 - t0, "trace_and_lower_s": t2 - t1, "compile_s": t3 - t2, "stablehlo_ops": ops}}))
"""

_STAMP = re.compile(r"^[IWE](\d{4}) (\d\d):(\d\d):(\d\d\.\d+)")
_TOOK = re.compile(r"time: [^(]*\((\d+) us\)")


def _seconds(line: str) -> float | None:
    m = _STAMP.match(line)
    if not m:
        return None
    return int(m.group(2)) * 3600 + int(m.group(3)) * 60 + float(m.group(4))


def compile_phases(log: str, module: str = "jit_train_step") -> dict[str, float]:
    """The HLO passes, IR emission and the rest of ``module``'s compile, in seconds, from XLA:CPU's
    log (``cpu_compiler`` at verbosity 2); the phases whose lines are missing are left out."""
    marks: dict[str, float] = {}
    out: dict[str, float] = {}
    for line in log.splitlines():
        t = _seconds(line)
        if t is None:
            continue
        took = _TOOK.search(line)
        if f"Running HLO passes on [{module}]" in line and took:
            marks["hlo_done"] = t
            out["hlo_passes_s"] = int(took.group(1)) / 1e6
        elif "Compile LLVM module with" in line and "hlo_done" in marks and "emitted" not in marks:
            marks["emitted"] = t
        elif f"Compiling [{module}] for CPU using JIT" in line and took:
            marks["done"] = t
            out["backend_s"] = int(took.group(1)) / 1e6
    for name, a, b in (("kernel_ir_emission_s", "hlo_done", "emitted"), ("llvm_codegen_and_link_s", "emitted", "done")):
        if a in marks and b in marks:
            out[name] = (marks[b] - marks[a]) % 86400
    return out


def _part(definition: str) -> str:
    op = re.search(r'op_name="([^"]*)"', definition)
    name = op.group(1) if op else ""
    if "opt_state" in definition:
        return "optimiser"
    if "transpose(jvp" in name:
        return "backward"
    if "jvp(" in name:
        return "forward"
    return name.rsplit("/", 1)[-1] or "unnamed"


def kernel_breakdown(dump: Path, module: str = "jit_train_step") -> dict[str, Any]:
    """Optimised LLVM IR bytes and kernel counts by part of the step, from an XLA dump folder."""
    after = sorted(dump.glob(f"module_*.{module}.cpu_after_optimizations.txt"))
    if not after:
        return {}
    text = after[0].read_text()
    entry = text[text.index("ENTRY"):] if "ENTRY" in text else text
    defs = {}
    for line in entry.splitlines():
        m = re.match(r"\s*(?:ROOT )?%(\S+) = ", line)
        if m:
            defs[m.group(1)] = line
    size: collections.Counter[str] = collections.Counter()
    count: collections.Counter[str] = collections.Counter()
    prefix = after[0].name.split(".cpu_after")[0] + "."
    for ll in dump.glob(f"{prefix}*ir-with-opt.ll"):
        kernel = ll.name[len(prefix):-len(".ir-with-opt.ll")]
        kernel = kernel.removeprefix("__compute_module_").removesuffix("_kernel_module")
        part = _part(defs[kernel]) if kernel in defs else "not in the entry computation"
        size[part] += ll.stat().st_size
        count[part] += 1
    total = sum(size.values())
    return {"kernels": sum(count.values()), "ir_bytes": total,
            "parts": [{"part": p, "kernels": count[p], "ir_bytes": b, "share": b / total if total else 0.0}
                      for p, b in size.most_common()]}


def _child(config: str, overrides: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-c", _CHILD.format(config=config, overrides=overrides)],
                          cwd=ROOT, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"the compile child exited {proc.returncode}: {proc.stderr[-2000:]}")
    return proc


def measure(config: str, overrides: list[str], dump: Path) -> dict[str, Any]:
    """Two children: one timed with the compiler's log only, one writing the dump (which slows it)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "TF_CPP_MIN_LOG_LEVEL": "0", "TF_CPP_VMODULE": "cpu_compiler=2"}
    timed = _child(config, overrides, env)
    result = json.loads(timed.stdout.strip().splitlines()[-1])
    result.update(compile_phases(timed.stderr))
    flags = [os.environ.get("XLA_FLAGS", ""), f"--xla_dump_to={dump}", "--xla_dump_hlo_module_re=jit_train_step",
             "--xla_dump_hlo_as_text"]
    _child(config, overrides, {**env, "XLA_FLAGS": " ".join(filter(None, flags))})
    result.update(kernel_breakdown(dump))
    return result


def markdown(r: dict[str, Any]) -> str:
    lines = [f"Compile of `{r['config']}` {' '.join(r['overrides'])}, {cpu_words(r['env'])}", "",
             f"StableHLO ops: {r.get('stablehlo_ops', '-')}; kernels: {r.get('kernels', '-')}; "
             f"optimised LLVM IR: {r.get('ir_bytes', 0) / 1e6:.1f} MB", "",
             "| phase | s |", "|---|---:|"]
    for key in ("trace_and_lower_s", "hlo_passes_s", "kernel_ir_emission_s", "llvm_codegen_and_link_s",
                "backend_s", "compile_s"):
        lines.append(f"| {key.removesuffix('_s').replace('_', ' ')} | "
                     + (f"{r[key]:.1f}" if key in r else "missing") + " |")
    lines += ["", "| part of the step | kernels | LLVM IR, MB | share |", "|---|---:|---:|---:|"]
    for p in r.get("parts", []):
        lines.append(f"| {p['part']} | {p['kernels']} | {p['ir_bytes'] / 1e6:.2f} | {100 * p['share']:.1f} % |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default="configs/demo.py")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--keep-dump", type=Path, default=None, help="write XLA's dump here and keep it")
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="compile_dump_") as tmp:
        dump = a.keep_dump or Path(tmp)
        result = measure(a.config, a.overrides, dump)
    result.update(config=a.config, overrides=a.overrides, commit=git_head(ROOT),
                  date=datetime.date.today().isoformat(), env={**cpu_description(), "cpu_count": os.cpu_count()},
                  loadavg=list(os.getloadavg()))
    print(markdown(result))
    write_results(a.out, result)


if __name__ == "__main__":
    main()
