"""Shared by the benchmark scripts: writing a run's results as JSON."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def write_results(out: Path | None, results: Any) -> None:
    """Write ``results`` to ``out`` as indented JSON (non-JSON values as ``str``) and say so;
    nothing when ``out`` is None."""
    if out is None:
        return
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2, default=str) + "\n")
    print(f"wrote {out}")
