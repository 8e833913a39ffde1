"""The batch: N perturbed runs at once give what the same N runs give one at a time, bit for bit."""

import numpy as np
import pytest

from dar_mujoco.loop.batch import BatchError, simulate_batch
from dar_mujoco.loop.runner import simulate
from dar_mujoco.loop.scenario import load_scenario, with_overrides

COARSE = ["time.timestep=5e-4", "time.control_period=5e-4", "time.duration=2.3", "time.log_every=2"]
TIMING = ("wall_time_s", "real_time_factor", "load_time_s")


def perturbed(base="uncertain"):
    """Three plants that differ only on the plant's side of the loop."""
    common = [*COARSE, "disturbance.start=2.05", "disturbance.end=2.25"]
    return [
        with_overrides(load_scenario(base), [*common, "seed=1"]),
        with_overrides(
            load_scenario(base), [*common, "seed=2", "robot.payload_mass=2.5", "disturbance.amplitude=4"]
        ),
        with_overrides(
            load_scenario(base),
            [*common, "seed=3", "actuator.deadzone=1", "robot.link_mass=[2.2,1.9,2.1,1.8]"],
        ),
    ]


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("controller", ["dsc", "rbfn-dsc"])
def test_a_batch_gives_bit_for_bit_the_single_runs(controller, threads):
    scenarios = perturbed()
    batch = simulate_batch(scenarios, controller, threads=threads)
    for sc, got in zip(scenarios, batch, strict=True):
        alone = simulate(sc, controller, "mujoco")
        assert got.status == alone.status == "ok", (got.reason, alone.reason)
        assert got.log.keys() == alone.log.keys()
        for key, value in alone.log.items():
            np.testing.assert_array_equal(got.log[key], value, err_msg=key)
        for key, value in alone.metrics.items():
            if key not in TIMING:
                assert got.metrics[key] == value, key
    # and the plants did differ
    assert not np.array_equal(batch[0].log["q"], batch[1].log["q"])


def test_substeps_and_a_payload_force_give_the_single_runs_too():
    """Two physics steps a control period, each with its own row of the disturbance tables: a
    joint sine in one simulation, a force on the payload in another, none in the third."""
    timing = ["time.timestep=2.5e-4", "time.control_period=5e-4", "time.duration=2.3", "time.log_every=2"]
    window = ["disturbance.start=1.9", "disturbance.end=2.3", "disturbance.frequency=7"]
    base = with_overrides(load_scenario("uncertain"), [*timing, *window])
    scenarios = [
        with_overrides(base, ["seed=4", "disturbance.kind=sine", "disturbance.amplitude=6"]),
        with_overrides(base, ["seed=5", "disturbance.kind=payload-sine", "disturbance.amplitude=20"]),
        with_overrides(base, ["seed=6", "disturbance.kind=none", "robot.payload_mass=2"]),
    ]
    assert scenarios[0].time.substeps == 2
    for sc, got in zip(scenarios, simulate_batch(scenarios, "dsc", threads=2), strict=True):
        alone = simulate(sc, "dsc", "mujoco")
        assert got.status == alone.status == "ok", (got.reason, alone.reason)
        for key, value in alone.log.items():
            np.testing.assert_array_equal(got.log[key], value, err_msg=key)


def test_one_diverging_simulation_stops_alone():
    scenarios = perturbed()
    scenarios[1] = with_overrides(
        scenarios[1], ["disturbance.kind=step", "disturbance.amplitude=1e12", "disturbance.start=0.1"]
    )
    results = simulate_batch(scenarios, "pd")
    assert [r.status for r in results] == ["ok", "diverged", "ok"]
    assert "at t = 0.1" in results[1].reason and results[1].log["t"][-1] <= 0.1 + 1e-9
    alone = simulate(scenarios[2], "pd", "mujoco")
    np.testing.assert_array_equal(results[2].log["q"], alone.log["q"])


def test_failures_in_a_batch_stop_where_and_as_they_stop_alone():
    """A MuJoCo warning (from a huge disturbance) and a torn grasp (a tiny limit), each at the
    same step, with the same log and the same words as the run alone."""
    scenarios = perturbed()
    scenarios[1] = with_overrides(
        scenarios[1], ["disturbance.kind=step", "disturbance.amplitude=1e12", "disturbance.start=0.1"]
    )
    scenarios[2] = with_overrides(scenarios[2], ["grasp.violation_limit=1e-6"])
    results = simulate_batch(scenarios, "pd", threads=2)
    for sc, got in zip(scenarios[1:], results[1:], strict=True):
        alone = simulate(sc, "pd", "mujoco")
        assert got.status == alone.status == "diverged"
        assert alone.reason.startswith(got.reason), (got.reason, alone.reason)
        for key, value in alone.log.items():
            np.testing.assert_array_equal(got.log[key], value, err_msg=key)
    assert results[1].reason.startswith("MuJoCo warning BADQACC at t = 0.1 s")
    assert results[2].reason.startswith("grasp constraint violated")
    assert results[0].status == "ok"


def test_segments_cut_at_the_grasp_and_every_segment_steps():
    from dar_mujoco.loop.batch import BatchPlant
    from dar_mujoco.loop.driver import segments

    size = BatchPlant.segment_steps
    assert segments(0, 100, 40, size) == [(0, 40), (40, 100)]
    assert segments(0, 100, 0, size) == [(0, 100)]
    assert segments(4096, 5000, 400, size) == [(4096, 4096 + size), (4096 + size, 5000)]
    cuts = segments(0, 3 * size + 7, size + 3, size)
    assert cuts[0] == (0, size) and cuts[1] == (size, size + 3)
    assert (
        all(b == c for (_, b), (c, _) in zip(cuts[:-1], cuts[1:], strict=True))
        and cuts[-1][1] == 3 * size + 7
    )


def test_without_the_compiled_batch_the_scenarios_run_alone(monkeypatch, caplog):
    from dar_mujoco.core import native

    scenarios = perturbed()[:2]
    monkeypatch.setattr(native, "problem", lambda: "a build without libmujoco (test)")
    with caplog.at_level("WARNING"):
        results = simulate_batch(scenarios, "dsc", keep_logs=False)
    assert "one simulation at a time: a build without libmujoco (test)" in caplog.text
    for sc, got in zip(scenarios, results, strict=True):
        alone = simulate(sc, "dsc", "mujoco")
        assert got.log == {} and got.status == alone.status == "ok"
        assert {k: v for k, v in got.metrics.items() if k not in TIMING} == {
            k: v for k, v in alone.metrics.items() if k not in TIMING
        }


def test_scenarios_that_cannot_share_a_batch_are_refused():
    a = with_overrides(load_scenario("paper-consistent"), COARSE)
    b = with_overrides(a, ["controller.c2=100"])
    with pytest.raises(BatchError, match="scenario 1 differs"):
        simulate_batch([a, b], "dsc")
