"""Execute notebooks/functional.ipynb end to end; any cell that raises fails the test."""

from __future__ import annotations

import pytest

from tests.conftest import ROOT

pytest.importorskip("matplotlib")

from tests.test_notebook import execute_notebook  # noqa: E402 (it skips without nbclient)


def test_functional_notebook_executes() -> None:
    # Without ../shared/fixtures the notebook's recurrence section uses a synthetic night
    # image instead of the RobotCar frame, so the test needs no fixture.
    execute_notebook(ROOT / "notebooks" / "functional.ipynb", timeout=300)
