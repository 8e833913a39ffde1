"""The closed loop: reference -> sensor -> controller -> actuator -> plant -> log.

`simulate` runs one scenario under one controller on one plant and returns a RunResult with
the decimated log and the metrics. A run that goes wrong (non-finite state, torque or
controller state, a MuJoCo warning, a grasp stretched past grasp.violation_limit) stops at
the first bad control step with status "diverged"; Ctrl-C stops it with status
"interrupted". Both keep the log up to that step.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import analytic
from .controllers import create as create_controller
from .controllers.base import Controller
from .plants import Plant, create_plant
from .reference import Reference, RefSample
from .scenario import Scenario
from .uncertainty import Disturbance, Sensor, apply_actuator


@dataclass
class RunResult:
    """One run: what was asked, what happened (log, metrics), and how it ended."""

    scenario: Scenario
    controller: str
    plant: str
    log: dict[str, np.ndarray]
    metrics: dict[str, Any] = field(default_factory=dict)
    status: str = "ok"
    reason: str = ""

    @classmethod
    def load(cls, folder) -> RunResult:
        """Read a run directory written by `dar run` (RunDirError when incomplete or corrupt)."""
        from .experiments import load_run

        return load_run(folder)


def initial_state(scenario: Scenario, reference: Reference) -> tuple[np.ndarray, np.ndarray]:
    """theta(0), theta_d(0) as (1, 4): the scenario's, or the reference's start."""
    init = scenario.initial
    q0 = reference(0.0).q if isinstance(init.theta, str) else np.asarray(init.theta)
    return np.asarray(q0, dtype=float)[None, :], np.asarray(init.dtheta, dtype=float)[None, :]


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


def _sample(all_refs: RefSample, k: int) -> RefSample:
    return RefSample(**{f.name: getattr(all_refs, f.name)[k] for f in dataclasses.fields(RefSample)})


class _Log:
    """Rows appended every log_every control steps, stacked at the end."""

    def __init__(self) -> None:
        self.rows: dict[str, list[np.ndarray]] = {}

    def add(self, **values: Any) -> None:
        for key, value in values.items():
            self.rows.setdefault(key, []).append(np.asarray(value))

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.stack(v) for k, v in self.rows.items()}


def _grasp_columns(force: np.ndarray, params) -> tuple[np.ndarray, np.ndarray]:
    """(2, 2) [[N1, T1], [N2, T2]] and mu_required (2,) from F (4,)."""
    return force.reshape(2, 2), analytic.friction_required(force, params)


def simulate(
    scenario: Scenario,
    controller: str | Controller,
    plant: str | Plant = "mujoco",
    *,
    progress: bool = False,
) -> RunResult:
    """Run the scenario's protocol once; see the module docstring for how a run ends."""
    from .metrics import compute_metrics

    reference = Reference(scenario.reference, scenario.nominal)
    ctl = create_controller(controller) if isinstance(controller, str) else controller
    ctl_name = controller if isinstance(controller, str) else getattr(ctl, "name", type(ctl).__name__)
    plant_obj = create_plant(plant, scenario, reference) if isinstance(plant, str) else plant
    tm = scenario.time
    rng = np.random.default_rng(scenario.seed)
    sensor = Sensor(scenario.sensor, np.random.default_rng(rng.integers(2**63)))
    disturbance = Disturbance(scenario.disturbance, 1)
    q0, dq0 = initial_state(scenario, reference)
    plant_obj.reset(q0, dq0)
    steps = tm.control_steps
    times = np.arange(steps) * tm.control_period
    refs = reference(times)
    ctl.reset(
        n=1,
        nominal=scenario.nominal,
        settings=scenario.controller,
        control_period=tm.control_period,
        q0=q0,
        dq0=dq0,
        reference=reference,
        duration=tm.duration,
        rng=np.random.default_rng(rng.integers(2**63)),
    )

    log, status, reason = _Log(), "ok", ""
    chatter_sum, chatter_count, u_prev = 0.0, 0, None
    grasp_time = scenario.grasp_time
    bar = _progress(steps, ctl_name, plant_obj.name) if progress else None
    start = time.perf_counter()
    k = 0
    try:
        for k in range(steps):
            t = float(times[k])
            if not plant_obj.grasped and t >= grasp_time - 1e-12:
                plant_obj.grasp()
            q, dq = plant_obj.q, plant_obj.dq
            if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
                status, reason = "diverged", f"non-finite state at t = {t:.6g} s"
                break
            ref = _sample(refs, k)
            qm, dqm = sensor.measure(q, dq)
            u_cmd = np.asarray(ctl.compute(t, qm, dqm, ref), dtype=float)
            extras = ctl.extras()
            if u_cmd.shape != (1, 4) or not np.all(np.isfinite(u_cmd)):
                status, reason = (
                    "diverged",
                    f"non-finite or misshapen torque from the controller at t = {t:.6g} s",
                )
                break
            bad = [name for name, v in extras.items() if not np.all(np.isfinite(v))]
            if bad:
                status, reason = "diverged", f"controller state {bad[0]} not finite at t = {t:.6g} s"
                break
            u_app = apply_actuator(u_cmd, scenario.actuator)
            if u_prev is not None:
                chatter_sum += float(np.abs(u_cmd - u_prev).mean())
                chatter_count += 1
            u_prev = u_cmd
            if k % tm.log_every == 0:
                normal_tangential, mu_req = _grasp_columns(plant_obj.grasp_force[0], scenario.robot)
                log.add(
                    t=t,
                    q=q[0],
                    dq=dq[0],
                    q_ref=ref.q,
                    dq_ref=ref.dq,
                    e=q[0] - ref.q,
                    u_cmd=u_cmd[0],
                    u_applied=u_app[0],
                    disturbance=disturbance.joint_torque(t)[0],
                    payload=plant_obj.payload_pose[0],
                    payload_ref=ref.payload,
                    tips=plant_obj.tips[0],
                    tips_ref=ref.tips,
                    grasp_force=normal_tangential,
                    mu_required=mu_req,
                    phase=ref.phase,
                    grasp_violation=plant_obj.grasp_violation[0],
                    **{name: np.asarray(v)[0] for name, v in extras.items()},
                )
            for j in range(tm.substeps):
                plant_obj.step(t + j * tm.timestep, u_app, disturbance)
            problem = plant_obj.problem()
            if (
                problem is None
                and plant_obj.grasped
                and plant_obj.grasp_violation[0] > scenario.grasp.violation_limit
            ):
                problem = (
                    f"grasp constraint violated by {plant_obj.grasp_violation[0]:.3g} m at t = {t:.6g} s "
                    f"(grasp.violation_limit = {scenario.grasp.violation_limit} m)"
                )
            if problem is not None:
                status, reason = "diverged", problem
                break
            if bar is not None:
                bar.update(1)
    except KeyboardInterrupt:
        status, reason = "interrupted", f"interrupted at t = {float(times[k]):.6g} s"
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - start
    arrays = log.arrays() if log.rows else {}
    result = RunResult(scenario, ctl_name, plant_obj.name, arrays, status=status, reason=reason)
    simulated = float(times[k]) + tm.control_period if status == "ok" else float(times[k])
    result.metrics = compute_metrics(
        result,
        chattering_index=chatter_sum / max(chatter_count, 1),
        wall_time=wall,
        simulated_time=simulated,
    )
    return result


def _progress(total: int, controller: str, plant: str):
    from tqdm import tqdm

    # delay: shown only for runs longer than a couple of seconds; disable=None: only on a terminal
    return tqdm(
        total=total, desc=f"{controller} on {plant}", unit="step", delay=2.0, disable=None, leave=False
    )
