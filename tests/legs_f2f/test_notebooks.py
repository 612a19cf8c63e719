"""Executes the controller notebooks at small settings (nbclient); outputs stay stripped.

- ``notebooks/wbc_tuning.ipynb``: the gains and weights on the figure-8 and the push;
- ``notebooks/wbc_stance.ipynb``: command shaping, friction margin and EE yield on the hostile
  segments.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")
pytest.importorskip("matplotlib")

NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"


def _run(monkeypatch, name: str, scale_env: str, timeout: int) -> str:
    nb_path = NOTEBOOKS / name
    nb = nbformat.read(nb_path, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), "strip outputs"
    monkeypatch.setenv(scale_env, "0.1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    # The kernel imports this checkout's packages (its cwd is notebooks/).
    root = str(NOTEBOOKS.parent)
    monkeypatch.setenv(
        "PYTHONPATH", os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))
    )
    client = nbclient.NotebookClient(
        nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}}
    )
    client.execute(env=dict(os.environ))
    return "".join(o.get("text", "") for c in nb.cells for o in c.get("outputs", []))


def test_wbc_tuning_notebook_runs(monkeypatch):
    assert "chosen defaults" in _run(monkeypatch, "wbc_tuning.ipynb", "WBC_TUNING_SCALE", 300)


def test_wbc_stance_notebook_runs(monkeypatch):
    assert "chosen defaults" in _run(monkeypatch, "wbc_stance.ipynb", "WBC_STANCE_SCALE", 600)
