"""The READMEs name files that exist: scripts, configs, tests and the committed benchmark JSON."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ("README.md", "benchmarks/README.md")
# Repository paths as the READMEs write them (commands, links, table cells).
PATH = re.compile(r"\b((?:benchmarks|configs|scripts|tests|ldc_jax|notebooks)/[A-Za-z0-9_./*-]+\.(?:py|sh|json|md|ipynb))\b")
# Bare result names (``tied_b1.json``): the record often names a run's JSON without its folder.
BARE_JSON = re.compile(r"(?<![/\w*-])([A-Za-z0-9_]+(?:\*[A-Za-z0-9_]*)?\.json)\b")


def referenced(pattern: re.Pattern[str], doc: str) -> set[str]:
    return set(pattern.findall((ROOT / doc).read_text()))


def exists(path: str) -> bool:
    return any(ROOT.glob(path)) if "*" in path else (ROOT / path).exists()


@pytest.mark.parametrize("doc", DOCS)
def test_every_repository_path_a_readme_names_exists(doc):
    paths = referenced(PATH, doc)
    assert len(paths) > 10, f"{doc}: the pattern found almost nothing; is it still right?"
    missing = sorted(p for p in paths if not exists(p))
    assert not missing, f"{doc} names files that are not in the repository: {missing}"


def test_every_result_file_the_record_names_is_committed():
    results = ROOT / "benchmarks/results"
    names = referenced(BARE_JSON, "benchmarks/README.md")
    assert len(names) > 20
    missing = sorted(n for n in names if not any(results.rglob(n)))
    assert not missing, f"benchmarks/README.md names result files absent from {results}: {missing}"


def test_the_patterns_catch_a_missing_file():
    # Guards the two tests above against a pattern that silently matches nothing useful.
    assert PATH.findall("run `python benchmarks/nope.py --out benchmarks/results/x/y.json`") == [
        "benchmarks/nope.py",
        "benchmarks/results/x/y.json",
    ]
    assert not exists("benchmarks/nope.py") and exists("benchmarks/train_step.py")
    assert BARE_JSON.findall("(`tied_b1.json`, `demo_*_bn.json`, benchmarks/results/a.json)") == [
        "tied_b1.json",
        "demo_*_bn.json",
    ]
