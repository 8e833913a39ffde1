"""The example notebook (examples/carry.ipynb), executed end to end on a Jupyter kernel."""

import os
from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parents[1] / "examples" / "carry.ipynb"


def test_the_example_notebook_runs_end_to_end(tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("pandas")
    monkeypatch.setenv("DAR_EXAMPLE_DURATION", "2.5")  # past the grasp, into the carry
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbclient.NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 3  # the errors, the tip paths, my-pd's errors, the sweep
    tables = [o["data"]["text/plain"] for o in outputs if "text/plain" in o.get("data", {})]
    assert any("my-pd" in t and "dsc" in t for t in tables)  # the plugin against dsc
    assert any("rbfn-dsc" in t for t in tables)
    assert os.listdir(tmp_path) == [] or all(not p.startswith(".") for p in os.listdir(tmp_path))
