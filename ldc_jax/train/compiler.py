"""XLA compiler options for one jitted function, from a config string.

``train.compiler_options`` is a comma-separated list of XLA debug options,
``"name=value,name=value"``, that ``train_lib`` passes to ``jax.jit(...,
compiler_options=...)`` for the train step only, so they apply to that one
program and need no process-wide ``XLA_FLAGS``. Example, XLA:CPU's
memory-minimising instruction scheduler (``benchmarks/train_step.py`` measures
what it does)::

    --config.train.compiler_options=xla_cpu_scheduler_type=CPU_SCHEDULER_TYPE_MEMORY_OPTIMIZED

Values ``true`` / ``false`` become booleans and integers become ints; anything
else stays a string. An empty value clears a list-valued option: for example
``xla_cpu_experimental_ynn_fusion_type=`` turns XLA:CPU's YNNPACK fusions off
for the train step (``benchmarks/README.md``, "Compile and CPU options"). XLA rejects
unknown names and bad values when the function compiles.

The entry ``auto`` (the default) stands for the options measured best on the
backend the step compiles for, ``BACKEND_DEFAULTS``; entries after it add to
them or override them (``auto,xla_cpu_scheduler_type=...``). A list without
``auto`` gives XLA only what it names, and ``""`` gives it nothing. ``jax.jit``
takes compiler options only at the top level: to trace ``build``'s step inside
another transformation (``jax.make_jaxpr``, an outer ``jax.jit``), set ``""``.
"""

from __future__ import annotations

import re

OptionValue = bool | int | str

_NAME = re.compile(r"xla_[a-z0-9_]+")

# What ``auto`` stands for, per ``jax.default_backend()``. On XLA:CPU the YNNPACK fusions take
# their inputs materialised: off, the step holds fewer temporaries, loads from the step cache
# sooner and runs its first call sooner; its step time moved less than the drift between runs (benchmarks/README.md,
# "Compile and CPU options").
BACKEND_DEFAULTS: dict[str, str] = {"cpu": "xla_cpu_experimental_ynn_fusion_type="}


def parse_compiler_options(text: str) -> dict[str, OptionValue]:
    """``"xla_a=1,xla_b=true,xla_c="`` -> ``{"xla_a": 1, "xla_b": True, "xla_c": ""}``; ``""`` -> ``{}``.

    Raises:
      ValueError: an entry without ``=``, a name that is not ``xla_...``, or a
        name given twice; the message quotes the entry.
    """
    options: dict[str, OptionValue] = {}
    for entry in (e.strip() for e in text.split(",")):
        if not entry:
            continue
        name, sep, value = (part.strip() for part in entry.partition("="))
        if not sep:
            raise ValueError(f"compiler option {entry!r} is not name=value")
        if not _NAME.fullmatch(name):
            raise ValueError(f"compiler option {entry!r}: {name!r} is not an XLA option name (xla_...)")
        if name in options:
            raise ValueError(f"compiler option {name!r} is given twice in {text!r}")
        options[name] = _value(value)
    return options


def resolve_compiler_options(text: str, backend: str) -> dict[str, OptionValue]:
    """``text`` as ``parse_compiler_options`` reads it, with an ``auto`` entry standing for
    ``BACKEND_DEFAULTS[backend]`` (nothing on a backend without defaults). Entries after
    ``auto`` override its options; ``auto`` given twice is an error, as a name given twice is."""
    entries = [e.strip() for e in text.split(",")]
    if entries.count("auto") > 1:
        raise ValueError(f"compiler option 'auto' is given twice in {text!r}")
    if "auto" not in entries:
        return parse_compiler_options(text)
    at = entries.index("auto")
    before = parse_compiler_options(",".join(entries[:at]))
    after = parse_compiler_options(",".join(entries[at + 1:]))
    if twice := before.keys() & after.keys():
        raise ValueError(f"compiler option {sorted(twice)[0]!r} is given twice in {text!r}")
    return {**before, **parse_compiler_options(BACKEND_DEFAULTS.get(backend, "")), **after}


def _value(text: str) -> OptionValue:
    lowered = text.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    if re.fullmatch(r"-?\d+", text):
        return int(text)
    return text


__all__ = ["BACKEND_DEFAULTS", "parse_compiler_options", "resolve_compiler_options"]
