"""Per-module parameter table of LDCNet, built abstractly (no real initialisation).

Usage::

    python -m ldc_jax.models.summary [--preset official] [--bc 16] [--set key=value ...]

prints the top-level modules and one level below them with their parameter
counts and shares of the total. ``param_table(model)`` returns the rows.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator, Sequence
from typing import Any

import jax
from absl import flags
from flax import nnx

from ldc_jax.cli import exit_with, parse_command
from ldc_jax.models.functional import abstract_model
from ldc_jax.models.ldcnet import PRESETS, count_params, preset

TOTAL = "total"


def _n_params(node: Any) -> int:
    if isinstance(node, nnx.Variable):
        return int(node.get_value().size) if isinstance(node, nnx.Param) else 0
    return sum(int(x.size) for x in jax.tree.leaves(nnx.state(node, nnx.Param)))


def _children(node: Any) -> Iterator[tuple[str, Any]]:
    """Direct sub-modules and variables (``nnx.iter_children`` order: by name / index)."""
    for key, child in nnx.iter_children(node):
        yield str(key), child


def param_table(model: nnx.Module) -> list[tuple[str, int]]:
    """Rows ``(name, parameters)``: every top-level child, then its sub-modules
    (``"parent.child"``), and a last row ``("total", count_params(model))``.

    Parameters held directly by a top-level module (a conv's kernel) are not
    listed on their own. A module shared by two parents is counted in both
    rows, once in the total.
    """
    rows: list[tuple[str, int]] = []
    for name, child in _children(model):
        n = _n_params(child)
        if isinstance(child, nnx.Variable):
            if n:
                rows.append((name, n))
            continue
        rows.append((name, n))
        for sub_name, sub in _children(child):
            if isinstance(sub, nnx.Module):
                rows.append((f"{name}.{sub_name}", _n_params(sub)))
    rows.append((TOTAL, count_params(model)))
    return rows


def format_table(rows: Sequence[tuple[str, int]]) -> str:
    """A markdown table of ``param_table`` rows with percentages of the total."""
    total = dict(rows).get(TOTAL) or sum(n for name, n in rows if "." not in name)
    width = max(len(r[0]) + 2 for r in rows)
    lines = [f"| {'module':<{width}} | {'params':>12} | {'share':>7} |", f"|{'-' * (width + 2)}|{'-' * 13}:|{'-' * 8}:|"]
    for name, n in rows:
        label = f"  {name}" if "." in name else name
        if name == TOTAL:
            label = f"**{name}**"
        share = 100.0 * n / total if total else 0.0
        lines.append(f"| {label:<{width}} | {n:>12,} | {share:>6.2f}% |")
    return "\n".join(lines)


def _parse_value(text: str) -> Any:
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


PROG = "python -m ldc_jax.models.summary"


def main(argv: Sequence[str] | None = None) -> None:
    fv = flags.FlagValues()
    flags.DEFINE_enum("preset", "official", sorted(PRESETS), "LDCNet preset", flag_values=fv)
    flags.DEFINE_integer("bc", 16, "base channel count", flag_values=fv)
    flags.DEFINE_multi_string("set", [], "KEY=VALUE: any other config field (repeatable)", flag_values=fv)
    args = parse_command(PROG, __doc__.splitlines()[0], fv, argv)
    overrides = {"bc": args.bc}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            exit_with(PROG, f"--set expects KEY=VALUE, got {item!r}")
        overrides[key] = _parse_value(value)
    config = preset(args.preset, **overrides)
    rows = param_table(abstract_model(config))
    print(f"LDCNet preset={args.preset} {config}")
    print(format_table(rows))


if __name__ == "__main__":
    main()
