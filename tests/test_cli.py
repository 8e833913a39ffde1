"""The `dar` command through a real subprocess: exit codes, one-line errors."""

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest


def dar(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "dar_mujoco", *args], capture_output=True, text=True, cwd=cwd
    )


def test_check_model_prints_the_table_and_exits_0(tmp_path):
    out = dar("check-model", "--states", "30", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "| quantity | states | max error" in out.stdout
    assert out.stdout.count("| ok |") == 14 and "FAIL" not in out.stdout
    assert list(tmp_path.iterdir()) == []


def test_check_model_with_changed_parameters(tmp_path):
    out = dar(
        "check-model",
        "--states",
        "20",
        "--param",
        "payload_mass=3",
        "--param",
        "link_mass=[1,2,1.5,1.8]",
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr


@pytest.mark.parametrize(
    "args, message",
    [
        (["--param", "payload_mass=-1"], "payload_mass: must be > 0"),
        (
            ["--param", "payload_mas=1"],
            "unknown robot parameter(s): payload_mas (did you mean 'payload_mass'?)",
        ),
        (["--param", "payload_mass=abc"], "--param payload_mass: cannot read value"),
        (["--param", "payload_mass"], "expected NAME=VALUE"),
        (["--param", "link_mass=[1,2]"], "link_mass: expected a number or a list of 4 numbers"),
        (["--param", "payload_mass=nan"], "payload_mass: must be finite"),
        (["--states", "0"], "--states: must be from 1 to 1,000,000, got 0"),
        (["--states", "100000000000000"], "--states: must be from 1 to 1,000,000, got 100000000000000"),
        (["--states", "many"], "invalid int value"),
    ],
)
def test_bad_input_gets_one_line_and_exit_2(args, message, tmp_path):
    out = dar("check-model", *args, cwd=tmp_path)
    assert out.returncode == 2
    assert out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in out.stderr
    assert list(tmp_path.iterdir()) == []


def test_debug_shows_the_traceback(tmp_path):
    out = dar("--debug", "check-model", "--param", "payload_mass=-1", cwd=tmp_path)
    assert out.returncode != 0 and "Traceback" in out.stderr and "ParamsError" in out.stderr


def test_unknown_command_is_one_line():
    out = dar("fly")
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1


def test_bench_outside_a_checkout_says_where_the_benchmarks_are(tmp_path):
    out = dar("bench", "--quick", cwd=tmp_path)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "root of a checkout" in out.stderr


def test_a_plugin_module_in_the_working_directory_is_found_by_the_dar_script(tmp_path):
    """`dar run --controller mod:Class` with mod.py beside the user, no PYTHONPATH (as python -m)."""
    (tmp_path / "mymod.py").write_text(
        "import numpy as np\n\n\n"
        "class MyPD:\n"
        "    def reset(self, **kwargs):\n        pass\n\n"
        "    def compute(self, t, q, dq, ref):\n"
        "        return -900.0 * (q - ref.q) - 60.0 * (dq - ref.dq)\n\n"
        "    def extras(self):\n        return {}\n"
    )
    script = Path(sys.executable).parent / "dar"
    fast = ["time.duration=0.05", "time.timestep=1e-3", "time.control_period=1e-3"]
    sets = [a for f in fast for a in ("--set", f)]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run(
        [str(script), "run", "paper-consistent", "--controller", "mymod:MyPD", *sets, "--out", "r"],
        capture_output=True, text=True, cwd=tmp_path, env=env,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "r" / "metrics.json").is_file()


def test_controllers_lists_the_built_ins_one_line_each(tmp_path):
    out = dar("controllers", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    names = [line.split()[0] for line in out.stdout.splitlines()]
    assert {"pd", "computed-torque", "dsc", "rbfn-dsc"} <= set(names)
    assert all(len(line.split()) > 2 for line in out.stdout.splitlines())


FAST = ["time.duration=0.05", "time.timestep=1e-3", "time.control_period=1e-3"]
PLUGIN = """\
import json

import numpy as np


class Gained:
    \"\"\"A PD whose gain comes from [controller.params].\"\"\"

    name = "gained-pd"

    def reset(self, *, n, params=None, **kwargs):
        self.kp = params["kp"]
        with open("seen.json", "w") as f:
            json.dump(params, f)

    def compute(self, t, q, dq, ref):
        return -self.kp * (q - ref.q) - 60.0 * (dq - ref.dq)

    def extras(self):
        return {}
"""


def test_plugin_params_reach_reset_and_its_name_is_used_everywhere(tmp_path):
    (tmp_path / "gmod.py").write_text(PLUGIN)
    (tmp_path / "mine.toml").write_text(
        'base = "paper-consistent"\n[controller.params]\nkp = 900.0\nmode = "fast"\n'
    )
    sets = [a for f in [*FAST, "controller.params.kp=400"] for a in ("--set", f)]
    out = dar(
        "compare",
        "mine.toml",
        "--controllers",
        "gmod:Gained,pd",
        *sets,
        "--no-video",
        "--out",
        "c",
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    import json

    assert json.loads((tmp_path / "seen.json").read_text()) == {"kp": 400, "mode": "fast"}  # --set wins
    assert sorted(p.name for p in (tmp_path / "c").iterdir() if p.is_dir()) == ["figures", "gained-pd", "pd"]
    assert (
        json.loads((tmp_path / "c" / "gained-pd" / "metrics.json").read_text())["controller"] == "gained-pd"
    )
    assert (tmp_path / "c" / "metrics.csv").read_text().splitlines()[1].startswith("gained-pd,")
    assert "| gained-pd | mujoco | ok |" in out.stdout
    toml = (tmp_path / "c" / "gained-pd" / "scenario.toml").read_text()
    assert "[controller.params]" in toml and "kp = 400" in toml


def test_a_plugin_named_dot_dot_writes_inside_the_compare_folder(tmp_path):
    (tmp_path / "dmod.py").write_text(PLUGIN.replace('name = "gained-pd"', 'name = ".."'))
    (tmp_path / "summary.md").write_text("mine\n")  # the user's own, in the working directory
    sets = [a for f in [*FAST, "controller.params.kp=400"] for a in ("--set", f)]
    out = dar(
        "compare",
        "paper-consistent",
        "--controllers",
        "dmod:Gained,pd",
        *sets,
        "--no-video",
        "--out",
        "c",
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "summary.md").read_text() == "mine\n" and not (tmp_path / "metrics.json").exists()
    assert sorted(p.name for p in (tmp_path / "c").iterdir() if p.is_dir()) == ["__", "figures", "pd"]
    assert json.loads((tmp_path / "c" / "__" / "metrics.json").read_text())["controller"] == ".."


def test_a_plugin_that_changes_the_working_directory_does_not_move_the_run(tmp_path):
    moving = PLUGIN.replace(
        '        self.kp = params["kp"]', '        self.kp = params["kp"]\n        os.chdir("elsewhere")'
    )
    (tmp_path / "cmod.py").write_text("import os\n" + moving)
    (tmp_path / "elsewhere").mkdir()
    sets = [a for f in [*FAST, "controller.params.kp=400"] for a in ("--set", f)]
    out = dar("run", "paper-consistent", "--controller", "cmod:Gained", *sets, "--out", "r", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "r" / "metrics.json").is_file() and not (tmp_path / "elsewhere" / "r").exists()


def test_safe_names_are_never_the_folder_above_or_itself():
    from dar_mujoco.loop.results import safe_name

    assert [safe_name(n) for n in ("..", ".", "", ".hidden", "a/b", "dsc")] == [
        "__",
        "_",
        "_",
        "_hidden",
        "a_b",
        "dsc",
    ]


def test_plugin_params_are_refused_by_a_reset_that_cannot_take_them(tmp_path):
    (tmp_path / "omod.py").write_text(
        "import numpy as np\n\n\nclass Old:\n"
        "    def reset(self, *, n, nominal, settings, control_period, q0, dq0, reference, duration, rng):\n"
        "        pass\n\n    def compute(self, t, q, dq, ref):\n        return np.zeros((1, 4))\n\n"
        "    def extras(self):\n        return {}\n"
    )
    sets = [a for f in FAST for a in ("--set", f)]
    assert (
        dar(
            "run", "paper-consistent", "--controller", "omod:Old", *sets, "--out", "a", cwd=tmp_path
        ).returncode
        == 0
    )
    out = dar(
        "run", "paper-consistent", "--controller", "omod:Old", *sets, "--set", "controller.params.k=1",
        "--out", "b", cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 2 and out.stderr.count("\n") == 1, out.stderr
    assert "controller.params sets k, but its reset takes no `params` argument" in out.stderr
    assert not (tmp_path / "b").exists()


def test_show_prints_a_scenario_that_loads_back_as_itself(tmp_path):
    out = dar(
        "show", "uncertain", "--set", "robot.payload_mass=4", "--set", "controller.params.k=2", cwd=tmp_path
    )
    assert out.returncode == 0, out.stderr
    assert "robot.* is the true plant, nominal.* what the" in out.stdout  # the rule, stated
    assert (
        "# Plant and nominal differ: " in out.stdout and "robot.payload_mass 4.0 (nominal 1.5)" in out.stdout
    )
    (tmp_path / "shown.toml").write_text(out.stdout)
    from dar_mujoco.loop.scenario import load_scenario, with_overrides

    shown = load_scenario(tmp_path / "shown.toml")
    expected = with_overrides(load_scenario("uncertain"), ["robot.payload_mass=4", "controller.params.k=2"])
    assert shown == expected
    assert dar("show", "nope", cwd=tmp_path).returncode == 2


def test_set_on_robot_changes_the_plant_alone_in_every_command(tmp_path):
    sets = [a for f in [*FAST, "robot.payload_mass=3"] for a in ("--set", f)]
    out = dar("run", "paper-consistent", "--controller", "pd", *sets, "--out", "r", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    from dar_mujoco.loop.results import RunResult

    run = RunResult.load(tmp_path / "r").scenario
    assert run.robot.payload_mass == 3.0 and run.nominal.payload_mass == 1.5
    assert (
        "Plant and nominal differ: robot.payload_mass 3.0 (nominal 1.5)."
        in (tmp_path / "r" / "summary.md").read_text()
    )
    from dar_mujoco.loop.sampling import draw_samples, parse_vary
    from dar_mujoco.loop.scenario import load_scenario

    (sample,) = draw_samples(
        load_scenario("paper-consistent"), [parse_vary("robot.payload_mass=choice:3")], 1, 0
    )
    assert sample.scenario.robot == run.robot and sample.scenario.nominal == run.nominal


def test_a_dropped_payload_fails_the_run_in_the_table_the_files_and_the_exit_code(tmp_path):
    # pd squeezes nothing: its payload falls at the grasp; grasp-aware's dsc with torsional pad
    # friction carries it
    coarse = ["time.timestep=1e-3", "time.control_period=1e-3", "controller.filter_tau=1e-3"]
    coarse += ["time.duration=2.3", "grasp.model=contact", "grasp.torsional_friction=0.005"]
    sets = [a for s in coarse for a in ("--set", s)]
    out = dar("run", "paper-consistent", "--controller", "pd", *sets, "--out", "r", cwd=tmp_path)
    assert out.returncode == 4, out.stderr
    assert "| pd | mujoco | dropped |" in out.stdout
    assert "- pd: dropped: payload dropped at t = " in out.stdout
    assert "dar: pd on mujoco: payload dropped at t = " in out.stderr
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert metrics["status"] == "dropped" and metrics["outcome"] == "dropped"
    assert 2.04 < metrics["drop_time"] < 2.05 and metrics["drop_cause"] == "fell"  # 1 cm of free fall
    args = ["--controllers", "pd,dsc", *sets, "--no-video", "--out", "c"]
    out = dar("compare", "grasp-aware", *args, cwd=tmp_path)
    assert out.returncode == 4, out.stderr
    with open(tmp_path / "c" / "metrics.csv", newline="") as f:
        rows = {r["controller"]: r for r in csv.DictReader(f)}
    assert (rows["pd"]["status"], rows["pd"]["outcome"]) == ("dropped", "dropped")
    assert (rows["dsc"]["status"], rows["dsc"]["outcome"]) == ("ok", "carried")
    summary = (tmp_path / "c" / "summary.md").read_text()
    assert "| pd | mujoco | dropped |" in summary and "| dsc | mujoco | ok |" in summary
    assert "- pd: dropped: payload dropped at t = " in summary


@pytest.mark.parametrize("command", [["show", "paper"], ["controllers"], ["scenarios"]])
def test_a_full_or_closed_standard_output_is_one_line_or_a_quiet_stop(command, tmp_path):
    with open("/dev/full", "w") as full:
        out = subprocess.run(
            [sys.executable, "-m", "dar_mujoco", *command], stdout=full, stderr=subprocess.PIPE, text=True,
            cwd=tmp_path,
        )  # fmt: skip
    assert out.returncode == 2 and out.stderr == (
        "dar: error: cannot write to standard output (No space left on device)\n"
    ), out.stderr
    # the reader goes away (dar show paper | head -1): exit 141, as a filter SIGPIPE ends, and
    # nothing on stderr; it closes before the interpreter has even started, so no write gets in
    reader = subprocess.Popen(
        [sys.executable, "-m", "dar_mujoco", *command], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        cwd=tmp_path,
    )  # fmt: skip
    reader.stdout.close()
    assert reader.wait(timeout=120) == 141
    assert reader.stderr.read() == b""


@pytest.mark.parametrize(
    "variable, value, message",
    [
        ("MUJOCO_GL", "bogus", "dar: error: MUJOCO_GL=bogus: MuJoCo does not know this OpenGL backend"),
        ("NUMBA_DISABLE_JIT", "1", "dar: error: NUMBA_DISABLE_JIT is set: the closed loop is compiled"),
    ],
)
def test_an_environment_the_loop_cannot_run_in_is_one_line(variable, value, message, tmp_path):
    env = dict(os.environ, **{variable: value})
    args = [sys.executable, "-m", "dar_mujoco", "run", "paper-consistent", "--set", "time.duration=0.05"]
    out = subprocess.run([*args, "--out", "r"], capture_output=True, text=True, cwd=tmp_path, env=env)
    assert out.returncode == 2 and out.stderr.startswith(message) and len(out.stderr.splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_bench_refuses_another_package_called_benchmarks(tmp_path):
    """A `benchmarks` package on PYTHONPATH, or a folder that is not a dar-mujoco checkout, is
    not run: one line, exit 2, and the other package's code never runs."""
    other = tmp_path / "elsewhere" / "benchmarks"
    other.mkdir(parents=True)
    (other / "__init__.py").write_text("")
    (other / "__main__.py").write_text("open('ran', 'w').write('yes')\n")
    here = tmp_path / "not-a-checkout"
    here.mkdir()
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "elsewhere")}
    out = subprocess.run([sys.executable, "-m", "dar_mujoco", "bench", "--quick"], capture_output=True,
                         text=True, cwd=here, env=env)  # fmt: skip
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "root of a checkout" in out.stderr
    (other.parent / "pyproject.toml").write_text('[project]\nname = "another"\n')
    out = subprocess.run([sys.executable, "-m", "dar_mujoco", "bench", "--quick"], capture_output=True,
                         text=True, cwd=other.parent)  # fmt: skip
    assert out.returncode == 2 and "root of a checkout of dar-mujoco" in out.stderr
    assert not (here / "ran").exists() and not (other.parent / "ran").exists()


def test_a_quick_bench_leaves_the_committed_results_alone(tmp_path):
    """dar bench --quick writes runs/bench-quick/ (its REPORT.md and the benchmark's JSON), and
    benchmarks/results/ stays byte for byte the committed one (a checkout copied to tmp_path)."""
    root = Path(__file__).resolve().parents[1]
    skip = shutil.ignore_patterns("__pycache__")
    shutil.copytree(root / "benchmarks", tmp_path / "benchmarks", ignore=skip)
    shutil.copy(root / "pyproject.toml", tmp_path)
    before = {p.name: p.read_bytes() for p in (tmp_path / "benchmarks" / "results").iterdir()}
    out = dar("bench", "--quick", "--only", "agreement", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert {p.name: p.read_bytes() for p in (tmp_path / "benchmarks" / "results").iterdir()} == before
    quick = tmp_path / "runs" / "bench-quick"
    assert {"REPORT.md", "agreement.md", "agreement.json"} <= {p.name for p in quick.iterdir()}
    assert "quick" in (quick / "agreement.md").read_text()
