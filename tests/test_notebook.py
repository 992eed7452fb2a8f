"""Execute notebooks/operators.ipynb end to end; any cell that raises fails the test."""

from __future__ import annotations

import sys

import pytest

from tests.conftest import ROOT, require_fixtures

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

from jupyter_client.kernelspec import KernelSpec, KernelSpecManager  # noqa: E402
from jupyter_client.manager import KernelManager  # noqa: E402

NOTEBOOK = ROOT / "notebooks" / "operators.ipynb"


class _ThisInterpreter(KernelSpecManager):
    """Resolves every kernel name to an ipykernel run by ``sys.executable``.

    Whatever kernelspec ``python3`` happens to resolve to on this machine (a
    system-wide one, or ``python`` on a PATH without the virtualenv), the
    notebook runs with the interpreter and packages of the test run.
    """

    def get_kernel_spec(self, kernel_name: str) -> KernelSpec:
        return KernelSpec(
            argv=[sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
            display_name=f"Python ({sys.executable})",
            language="python",
            resource_dir=str(ROOT),
        )


def execute_notebook(path, *, timeout: int) -> None:
    """Run the notebook at ``path`` with this interpreter, the repository root as its working
    directory (``timeout`` seconds per cell); a cell that raises fails, and the last code
    cell must print "all checks passed"."""
    nb = nbformat.read(path, as_version=4)
    km = KernelManager(kernel_name="python3", kernel_spec_manager=_ThisInterpreter())
    assert km.kernel_spec.argv[0] == sys.executable
    client = nbclient.NotebookClient(
        nb,
        km=km,
        timeout=timeout,
        kernel_name="python3",
        resources={"metadata": {"path": str(ROOT)}},
    )
    # Raises CellExecutionError, naming the cell and its traceback, if any cell fails.
    client.execute()
    last = [c for c in nb.cells if c.cell_type == "code"][-1]
    text = "".join(o.get("text", "") for o in last.outputs if o.output_type == "stream")
    assert "all checks passed" in text, last.outputs


def test_operators_notebook_executes() -> None:
    require_fixtures("night_rgb")
    execute_notebook(NOTEBOOK, timeout=120)
