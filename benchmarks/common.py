"""Shared by the benchmark scripts (no JAX here, so a PyTorch child can use it too): timing a
call or several interleaved, the process's peak RSS, relative differences, writing a run's
results as JSON."""

from __future__ import annotations

import contextlib
import json
import platform
import resource
import statistics
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

GIB = 2.0**30

# Widest first: the first of these that /proc/cpuinfo lists names the machine's vector ISA.
_VECTOR_ISAS = ("avx512f", "avx2", "avx", "sse4_2", "sve", "asimd")


def cpu_description(cpuinfo: str | None = None) -> dict[str, str | None]:
    """``{"cpu_model": ..., "cpu_vector_isa": ...}`` from Linux's ``/proc/cpuinfo``
    (``cpuinfo``: its text, for tests), None where it does not say.

    Recorded with the benchmarks because this project's 2-core VM has not always been the
    same CPU: on one day an AVX2 AMD EPYC had a third to a half of the float32 matmul ceiling
    measured on earlier days, so timings from different days compare only where these agree."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            cpuinfo = ""
    fields: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        key, sep, value = line.partition(":")
        if sep:
            fields.setdefault(key.strip(), value.strip())
    model = fields.get("model name") or platform.processor() or None
    flags = set((fields.get("flags") or fields.get("Features") or "").split())
    isa = next((name for name in _VECTOR_ISAS if name in flags), None)
    return {"cpu_model": model, "cpu_vector_isa": isa}


def cpu_words(record: dict[str, Any]) -> str:
    """``"AMD EPYC, avx2, 2 CPUs"`` from a results record holding ``cpu_description()``'s keys
    and ``cpu_count``; records written before the CPU was recorded say ``"CPU model not recorded"``."""
    model, isa = record.get("cpu_model"), record.get("cpu_vector_isa")
    described = ", ".join(str(v) for v in (model, isa) if v) or "CPU model not recorded"
    return f"{described}, {record['cpu_count']} CPUs" if record.get("cpu_count") else described


def peak_rss_gib() -> float:
    """This process's peak resident set size so far, GiB (Linux ``ru_maxrss`` is KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / GIB


def time_calls(call: Callable[[], None], runs: int) -> dict[str, float]:
    """Time one warm-up call and ``runs`` timed calls of ``call`` (which must block until its
    results are ready). ``cpu_cores_used``: process CPU time over wall time of the timed
    calls; below the core count means the step did not keep the cores busy or, on a
    shared machine, did not get them."""
    t0 = time.perf_counter()
    call()
    first = time.perf_counter() - t0
    times = []
    cpu0, wall0 = time.process_time(), time.perf_counter()
    for _ in range(runs):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    return {
        "first_call_s": first,
        "median_ms": 1e3 * statistics.median(times),
        "min_ms": 1e3 * min(times),
        "max_ms": 1e3 * max(times),
        "runs": len(times),
        "cpu_cores_used": cpu / wall,
    }


def write_results(out: Path | None, results: Any) -> None:
    """Write ``results`` to ``out`` as indented JSON (non-JSON values as ``str``) and say so;
    nothing when ``out`` is None."""
    if out is None:
        return
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2, default=str) + "\n")
    print(f"wrote {out}")


def interleaved_medians(calls: dict[str, Callable[[], None]], runs: int) -> dict[str, dict[str, float]]:
    """Time each of ``calls`` (each blocking until its result is ready) once as a warm-up, then
    all of them in turn ``runs`` times, so that load from other processes falls on each alike.
    Returns ``{name: {"first_s", "median_ms", "min_ms"}}``."""
    first = {}
    for name, call in calls.items():
        t0 = time.perf_counter()
        call()
        first[name] = time.perf_counter() - t0
    times: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(runs):
        for name, call in calls.items():
            t0 = time.perf_counter()
            call()
            times[name].append(1e3 * (time.perf_counter() - t0))
    return {
        name: {"first_s": first[name], "median_ms": statistics.median(t), "min_ms": min(t)}
        for name, t in times.items()
    }


@contextlib.contextmanager
def released_checkout(path: str | Path, *, marker: str, required: Sequence[str], what: str,
                      url: str) -> Iterator[Path]:
    """The folder holding a released code's files: ``path`` itself when it has ``marker``,
    else ``HEAD`` of the bare git directory ``path`` extracted to a temporary folder (removed
    on exit). ``FileNotFoundError`` naming ``path`` when it is neither, or lacks ``required``."""
    path = Path(path).expanduser().resolve()
    if (path / marker).is_file():
        stack: contextlib.AbstractContextManager = contextlib.nullcontext(None)
    elif (path / "HEAD").is_file() and (path / "objects").is_dir():
        stack = tempfile.TemporaryDirectory(prefix="released_")
    else:
        raise FileNotFoundError(
            f"{path}: not the released {what} code (no {marker}) and not a bare git directory "
            f"(no HEAD and objects/); clone {url} and pass that folder"
        )
    with stack as tmp:
        tree = path
        if tmp is not None:
            tree = Path(tmp)
            archive = subprocess.run(["git", "--git-dir", str(path), "archive", "HEAD"], capture_output=True, check=False)
            if archive.returncode != 0:
                raise RuntimeError(f"{path}: git archive HEAD failed: {archive.stderr.decode(errors='replace').strip()}")
            subprocess.run(["tar", "-x", "-C", str(tree)], input=archive.stdout, check=True)
        missing = [name for name in required if not (tree / name).is_file()]
        if missing:
            raise FileNotFoundError(f"{path}: the released code lacks {', '.join(missing)}")
        yield tree


def git_head(path: str | Path) -> str | None:
    """The commit of ``HEAD`` in a checkout or a bare git directory, or None when git cannot say."""
    rev = subprocess.run(["git", "-C", str(path), "rev-parse", "HEAD"], capture_output=True, text=True, check=False)
    return (rev.stdout.strip() or None) if rev.returncode == 0 else None


def max_rel_diff(a: Any, ref: Any) -> float:
    """``max |a - ref| / max |ref|`` in float64 (arrays of any library that NumPy can read)."""
    a, ref = np.asarray(a, np.float64), np.asarray(ref, np.float64)
    return float(np.max(np.abs(a - ref)) / max(float(np.max(np.abs(ref))), 1e-30))


def norm_rel_err(got: Any, ref: Any) -> float:
    """``||got - ref|| / ||ref||`` in float64, over all arrays of two equal-length lists
    (or two arrays) taken together as one vector."""
    got = got if isinstance(got, (list, tuple)) else [got]
    ref = ref if isinstance(ref, (list, tuple)) else [ref]
    if len(got) != len(ref):
        raise ValueError(f"{len(got)} arrays against {len(ref)}")
    diff = sum(float(np.sum((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2)) for a, b in zip(got, ref))
    norm = sum(float(np.sum(np.asarray(b, np.float64) ** 2)) for b in ref)
    return float(np.sqrt(diff / max(norm, 1e-300)))
