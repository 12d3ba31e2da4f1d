"""The notebooks run top to bottom (their code cells executed in order, figures to a tmp dir)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))


def test_the_notebooks_are_found() -> None:
    # an empty NOTEBOOKS would leave test_notebook_runs with no case to run, i.e. skipped
    assert [p.name for p in NOTEBOOKS] == ["constraint_activity.ipynb"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs(path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cells = json.loads(path.read_text())["cells"]
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__main__"}
    for cell in cells:
        if cell["cell_type"] == "code":
            exec(compile("".join(cell["source"]), f"{path.name}", "exec"), namespace)
    written = {p.name for p in tmp_path.iterdir()}
    assert {
        "activity_over_time.png",
        "intervention_detail.png",
        "fig3_barrier.png",
        "deep_vs_quasi_static.png",
    } <= written
    assert all(os.path.getsize(tmp_path / name) > 1000 for name in written)
