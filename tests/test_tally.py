"""The loop's per-step accounting (dar_mujoco.core.tally) and the metrics read from it: every
step counts whatever log_every is, and row k's grasp force is that of step k's own physics."""

import mujoco
import numpy as np
import pytest

from dar_mujoco import formulas
from dar_mujoco.core.layouts import LOG, TALLY
from dar_mujoco.core.tally import fresh_tally, tally_grasp, tally_state
from dar_mujoco.loop.driver import initial_state
from dar_mujoco.loop.plants import MujocoPlant
from dar_mujoco.loop.reference import Reference
from dar_mujoco.loop.runner import simulate
from dar_mujoco.loop.scenario import load_scenario, with_overrides
from dar_mujoco.params import RobotParams
from dar_mujoco.robot import analytic

FAST = ["time.timestep=5e-4", "time.control_period=5e-4", "time.duration=2.6"]
# metrics read from the logged rows (geometry), which the decimation may change
FROM_ROWS = {"payload_path_error_max", "payload_path_error_rms", "payload_tracking_error_max"}
FROM_ROWS |= {"obstacle_clearance"}
TIMING = {"wall_time_s", "real_time_factor", "load_time_s"}


def fast(name="paper", *extra):
    return with_overrides(load_scenario(name), [*FAST, *extra])


@pytest.fixture(scope="module")
def every_step():
    """The paper's sign(s) DSC, logged at every step: the grasp chatters with period 2."""
    return simulate(fast("paper", "time.log_every=1"), "dsc", "mujoco")


@pytest.mark.parametrize("name", ["paper", "grasp-aware"])
@pytest.mark.parametrize("controller", ["dsc", "rbfn-dsc"])
def test_metrics_do_not_depend_on_log_every(name, controller):
    one = simulate(fast(name, "time.log_every=1"), controller, "mujoco").metrics
    ten = simulate(fast(name, "time.log_every=10"), controller, "mujoco").metrics
    assert one["status"] == ten["status"] == "ok"
    for key, value in one.items():
        if key not in TIMING | FROM_ROWS:
            assert ten[key] == value, key
    assert one["phases"]["carry"]["steps"] > 0 and "grasp_hold_fraction" in one["phases"]["carry"]


def test_a_row_holds_the_grasp_force_of_its_own_step(every_step):
    """Replayed from Python with the logged torques: before step k's physics, the welds' own
    efc_force for state k under command u_k (mj_forward) is the force row k holds."""
    sc, log = every_step.scenario, every_step.log
    reference = Reference(sc.reference, sc.nominal)
    plant = MujocoPlant(sc, reference)
    plant.reset(*initial_state(sc, reference))
    m, d, ix = plant.model, plant.data, plant.ix
    q, _, pose, ctrl = plant.state_views()
    grasp_k, rows = sc.grasp_step, len(log["t"])
    checked = []
    for k in range(rows - 1):
        if k == grasp_k:
            plant.grasp()
        ctrl[0] = log["u_applied"][k]
        np.testing.assert_array_equal(q[0], log["q"][k])  # the replay is the run
        if k > grasp_k + 5 and k % 7 == 0:
            mujoco.mj_forward(m, d)
            tip = np.zeros(4)
            for g, weld in enumerate(ix.welds):
                rows_of = np.flatnonzero(
                    (d.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY) & (d.efc_id == weld)
                )
                tip[2 * g : 2 * g + 2] = d.efc_force[rows_of[:2]]  # on body1, the tip, in the world
            yaw = pose[0, 2]
            expected = formulas.grasp_from_tip_force_entries(*tip, np.cos(yaw), np.sin(yaw))
            got = log["grasp_force"][k].ravel()
            np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6 * np.abs(expected).max())
            checked.append(np.abs(log["grasp_force"][k - 1].ravel() - expected).max())
        plant.advance(float(log["t"][k]), None, None)
    assert len(checked) > 10
    assert max(checked) > 50.0  # the row before differs by far more: the test can tell a lag


def test_the_log_keeps_each_interval_s_envelope(every_step):
    every = 10
    ten = simulate(fast("paper", f"time.log_every={every}"), "dsc", "mujoco")
    squeeze = every_step.log["grasp_force"][:, :, 0]
    required = every_step.log["mu_required"]
    for r in range(len(ten.log["t"])):
        span = slice(r * every, (r + 1) * every)
        np.testing.assert_array_equal(ten.log["squeeze_envelope"][r, :, 0], squeeze[span].min(axis=0))
        np.testing.assert_array_equal(ten.log["squeeze_envelope"][r, :, 1], squeeze[span].max(axis=0))
        np.testing.assert_allclose(ten.log["mu_required_envelope"][r, :, 0], required[span].min(axis=0))
        np.testing.assert_allclose(ten.log["mu_required_envelope"][r, :, 1], required[span].max(axis=0))
    np.testing.assert_array_equal(ten.log["grasp_force"], every_step.log["grasp_force"][::every])
    # the decimated rows alone miss the extremes that the envelope keeps
    carry = ten.log["phase"] == 1
    assert ten.log["squeeze_envelope"][carry, :, 1].max() > ten.log["grasp_force"][carry, :, 0].max() + 1.0


def test_grasp_metrics_count_every_step(every_step):
    m, log = every_step.metrics, every_step.log
    sc = every_step.scenario
    held = (log["phase"] == 1) & sc.grasped_at(log["t"])
    margin = analytic.friction_margin(log["grasp_force"][held].reshape(-1, 4), sc.robot)
    holds = np.all(formulas.cone_holds(margin), axis=1)
    assert m["grasp_hold_fraction"] == pytest.approx(holds.mean(), abs=1e-15)
    assert m["squeeze_min"] == log["grasp_force"][held, :, 0].min()
    assert m["squeeze_max"] == log["grasp_force"][held, :, 0].max()
    assert m["friction_margin_min"] == pytest.approx(margin.min(), abs=1e-15)
    assert m["squeeze_min"] < 0 < m["squeeze_max"]  # sign(s) pulls and pushes in turn


def test_a_grasp_on_the_cone_does_not_hold_and_one_inside_does():
    params = RobotParams()
    acc = np.array([[0.3, -0.7], [-1.0, 0.2], [0.0, 0.0]])
    on = analytic.friction_margin(analytic.grasp_forces(acc, params), params)
    inside = analytic.friction_margin(analytic.grasp_forces(acc, params, margin=1.3), params)
    # eq. 8/10 put the grasp that does not push (F = squeeze) exactly on the cone
    np.testing.assert_allclose(on.min(axis=1), 1.0, rtol=1e-14)
    assert not formulas.cone_holds(on).all(axis=1).any()  # eq. 6 is strict: rounding cannot make it hold
    assert formulas.cone_holds(inside).all()
    assert formulas.cone_holds(1.0 + 10 * formulas.CONE_RTOL) and not formulas.cone_holds(1.0 + 1e-12)


def test_the_paper_plant_puts_the_ideal_grasp_on_the_cone():
    m = simulate(fast("paper-consistent"), "dsc", "paper").metrics
    assert m["grasp_hold_fraction"] == 0.0
    assert m["friction_margin_min"] == pytest.approx(1.0, abs=1e-12)


def test_settle_times_are_the_last_exceedance_in_the_reach():
    tally = fresh_tally(1)[0]
    times = np.arange(0, 1.0, 0.01)
    for t in times:
        e = np.array([0.2 * np.exp(-10 * t), 0.05, 0.0, 0.2 if t < 0.5 else 0.0])
        tally_state(tally, t, 0.0, e, np.zeros(4), np.zeros(4))
    last = TALLY.view(tally, "settle")
    # joint 1: 0.2 e^-10t drops below 0.1 after ln 2 / 10 = 0.069 s, below 0.01 after 0.30 s
    assert last[0, 0] == pytest.approx(0.06) and last[1, 0] == pytest.approx(0.29)
    assert last[0, 1] == -1.0 and last[1, 1] == pytest.approx(0.99)  # never above 0.1; always above 0.01
    assert last[0, 3] == pytest.approx(0.49)
    from dar_mujoco.loop.metrics import _settle_times

    settle = _settle_times(tally)
    assert settle["0.1"][1] == 0.0 and settle["0.01"][1] is None  # never exceeded; never settled
    assert settle["0.1"][2] == 0.0 and settle["0.1"][3] == pytest.approx(0.49)


def test_tally_grasp_counts_the_cone_as_the_numpy_rule():
    rng = np.random.default_rng(3)
    params = RobotParams()
    mu, weight = params.friction_coefficient, params.payload_weight_share
    forces = rng.normal(0, 40, (500, 4)) + np.array([40.0, 0.0, 40.0, 0.0])
    tally, row = fresh_tally(1)[0], np.zeros(LOG.size)
    for k, f in enumerate(forces):
        tally_grasp(tally, row, k == 0, 0.1 * k, 1.0, True, f, mu, np.full(2, weight))
    holds = np.all(formulas.cone_holds(analytic.friction_margin(forces, params)), axis=1)
    assert TALLY.view(tally, "held")[1] == holds.sum() and TALLY.view(tally, "grasp_steps")[1] == 500
    assert TALLY.view(tally, "first_slip")[1] == pytest.approx(0.1 * np.flatnonzero(~holds)[0])
    assert TALLY.view(tally, "squeeze_min")[1] == forces[:, [0, 2]].min()
