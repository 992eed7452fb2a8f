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
for the train step (``benchmarks/README.md``, "Recomputation that XLA:CPU keeps"). XLA rejects
unknown names and bad values when the function compiles.
"""

from __future__ import annotations

import re

OptionValue = bool | int | str

_NAME = re.compile(r"xla_[a-z0-9_]+")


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


def _value(text: str) -> OptionValue:
    lowered = text.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    if re.fullmatch(r"-?\d+", text):
        return int(text)
    return text


__all__ = ["parse_compiler_options"]
