"""The `dar` command through a real subprocess: exit codes, one-line errors."""

import os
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
    assert out.stdout.count("| ok |") == 9 and "FAIL" not in out.stdout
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
        (["--param", "payload_mas=1"], "unknown robot parameter(s): payload_mas"),
        (["--param", "payload_mass=abc"], "--param payload_mass: cannot read value"),
        (["--param", "payload_mass"], "expected NAME=VALUE"),
        (["--param", "link_mass=[1,2]"], "link_mass: expected a number or a list of 4 numbers"),
        (["--param", "payload_mass=nan"], "payload_mass: must be finite"),
        (["--states", "0"], "--states: must be >= 1"),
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
