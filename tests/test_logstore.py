"""A long run's log in a scratch file (dar_mujoco.loop.logstore): the same log, metrics and
files as in memory, nothing left on disk, its room reserved before the run, and log.npz written
a chunk at a time."""

import errno
import json
import mmap
import os
import subprocess
import sys

import numpy as np
import pytest

from dar_mujoco.loop import logstore
from dar_mujoco.loop.driver import DERIVED_TYPES, _derived_rows
from dar_mujoco.loop.reference import Reference
from dar_mujoco.loop.results import RunResult, derived_shapes, write_files, write_log
from dar_mujoco.loop.runner import simulate
from dar_mujoco.loop.scenario import load_scenario, log_bytes, with_overrides

# 3,200 rows logged at every step, reach and carry (uncertain: with a disturbance and sensor
# noise), in chunks of 256 rows
SHORT = ["time.timestep=5e-4", "time.control_period=5e-4", "time.duration=1.6", "time.log_every=1"]
SHORT += ["controller.filter_tau=1e-3", "reference.grasp_time=0.4", "reference.reach_rate=400"]
TIMING = ("wall_time_s", "real_time_factor", "load_time_s")


def _mapped(array: np.ndarray) -> bool:
    base = array
    while isinstance(base, np.ndarray):
        base = base.base
    return isinstance(getattr(base, "obj", base), mmap.mmap)


def _streamed(monkeypatch):
    """Every single run's log streamed, in chunks of 256 rows."""
    monkeypatch.setattr(logstore, "STREAM_BYTES", 0)
    monkeypatch.setattr(logstore, "CHUNK_ROWS", 256)


@pytest.mark.parametrize(
    "name, controller, plant",
    [
        ("paper-consistent", "dsc", "mujoco"),
        ("uncertain", "rbfn-dsc", "mujoco"),
        ("uncertain", "pd", "analytic"),
    ],
)
def test_a_streamed_log_is_the_log_in_memory_bit_for_bit(name, controller, plant, tmp_path, monkeypatch):
    scenario = with_overrides(load_scenario(name), SHORT)
    kept = simulate(scenario, controller, plant)
    _streamed(monkeypatch)
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    streamed = simulate(scenario, controller, plant, scratch_dir=scratch)
    assert list(scratch.iterdir()) == []  # unlinked at once: nothing to clean, whatever ends the process
    assert list(kept.log) == list(streamed.log)
    for key, value in kept.log.items():
        np.testing.assert_array_equal(streamed.log[key], value, err_msg=key)
        assert streamed.log[key].dtype == value.dtype, key
    assert all(_mapped(v) for v in streamed.log.values()) and not any(_mapped(v) for v in kept.log.values())
    assert np.isfinite(kept.metrics["payload_path_error_max"])  # the carry is in it
    same = {k: v for k, v in kept.metrics.items() if k not in TIMING}
    np.testing.assert_equal({k: v for k, v in streamed.metrics.items() if k not in TIMING}, same)
    write_files(kept, tmp_path / "kept")
    write_files(streamed, tmp_path / "streamed")
    back = RunResult.load(tmp_path / "streamed")
    for key, value in kept.log.items():
        np.testing.assert_array_equal(back.log[key], value, err_msg=key)
    files = [json.loads((tmp_path / d / "metrics.json").read_text()) for d in ("kept", "streamed")]
    a, b = ({k: v for k, v in m.items() if k not in TIMING} for m in files)
    np.testing.assert_equal(a, b)


def test_an_interrupted_streamed_run_keeps_its_rows(tmp_path, monkeypatch):
    from dar_mujoco.loop import driver

    scenario = with_overrides(load_scenario("paper-consistent"), SHORT)
    real, calls = driver.run_steps, []

    def interrupt_later(loop, plant, block, s0, s1):
        calls.append(s0)
        if len(calls) == 3:
            raise KeyboardInterrupt
        real(loop, plant, block, s0, s1)

    whole = simulate(scenario, "dsc", "mujoco")
    _streamed(monkeypatch)
    monkeypatch.setattr(driver, "run_steps", interrupt_later)
    monkeypatch.setattr(driver, "BLOCK_STEPS", 400)
    cut = simulate(scenario, "dsc", "mujoco", scratch_dir=tmp_path)
    assert cut.status == "interrupted" and 0 < len(cut.log["t"]) < len(whole.log["t"])
    rows = len(cut.log["t"])
    for key in ("q", "u_applied", "e", "tips", "phase"):
        np.testing.assert_array_equal(cut.log[key], whole.log[key][:rows], err_msg=key)


def test_the_derived_columns_are_as_declared():
    scenario = with_overrides(load_scenario("paper-consistent"), SHORT)
    reference = Reference(scenario.reference, scenario.nominal)
    t = np.linspace(0.0, 0.3, 7)
    cols = _derived_rows(reference(t).q, np.ones((7, 2, 2)), None, reference(t), scenario)
    declared = derived_shapes(scenario.robot.robot.dof)
    assert {k: v.shape[1:] for k, v in cols.items()} == declared
    assert {k: v.dtype for k, v in cols.items()} == {
        k: np.dtype(DERIVED_TYPES.get(k, float)) for k in declared
    }


def test_the_scratch_is_reserved_before_the_run(tmp_path, monkeypatch):
    """A disk without room for the log: one line before any step (fault-injected; the CLI's
    case on a real full disk is below)."""
    import dar_mujoco.loop.driver as driver

    def full(fd, offset, length):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    _streamed(monkeypatch)
    monkeypatch.setattr(os, "posix_fallocate", full)
    stepped = []
    monkeypatch.setattr(driver, "drive", lambda *a, **k: stepped.append(1))
    scenario = with_overrides(load_scenario("paper-consistent"), SHORT)
    with pytest.raises(logstore.ScratchError) as info:
        simulate(scenario, "dsc", "mujoco", scratch_dir=tmp_path)
    size = log_bytes(scenario.time) / 1e6
    assert str(info.value).startswith(f"{tmp_path}: cannot write (the run's log needs ")
    assert "MB of scratch: No space left on device; " in str(info.value) and str(info.value).endswith(
        " free)"
    )
    assert float(str(info.value).split("needs ")[1].split(" MB")[0]) > size
    assert stepped == [] and list(tmp_path.iterdir()) == []


def test_a_long_run_on_a_disk_without_room_for_its_log_is_one_line(small_disk):
    """Through the real CLI, on a 1 MiB tmpfs (root only): 20 s logged at every step is past
    STREAM_BYTES; refused before the run, nothing left."""
    args = ["run", "paper-consistent", "--set", "time.duration=20", "--set", "time.log_every=1", "--out", "r"]
    out = subprocess.run(
        [sys.executable, "-m", "dar_mujoco", *args], capture_output=True, text=True, cwd=small_disk
    )
    assert out.returncode == 2, out.stderr
    assert out.stderr.startswith("dar: error: r: cannot write (the run's log needs 122 MB of scratch: "), (
        out.stderr
    )
    assert "No space left on device; " in out.stderr and len(out.stderr.splitlines()) == 1
    assert sorted(p.name for p in small_disk.iterdir()) == ["filler"]


def test_write_log_is_what_np_load_reads(tmp_path, monkeypatch):
    monkeypatch.setattr(logstore, "CHUNK_ROWS", 3)
    rng = np.random.default_rng(0)
    strided = rng.normal(size=(10, 6))[:, 1:5]
    log = {
        "t": np.arange(10.0),
        "strided": strided,  # neither C- nor Fortran-contiguous
        "fortran": np.asfortranarray(rng.normal(size=(10, 2))),
        "phase": np.arange(10) % 3,
        "empty": np.zeros((0, 4)),
        "scalar": np.float64(2.5),
    }
    write_log(tmp_path / "log.npz", log)
    with np.load(tmp_path / "log.npz") as back:
        assert back.files == list(log)
        for key, value in log.items():
            np.testing.assert_array_equal(back[key], value, err_msg=key)
            assert back[key].dtype == np.asarray(value).dtype


def test_release_hands_back_pages_and_keeps_what_was_written(tmp_path):
    scratch = logstore.Scratch(64 * logstore.PAGE, tmp_path)
    a = scratch.array((32 * logstore.PAGE // 8,))
    b = scratch.array((3, 4), np.int64)
    a[:] = np.arange(len(a))
    b[:] = 7
    scratch.release()
    logstore.release_pages([a[5:9], np.zeros(3)])  # arrays in memory are left alone
    np.testing.assert_array_equal(a, np.arange(len(a)))
    assert (b == 7).all() and b.ctypes.data % logstore.PAGE == 0
    with pytest.raises(ValueError, match="no room"):
        scratch.array((64 * logstore.PAGE,))
