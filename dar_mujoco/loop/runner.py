"""A single run: one scenario under one controller on one plant, through the one closed loop
(dar_mujoco.loop.driver).

`simulate` returns a RunResult with the decimated log and the metrics. A run that goes wrong
(non-finite state, torque or controller state, a MuJoCo warning, a grasp stretched past
grasp.violation_limit) stops at the first bad control step with status "diverged"; Ctrl-C stops
it with status "interrupted". Both keep the log up to that step.
"""

from __future__ import annotations

import numpy as np

from ..controllers.base import Controller
from ..robot import analytic
from .driver import Loop, drive, initial_state, outcomes
from .plants import Plant, create_plant
from .reference import Reference
from .results import RunResult
from .scenario import Scenario

__all__ = ["RunResult", "initial_error_warning", "initial_state", "simulate"]


def simulate(
    scenario: Scenario,
    controller: str | Controller,
    plant: str | Plant = "mujoco",
    *,
    progress: bool = False,
    scratch_dir=None,
) -> RunResult:
    """Run the scenario's protocol once; see the module docstring for how a run ends.

    Args:
      scenario: the validated scenario (dar_mujoco.loop.scenario.load_scenario).
      controller: a controller's name (`dar controllers`) or an object of the Controller protocol.
      plant: "mujoco", "analytic" or "paper", or a Plant built for this scenario.
      progress: show a progress bar on a terminal for runs longer than a couple of seconds.
      scratch_dir: where a long run's log lives while it is made (a hidden, unlinked file;
        dar_mujoco.loop.logstore), when not in the temporary folder ($TMPDIR).
    """
    reference = Reference(scenario.reference, scenario.nominal)
    plant_obj = create_plant(plant, scenario, reference) if isinstance(plant, str) else plant
    loop = Loop([scenario], controller, reference, scratch_dir=scratch_dir)
    bar = _progress(loop.steps, loop.name, plant_obj.name) if progress else None
    try:
        drive(loop, plant_obj, bar=bar)
    finally:
        if bar is not None:
            bar.close()
    return outcomes(loop, plant_obj.name)[0]


def initial_error_warning(scenario: Scenario, reference: Reference) -> str | None:
    """A warning when theta(0) is off the reference (the `paper` preset's printed theta(0))."""
    q0, _ = initial_state(scenario, reference)
    ref0 = reference(0.0)
    err = q0[0] - ref0.q
    if np.abs(err).max() < 1e-3:
        return None
    tips = analytic.tip_positions(q0[0], scenario.robot)
    return (
        f"theta(0) is {np.abs(err).max():.3f} rad off the reference "
        f"(errors {np.round(err, 3).tolist()} rad): "
        f"it puts the tips at ({tips[0, 0]:.3f}, {tips[0, 1]:.3f}) and ({tips[1, 0]:.3f}, {tips[1, 1]:.3f}), "
        f"not at the reach start ({ref0.tips[0, 0]:.3f}, {ref0.tips[0, 1]:.3f}) and "
        f"({ref0.tips[1, 0]:.3f}, {ref0.tips[1, 1]:.3f}); expect a large transient at t = 0"
    )


def _progress(total: int, controller: str, plant: str):
    from tqdm import tqdm

    # delay: shown only for runs longer than a couple of seconds; disable=None: only on a terminal
    return tqdm(
        total=total, desc=f"{controller} on {plant}", unit="step", delay=2.0, disable=None, leave=False
    )
