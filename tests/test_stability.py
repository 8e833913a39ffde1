"""dar_mujoco.loop.stability: the M-weighted surface's Lyapunov rate along a run."""

import numpy as np
import pytest

from dar_mujoco.loop.runner import simulate
from dar_mujoco.loop.scenario import load_scenario, with_overrides
from dar_mujoco.loop.stability import dominance, surface_rates
from dar_mujoco.params import RobotParams

REACH = ["time.duration=0.3", "time.log_every=1"]


def test_the_rate_is_the_measured_rate_of_the_surface_energy_under_dsc():
    # DSC on its own model (the paper plant, nominal = true): d/dt (s^T M s / 2) is the rate,
    # measured here by central differences over the reach's transient from the printed theta(0)
    sc = with_overrides(
        load_scenario("paper"), [*REACH, "controller.switching=sat", "controller.boundary_layer=0.5"]
    )
    r = simulate(sc, "dsc", "paper")
    x, t = surface_rates(r), r.log["t"]
    measured = np.gradient(x["energy"], t)
    window = (t > 0.001) & (t < 0.02)  # while s is large: its dynamics, not the loop's rounding
    rel = np.abs(measured[window] - x["rate"][window]) / np.abs(x["rate"][window])
    assert np.median(rel) < 0.1
    assert np.all(x["rate"][window] < 0) and x["energy"][window][-1] < 1e-2 * x["energy"][window][0]


@pytest.mark.parametrize("controller", ["dsc", "rbfn-dsc"])
def test_the_remaining_rate_is_negative_at_every_step_of_the_reach(controller):
    r = simulate(
        with_overrides(load_scenario("paper"), ["time.duration=2.0", "time.log_every=1"]), controller
    )
    x = surface_rates(r)
    assert np.all(x["rate"] <= 0) and x["dominance"].min() > 0
    assert np.abs(r.log["dq"]).max() > 30  # rad/s: a fast transient, not a trivial one


def test_dominance_fails_at_a_fast_enough_elbow_and_holds_at_rest():
    p, c3 = RobotParams(), np.full(4, 152.0)
    q = np.array([0.0, np.pi / 4, 0.0, np.pi / 4])
    assert dominance(q, np.zeros(4), p, c3) > 0
    fast = np.array([0.0, 1e4, 0.0, 1e4])  # rad/s at the elbows: M_dot / 2 outweighs c3 M
    assert dominance(q, fast, p, c3) < 0 and dominance(q, -fast, p, c3) < 0


def test_a_law_without_a_surface_is_refused():
    r = simulate(with_overrides(load_scenario("paper"), ["time.duration=0.01"]), "pd")
    with pytest.raises(ValueError, match="logs no sliding surface"):
        surface_rates(r)
