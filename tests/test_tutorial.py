"""docs/tutorial.ipynb runs from top to bottom (issue #25): the notebook cannot rot.

Executed with nbclient in a kernel of this interpreter, from the repository's root (the
sample's paths are relative to it); the numbers it shows are checked against the sample's
truth, so a notebook that runs but shows nonsense fails too.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "docs" / "tutorial.ipynb"


def test_the_tutorial_runs_and_shows_the_samples_truth():
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(ROOT)}})
    client.execute()
    truth = json.loads((ROOT / "sample_data" / "truth.json").read_text())
    shown = {}
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            text = out.get("data", {}).get("text/plain", "")
            if text.startswith("{'theta_deg'"):
                shown = eval(text, {})  # the dict the notebook printed  # noqa: S307
    assert shown, "the notebook did not show the fit"
    assert abs(shown["theta_deg"] - truth["theta_deg"]) < 0.3
    assert abs(shown["z0_over_H"] - truth["z0_over_H"]) < 0.03
    html = [out["data"]["text/html"] for cell in nb.cells for out in cell.get("outputs", [])
            if "text/html" in out.get("data", {})]
    assert any("drumpiv analysis" in h for h in html)
    assert any("drumpiv campaign" in h for h in html)
    pngs = [1 for cell in nb.cells for out in cell.get("outputs", [])
            if "image/png" in out.get("data", {})]
    assert pngs, "the profile figure was not drawn"
