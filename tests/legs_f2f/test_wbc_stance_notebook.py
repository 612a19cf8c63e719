"""Executes notebooks/wbc_stance.ipynb at small settings (nbclient); outputs stay stripped."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")
pytest.importorskip("matplotlib")

NB = Path(__file__).resolve().parents[2] / "notebooks" / "wbc_stance.ipynb"


def test_wbc_stance_notebook_runs(monkeypatch):
    nb = nbformat.read(NB, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), "strip outputs"
    monkeypatch.setenv("WBC_STANCE_SCALE", "0.1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    # The kernel imports this checkout's packages (its cwd is notebooks/).
    root = str(NB.parents[1])
    monkeypatch.setenv(
        "PYTHONPATH", os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))
    )
    client = nbclient.NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(NB.parent)}}
    )
    client.execute(env=dict(os.environ))
    text = "".join(o.get("text", "") for c in nb.cells for o in c.get("outputs", []))
    assert "chosen defaults" in text
