"""Execute notebooks/functional.ipynb end to end; any cell that raises fails the test."""

from __future__ import annotations

import sys

import pytest

from tests.conftest import ROOT

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")
pytest.importorskip("matplotlib")

from jupyter_client.manager import KernelManager

from tests.test_notebook import _ThisInterpreter

NOTEBOOK = ROOT / "notebooks" / "functional.ipynb"


def test_functional_notebook_executes() -> None:
    # Without ../shared/fixtures the notebook's recurrence section uses a synthetic night
    # image instead of the RobotCar frame, so the test needs no fixture.
    nb = nbformat.read(NOTEBOOK, as_version=4)
    km = KernelManager(kernel_name="python3", kernel_spec_manager=_ThisInterpreter())
    assert km.kernel_spec.argv[0] == sys.executable
    client = nbclient.NotebookClient(
        nb,
        km=km,
        timeout=300,
        kernel_name="python3",
        resources={"metadata": {"path": str(ROOT)}},
    )
    # Raises CellExecutionError, naming the cell and its traceback, if any cell fails.
    client.execute()
    last = [c for c in nb.cells if c.cell_type == "code"][-1]
    text = "".join(o.get("text", "") for o in last.outputs if o.output_type == "stream")
    assert "all checks passed" in text, last.outputs
