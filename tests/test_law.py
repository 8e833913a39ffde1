"""The compiled law API (dar_mujoco.law): a plugin's law runs where a built-in runs, bit for bit
what the same arithmetic gives as a built-in, and a badly written one fails in one line."""

import csv
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from dar_mujoco.loop.batch import simulate_batch
from dar_mujoco.loop.results import run_difference
from dar_mujoco.loop.runner import simulate
from dar_mujoco.loop.scenario import load_scenario, with_overrides

ROOT = Path(__file__).resolve().parents[1]
MY_PD = "examples.my_pd:MyPD"
SHORT = ["time.duration=1.2"]
TIMINGS = ("wall_time_s", "real_time_factor", "load_time_s", "controller")  # and the name


@pytest.fixture(autouse=True)
def _examples_importable(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT))


def dar(*args, cwd=ROOT):
    return subprocess.run(
        [sys.executable, "-m", "dar_mujoco", *map(str, args)], capture_output=True, text=True, cwd=cwd
    )


def same_runs(a, b):
    assert run_difference(a, b) is None, run_difference(a, b)


def test_the_example_is_pd_bit_for_bit_in_dar_run(tmp_path):
    """`dar run paper-consistent --controller examples.my_pd:MyPD` writes the log of `--controller pd`."""
    for name, controller in (("mine", MY_PD), ("pd", "pd")):
        out = dar("run", "paper-consistent", "--controller", controller, "--out", tmp_path / name)
        assert out.returncode == 0, out.stderr
    mine, pd = (np.load(tmp_path / name / "log.npz") for name in ("mine", "pd"))
    assert sorted(mine.files) == sorted(pd.files)
    for key in pd.files:
        assert np.array_equal(mine[key], pd[key], equal_nan=True), key
    metrics = [json.loads((tmp_path / name / "metrics.json").read_text()) for name in ("mine", "pd")]
    assert metrics[0]["controller"] == "my-pd" and metrics[0]["status"] == "ok"
    assert {k: v for k, v in metrics[0].items() if k not in TIMINGS} == {
        k: v for k, v in metrics[1].items() if k not in TIMINGS
    }


def test_the_example_is_pd_bit_for_bit_in_a_batch_of_four_draws():
    base = with_overrides(load_scenario("uncertain"), SHORT)
    draws = [
        with_overrides(
            base, [f"seed={s}", f"robot.payload_mass={1.5 + 0.4 * s}", f"initial.dtheta={0.01 * s}"]
        )
        for s in range(4)
    ]
    mine, pd = simulate_batch(draws, MY_PD, threads=2), simulate_batch(draws, "pd", threads=2)
    for a, b in zip(mine, pd, strict=True):
        same_runs(a, b)
    alone = simulate(draws[2], MY_PD)  # a draw of the batch is its run alone
    same_runs(mine[2], alone)


def test_a_plugin_law_runs_in_a_sweep_with_the_built_in_s_results(tmp_path):
    out = dar(
        "sweep", "paper-consistent", "--controllers", f"{MY_PD},pd",
        "--vary", "robot.payload_mass=uniform:1:3", "--samples", 3, "--set", SHORT[0],
        "--out", tmp_path / "s",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    with open(tmp_path / "s" / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    by = {}
    for row in rows:
        by.setdefault(row["controller"], []).append({k: v for k, v in row.items() if k not in TIMINGS})
    assert len(by[MY_PD]) == len(by["pd"]) == 3
    assert by[MY_PD] == by["pd"]


def test_a_plugin_law_tunes(tmp_path):
    pytest.importorskip("optuna")
    out = dar(
        "tune", "paper-consistent", "--controller", MY_PD, "--param", "controller.kp=uniform:200:600",
        "--vary", "robot.payload_mass=uniform:1:3", "--samples", 2, "--trials", 3, "--seed", 1,
        "--set", SHORT[0], "--out", tmp_path / "t",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    with open(tmp_path / "t" / "trials.csv", newline="") as f:
        trials = list(csv.DictReader(f))
    assert len(trials) == 3 and all(t["state"] == "complete" for t in trials)
    assert len({t["controller.kp"] for t in trials}) == 3


def test_a_plugin_law_tune_refuses_a_gain_it_never_reads(tmp_path):
    out = dar(
        "tune", "paper-consistent", "--controller", MY_PD, "--param", "controller.c2=uniform:1:10",
        "--trials", 3, "--out", tmp_path / "t",
    )  # fmt: skip
    assert out.returncode == 2
    assert (
        out.stderr.strip()
        .splitlines()[-1]
        .endswith("never reads c2, so every trial would score the same; it reads kp, kd")
    )


def test_a_plugin_law_is_a_residual_of_the_vector_env():
    gymnasium = pytest.importorskip("gymnasium")
    from dar_mujoco.gym import ENV_ID

    coarse = {"time.timestep": 1e-3, "time.control_period": 1e-3, "time.duration": 0.3}
    envs = [
        gymnasium.make_vec(
            ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", residual=r, overrides=coarse
        )
        for r in (MY_PD, "pd")
    ]
    seen = []
    for env in envs:
        obs, _ = env.reset(seed=3)
        steps = [obs]
        for k in range(30):
            obs, reward, *_ = env.step(np.full((2, 4), 0.1 * (k % 3 - 1), np.float32))
            steps.append(np.concatenate([obs.ravel(), reward]))
        seen.append(np.concatenate([s.ravel() for s in steps]))
        env.close()
    assert np.array_equal(seen[0], seen[1])


# -- badly written plugins: one line each, with the plugin's own file ---------------------------

HEADER = """
from dataclasses import dataclass
import math
from dar_mujoco import law

@dataclass(frozen=True)
class Settings:
    kp: tuple = law.per_joint(400.0)
    gain: float = 1.0

"""
BODIES = {
    "wrong_signature": "@law.compiled\ndef step(settings, q, out):\n    return 0\n",
    "does_not_compile": (
        "@law.compiled\ndef step(settings, state, ref, q, dq, model, out):\n"
        "    out[0] = 'text'\n    return 0\n"
    ),
    "raises": (
        "@law.compiled\ndef step(settings, state, ref, q, dq, model, out):\n"
        "    if ref.grasped != 0.0:\n        raise ValueError('my law cannot carry')\n    return 0\n"
    ),
    "nan": (
        "@law.compiled\ndef step(settings, state, ref, q, dq, model, out):\n"
        "    out[0] = math.nan if ref.grasped != 0.0 else 0.0\n    return 0\n"
    ),
    "fails": (
        "@law.compiled\ndef step(settings, state, ref, q, dq, model, out):\n"
        "    return 7 if ref.grasped != 0.0 else 0\n"
    ),
    "good": (
        "@law.compiled\ndef step(settings, state, ref, q, dq, model, out):\n"
        "    for j in range(q.shape[0]):\n"
        "        out[j] = -settings.gain * settings.kp[j] * (q[j] - ref.q[j])\n    return 0\n"
    ),
}
CLASS = "\nclass Mine(law.Law):\n    name = 'mine'\n    Settings = Settings\n    step = step\n"


def _plugin(folder: Path, kind: str) -> str:
    (folder / f"law_{kind}.py").write_text(textwrap.dedent(HEADER) + BODIES[kind] + CLASS)
    return f"law_{kind}:Mine"


FAST = [
    "--set", "time.duration=1.0", "--set", "reference.grasp_time=0.6", "--set", "reference.reach_rate=60",
]  # fmt: skip


@pytest.mark.parametrize(
    "kind, exit_code, message",
    [
        ("wrong_signature", 2, "dar: error: controller mine: its step (law_wrong_signature.py:12) takes 3 "
         "arguments (settings, q, out); a step is step(settings, state, ref, q, dq, model, out) -> int"),
        ("does_not_compile", 2, "dar: error: controller mine: its step (law_does_not_compile.py:12) does not "
         "compile as step(settings, state, ref, q, dq, model, out) -> int: TypingError: Failed in nopython "
         "mode pipeline"),
        ("raises", 3, "dar: mine on mujoco: controller error: the controller's step raised ValueError: "
         "my law cannot carry at t = 0.6 s (the log is kept)"),
        ("nan", 3, "dar: mine on mujoco: controller error: the controller's step (law_nan.py:12) gave a "
         "non-finite torque or state at t = 0.6 s (the log is kept)"),
        ("fails", 3, "dar: mine on mujoco: controller error: the controller's step returned a failure code "
         "(not 0) at t = 0.6 s (the log is kept)"),
    ],
)  # fmt: skip
def test_a_badly_written_compiled_plugin_gets_one_line(tmp_path, kind, exit_code, message):
    spec = _plugin(tmp_path, kind)
    out = dar("run", "paper-consistent", "--controller", spec, "--out", tmp_path / "run", *FAST, cwd=tmp_path)
    assert out.returncode == exit_code, out.stderr
    lines = [line for line in out.stderr.splitlines() if line.startswith("dar: ")]
    assert len(lines) == 1 and lines[0].startswith(message), out.stderr
    if kind != "does_not_compile":  # that one goes on with numba's own words (cut at 300 characters)
        assert lines == [message]
    if kind == "raises":  # the plugin's own traceback, from its Python source, above the line
        assert f'law_{kind}.py", line 14, in step' in out.stderr
    else:
        assert "Traceback" not in out.stderr
    if exit_code == 3:  # the run stands, its status says whose fault
        metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
        assert metrics["status"] == "controller_error"


def test_a_plugin_law_reads_its_params_and_refuses_one_it_lacks(tmp_path):
    spec = _plugin(tmp_path, "good")
    ok = dar("run", "paper-consistent", "--controller", spec, "--out", tmp_path / "a", *FAST,
             "--set", "controller.params.gain=0.5", cwd=tmp_path)  # fmt: skip
    assert ok.returncode == 0, ok.stderr
    again = dar("run", "paper-consistent", "--controller", spec, "--out", tmp_path / "b", *FAST,
                "--set", "controller.kp=200", cwd=tmp_path)  # fmt: skip
    assert again.returncode == 0, again.stderr
    a, b = (np.load(tmp_path / name / "log.npz")["u_cmd"] for name in ("a", "b"))
    assert np.array_equal(a, b)  # 0.5 x 400 is 1 x 200: the param and the [controller] key both read
    bad = dar("run", "paper-consistent", "--controller", spec, "--out", tmp_path / "c", *FAST,
              "--set", "controller.params.gian=2", cwd=tmp_path)  # fmt: skip
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines()[-1] == (
        "dar: error: controller mine: controller.params.gian is not one of its settings "
        "(did you mean 'gain'?); its settings: kp, gain"
    )
    assert not (tmp_path / "c").exists()


def test_a_python_controller_is_refused_by_the_batch_with_the_way_to_compile_it(tmp_path):
    (tmp_path / "pyplug.py").write_text(
        "import numpy as np\nclass P:\n    name = 'p'\n    def reset(self, *, n, **kw):\n        self.n = n\n"
        "    def compute(self, t, q, dq, ref):\n        return np.zeros((self.n, 4))\n"
        "    def extras(self):\n        return {}\n"
    )
    out = dar(
        "sweep", "paper-consistent", "--controllers", "pyplug:P", "--samples", 2,
        "--vary", "robot.payload_mass=uniform:1:3", "--out", tmp_path / "s", cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        "dar: error: --controllers: pyplug:P: sweeps and dar tune run compiled laws only: this is a "
        "Python controller (compute), which runs with dar run and dar compare; write it as a "
        "dar_mujoco.law.Law with a numba step (examples/my_pd.py, docs/laws.md) to run it in batches, "
        "sweeps, dar tune and the vector environment"
    ]


def test_a_law_written_without_a_file_compiles_uncached_and_runs(monkeypatch):
    """A step from a notebook cell or exec has no file for numba's cache: it compiles all the
    same (once a process) and gives the example's run."""
    import types

    source = (ROOT / "examples" / "my_pd.py").read_text()
    module = types.ModuleType("cell")
    monkeypatch.setitem(sys.modules, "cell", module)  # as a notebook's __main__ is
    exec(compile(source, "<cell>", "exec"), module.__dict__)
    scenario = with_overrides(load_scenario("paper-consistent"), ["time.duration=0.5"])
    same_runs(simulate(scenario, module.MyPD()), simulate(scenario, "pd"))


def test_a_plugin_law_that_fails_in_a_sweep_is_counted_as_a_controller_error(tmp_path):
    spec = _plugin(tmp_path, "nan")
    out = dar(
        "sweep", "paper-consistent", "--controllers", f"{spec},pd",
        "--vary", "robot.payload_mass=uniform:1:3", "--samples", 2, *FAST,
        "--out", tmp_path / "s", cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 3, out.stderr
    summary = (tmp_path / "s" / "summary.md").read_text()
    assert (
        "| controller | ok | diverged | controller error | interrupted | invalid | grasp slipped |" in summary
    )
    assert f"| {spec} | 0 | 0 | 2 | 0 | 0 | 0 |" in summary
    assert "| pd | 2 | 0 | 0 | 0 | 0 |" in summary


def test_a_law_binds_to_the_robot_s_joint_count_and_its_step_runs_there(tmp_path, planar_robot):
    """The same law (its state and settings declared with law.J) binds to a robot of three links
    an arm: its records are six joints wide, its step and the loop's part of it (the actuator, the
    chattering sum) run there, and its log columns and tally follow (core.loop, core.tally)."""
    from dar_mujoco.controller_settings import ControllerSettings
    from dar_mujoco.controllers.registry import create
    from dar_mujoco.core.layouts import IO, LOG, REF, TALLY
    from dar_mujoco.core.loop import log_row, loop_io
    from dar_mujoco.core.tally import fresh_tally, tally_state
    from dar_mujoco.params import RobotParams

    nominal = RobotParams(model=str(planar_robot(tmp_path, 3)), link_length=0.5, com_distance=0.2)
    kp, kd = (10.0, 20.0, 30.0, 40.0, 50.0, 60.0), 2.0
    law_obj = create("dsc")
    settings = ControllerSettings(kp=kp, kd=kd).for_joints(6)
    q0 = np.zeros((2, 6))
    law_obj.reset(
        n=2, nominal=nominal, settings=settings, control_period=1e-3, q0=q0, dq0=q0,
        reference=None, duration=1.0, rng=np.random.default_rng(0),
    )  # fmt: skip
    assert law_obj.law.view("s").shape == (2, 6) and law_obj.law.joints == 6
    assert law_obj.law.settings_layout.shapes["lam"] == (6,)

    pd = create("pd")
    pd.reset(
        n=2, nominal=nominal, settings=settings, control_period=1e-3, q0=q0, dq0=q0,
        reference=None, duration=1.0, rng=np.random.default_rng(0),
    )  # fmt: skip
    ref = REF.for_joints(6)
    rows = ref.fill(ref.zeros(1), q=np.linspace(0.1, 0.6, 6)[None], dq=np.full((1, 6), 0.5))
    q, dq = np.zeros((2, 6)), np.ones((2, 6))
    u, ctrl, io = np.empty((2, 6)), np.empty((2, 6)), loop_io(2, joints=6)
    assert io.shape == (2, IO.for_joints(6).size)
    assert pd.law.step(q, dq, rows, 0, u, io, ctrl) == 0
    expected = np.array(kp) * np.linspace(0.1, 0.6, 6) - kd * 0.5
    np.testing.assert_allclose(u, np.broadcast_to(expected, (2, 6)), rtol=1e-14)
    np.testing.assert_array_equal(ctrl, u)
    np.testing.assert_array_equal(IO.for_joints(6).view(io, "prev"), u)

    log = LOG.for_joints(6)
    row = np.zeros(log.size)
    log_row(row, 1, 0.25, (q + 0.5, dq, np.ones((2, 3))), (u, ctrl), np.arange(6.0), (np.zeros(4), 0.0))
    cases = (("q", 0.5), ("dq", 1.0), ("u_cmd", u[1]), ("disturbance", np.arange(6.0)), ("t", 0.25))
    for key, value in cases:
        np.testing.assert_array_equal(log.view(row, key), np.broadcast_to(value, log.shapes[key]))
    tally = fresh_tally(1, joints=6)[0]
    tally_state(tally, 0.6, 1, np.arange(6.0), np.zeros(6), ctrl[0])
    e_max = TALLY.for_joints(6).view(tally, "e_max")
    np.testing.assert_array_equal(e_max[0], np.arange(6.0))  # the whole run
    np.testing.assert_array_equal(e_max[1], np.arange(6.0))  # settled (t >= 0.5)
    np.testing.assert_array_equal(e_max[3], np.arange(6.0))  # the carry
    assert not e_max[2].any() and not e_max[4].any()
