"""Notebooks run top to bottom in quick mode (SCS_QUICK=1) and write nothing."""

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


# What each notebook must print, beyond running (a quick check that it did its work).
EXPECT = {
    "01_single_node.ipynb": [],
    "02_spacecraft.ipynb": ["thruster_5", "detected"],
    "03_tuning.ipynb": [],
    "04_time_series.ipynb": ["3-of-5", "time to detect"],
    "05_own_system.ipynb": ["suspects", "superstructures", "held-out"],
}


# 01–03 (the thesis's studies, ~30–50 s each) run with SCS_SLOW=1: their code is covered
# by the study and spacecraft tests; 04 and 05, the time-series and own-system tutorials,
# always run.
SLOW = {"01_single_node.ipynb", "02_spacecraft.ipynb", "03_tuning.ipynb"}


@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in sorted(EXPECT)]
)
def test_notebook_runs_quick(name, tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    monkeypatch.setenv("SCS_QUICK", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(ROOT / "notebooks" / name, as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()
    assert os.listdir(tmp_path) == []
    text = "".join(o.get("text", "") for c in nb.cells for o in c.get("outputs", []))
    assert all(word in text for word in EXPECT[name])
