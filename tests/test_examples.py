"""The examples: the notebook (examples/carry.ipynb), executed end to end on a Jupyter kernel, and
the residual policy trained by CEM (examples/residual_cem.py) on a short horizon."""

import os
from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parents[1] / "examples" / "carry.ipynb"
CEM = NOTEBOOK.with_name("residual_cem.py")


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


def test_the_residual_cem_example_trains_and_compares_with_dsc(tmp_path, capsys):
    """Two generations of six candidates on a coarse 0.45 s horizon (the grasp at 0.25 s): its
    dsc row is `dar run`'s dsc on that scenario, and the residual's return is no worse (the
    zero policy is the first mean, scored among the candidates)."""
    import json
    import runpy

    pytest.importorskip("gymnasium")
    from dar_mujoco.loop.runner import simulate
    from dar_mujoco.loop.scenario import load_scenario, with_overrides

    sets = [
        "time.timestep=1e-3", "time.control_period=1e-3", "controller.filter_tau=1e-3",
        "reference.grasp_time=0.25", "reference.reach_rate=400", "time.duration=0.45",
    ]  # fmt: skip
    main = runpy.run_path(str(CEM))["main"]
    out = tmp_path / "cem.json"
    argv = ["--generations", "2", "--population", "6", "--steps-per-action", "25", "--seed", "3"]
    rows = main([*argv, *(x for s in sets for x in ("--set", s)), "--out", str(out)])
    assert json.loads(out.read_text()) == rows
    assert [r["policy"] for r in rows] == ["dsc", "dsc + CEM residual"]
    dsc = simulate(with_overrides(load_scenario("paper-consistent"), [*sets, "seed=3"]), "dsc")
    assert rows[0]["e_rms_carry_max (rad)"] == max(dsc.metrics["e_rms_carry"])
    assert rows[0]["grasp_hold_fraction"] == dsc.metrics["grasp_hold_fraction"]
    assert rows[1]["return"] >= rows[0]["return"] and rows[1]["status"] == "ok"
    assert "| dsc + CEM residual |" in capsys.readouterr().out
