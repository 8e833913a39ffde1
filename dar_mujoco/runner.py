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

from . import analytic, kernels
from .controllers import create as create_controller
from .controllers.base import Controller, ControllerBase
from .controllers.registry import ControllerError
from .errors import DarError
from .plants import Plant, create_plant
from .reference import Reference, RefSample
from .scenario import Scenario
from .uncertainty import Disturbance, Sensor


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


# Control steps whose references, sensor noise and disturbances are computed in one go: large
# enough that the per-block numpy work is negligible, small enough to keep memory flat.
BLOCK_STEPS = 4096


class _Log:
    """The log: one row (kernels.LOG_COLUMNS) every `every` control steps, preallocated and
    written by kernels.log_row, from Python or from the compiled loop; a plugin's own extras
    beside it. `times` and `k0` are the current block's control instants and first index."""

    def __init__(self, rows: int, every: int, extras: list[str]) -> None:
        self.buf = np.zeros((rows, kernels.LOG_SIZE))
        self.every, self.count = every, 0
        self.extras = extras  # built-in extras kept (columns of buf)
        self.plugin: dict[str, list[np.ndarray]] = {}
        self.times, self.k0 = np.zeros(0), 0

    def arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for key, (col, shape) in kernels.LOG_COLUMNS.items():
            if key in kernels.LOG_EXTRAS and key not in self.extras:
                continue
            width = int(np.prod(shape)) if shape else 1
            block = self.buf[: self.count, col : col + width]
            out[key] = block.reshape((self.count, *shape)).copy()
        rows = min([self.count, *(len(v) for v in self.plugin.values())])
        out.update({k: np.stack(v[:rows]) for k, v in self.plugin.items()})
        return out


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
    sensor, ctl_rng = random_streams(scenario)
    disturbance = Disturbance(scenario.disturbance, 1)
    q0, dq0 = initial_state(scenario, reference)
    plant_obj.reset(q0, dq0)
    steps = tm.control_steps
    times = np.arange(steps) * tm.control_period
    _reset_controller(ctl, ctl_name, scenario, reference, q0, dq0, ctl_rng)
    # Built-in controllers: one compiled call per step; any other: compute(), then the same
    # actuator kernel.
    compiled = isinstance(ctl, ControllerBase)
    step = ctl.step if compiled else None

    q, dq, pose, ctrl = plant_obj.state_views()
    u = np.zeros((1, 4))
    io = kernels.loop_io(1, scenario.actuator.deadzone, scenario.actuator.saturation)
    limit, log_every, sub = scenario.grasp.violation_limit, tm.log_every, tm.substeps
    builtin = list(ctl.extras()) if compiled else []
    log = _Log(-(-steps // log_every), log_every, builtin)
    outputs = _law_outputs(ctl)
    status, reason = "ok", ""
    failure: list[str] = []  # what a plugin raised, if it did
    offsets = np.arange(sub) * tm.timestep
    grasp_k = grasp_step(scenario)
    bar = _progress(steps, ctl_name, plant_obj.name) if progress else None
    start = time.perf_counter()
    k = 0
    try:
        for b0 in range(0, steps, BLOCK_STEPS):
            b1 = min(b0 + BLOCK_STEPS, steps)
            refs = reference(times[b0:b1])
            rows = ctl.reference_rows(refs) if compiled else None
            noise_q, noise_dq = sensor.block(b1 - b0) if sensor.active else (None, None)
            joint, payload = disturbance.tables((times[b0:b1, None] + offsets).ravel())
            log.times, log.k0 = times[b0:b1], b0
            k = b0
            while k < b1:
                j = k - b0
                t = float(times[k])
                if not plant_obj.grasped and k >= grasp_k:
                    plant_obj.grasp()
                qm, dqm = (q, dq) if noise_q is None else (q + noise_q[j], dq + noise_dq[j])
                if compiled:
                    code = step(qm, dqm, rows, j, u, io, ctrl)
                else:
                    code = _plugin_step(ctl, t, qm, dqm, _sample(refs, j), u, io, ctrl, failure)
                if code != kernels.OK:
                    status, reason = "diverged", _reason(code, t, plant_obj, failure)
                    break
                joint_j = None if joint is None else joint[j * sub : (j + 1) * sub]
                if k % log_every == 0:
                    dist = _NO_DIST if joint_j is None else joint_j[0, 0]
                    force, violation = plant_obj.grasp_force[0], plant_obj.violation()
                    kernels.log_row(
                        log.buf, k // log_every, t, q, dq, u, ctrl, dist, pose, force, violation, *outputs
                    )
                    if not compiled:
                        for name, value in ctl.extras().items():
                            log.plugin.setdefault(name, []).append(np.asarray(value)[0].copy())
                    log.count = k // log_every + 1
                plant_obj.advance(t, joint_j, None if payload is None else payload[j * sub : (j + 1) * sub])
                if (problem := plant_obj.problem(t)) is not None:
                    status, reason = "diverged", problem
                    break
                if plant_obj.grasped and (violation := plant_obj.violation()) > limit:
                    status, reason = "diverged", _torn(violation, t, limit)
                    break
                k += 1
                # Up to the block's end (and not past the grasp), the plant may run the law, the
                # log and its physics in one compiled loop: the same results as step by step.
                end = min(b1, grasp_k if k <= grasp_k else b1)
                if compiled and end > k:
                    done = plant_obj.run_compiled(
                        ctl, rows, k - b0, end - k, u, io, joint, payload, (noise_q, noise_dq), log
                    )
                    if done is not None:
                        count, verdict, residual = done
                        k += count
                        log.count = -(-k // log_every)
                        if verdict != kernels.OK:
                            if verdict in (kernels.GRASP_TORN, kernels.MUJOCO_WARNING):
                                k -= 1  # that step ran; its physics went wrong (as step by step)
                            t = float(times[k])
                            status = "diverged"
                            if verdict == kernels.GRASP_TORN:
                                reason = _torn(residual, t, limit)
                            elif verdict == kernels.MUJOCO_WARNING:
                                reason = plant_obj.problem(t)
                            else:
                                reason = _reason(verdict, t, plant_obj, failure)
                            break
                if bar is not None:
                    bar.update(k - bar.n)
            if status != "ok":
                break
    except KeyboardInterrupt:
        status, reason = "interrupted", f"interrupted at t = {float(times[min(k, steps - 1)]):.6g} s"
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - start
    arrays = _derived(log.arrays(), reference, scenario) if log.count else {}
    result = RunResult(scenario, ctl_name, plant_obj.name, arrays, status=status, reason=reason)
    simulated = steps * tm.control_period if status == "ok" else float(times[min(k, steps - 1)])
    acted = io[0, kernels.IO_COUNT]
    result.metrics = compute_metrics(
        result,
        chattering_index=float(io[0, kernels.IO_CHATTER]) / max(acted - 1, 1),
        wall_time=wall,
        simulated_time=simulated,
    )
    return result


_NO_DIST = np.zeros(0)


def _law_outputs(ctl) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s, w_norm, network_output) arrays a built-in law writes (zeros where it has none)."""
    extras = ctl._extras if isinstance(ctl, ControllerBase) else {}
    return (
        extras.get("s", np.zeros((1, 4))),
        extras.get("w_norm", np.zeros(1)),
        extras.get("network_output", np.zeros((1, 4))),
    )


def _plugin_step(ctl: Controller, t: float, qm, dqm, ref: RefSample, u, io, ctrl, failure: list) -> int:
    """A Controller-protocol object's command into u, then the actuator kernel."""
    try:
        out = np.asarray(ctl.compute(t, np.array(qm), np.array(dqm), ref), dtype=float)
        extras = ctl.extras()
    except (KeyboardInterrupt, DarError):
        raise
    except Exception as exc:  # a plugin's own failure ends its run, keeping what was simulated
        failure.append(_short(exc))
        return PLUGIN_RAISED
    if out.shape != u.shape or not np.all(np.isfinite(out)):
        return kernels.BAD_COMMAND
    if any(not np.all(np.isfinite(v)) for v in extras.values()):
        return kernels.BAD_COMMAND
    u[:] = out
    return kernels.actuate(u, io, ctrl)


PLUGIN_RAISED = 9


def _short(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text[:200]}" if text else type(exc).__name__


def random_streams(scenario: Scenario) -> tuple[Sensor, np.random.Generator]:
    """The run's sensor (its noise streams) and the controller's generator, drawn in that order
    from one generator seeded by scenario.seed: the one derivation a single run and a batch share."""
    rng = np.random.default_rng(scenario.seed)
    sensor = Sensor(scenario.sensor, np.random.default_rng(rng.integers(2**63)))
    return sensor, np.random.default_rng(rng.integers(2**63))


def grasp_step(scenario: Scenario) -> int:
    """The first control step at or after the grasp time (where the welds switch on)."""
    return int(np.ceil((scenario.grasp_time - 1e-12) / scenario.time.control_period))


def _reset_controller(
    ctl: Controller, name: str, scenario: Scenario, reference: Reference, q0, dq0, rng
) -> None:
    """ctl.reset for len(q0) simulations of the scenario's controller side; a plugin's own
    exception becomes a one-line ControllerError."""
    tm = scenario.time
    try:
        ctl.reset(
            n=len(q0),
            nominal=scenario.nominal,
            settings=scenario.controller,
            control_period=tm.control_period,
            q0=q0,
            dq0=dq0,
            reference=reference,
            duration=tm.duration,
            rng=rng,
        )
    except (KeyboardInterrupt, DarError):
        raise
    except Exception as exc:
        raise ControllerError(f"controller {name}: reset failed: {_short(exc)}") from exc


def _torn(violation: float, t: float, limit: float) -> str:
    return (
        f"grasp constraint violated by {violation:.3g} m at t = {t:.6g} s (grasp.violation_limit = {limit} m)"
    )


def law_reason(code: int, t: float) -> str:
    """Why a run stopped when its law reported code (kernels.BAD_STATE or BAD_COMMAND) at t."""
    if code == kernels.BAD_STATE:
        return f"non-finite state at t = {t:.6g} s"
    return f"non-finite or misshapen torque, or non-finite controller state, at t = {t:.6g} s"


def _reason(code: int, t: float, plant: Plant, failure: list) -> str:
    if code == PLUGIN_RAISED:
        return f"the controller raised {failure[0] if failure else 'an error'} at t = {t:.6g} s"
    if code == kernels.BAD_STATE and (problem := plant.problem(t)) is not None:
        return problem
    return law_reason(code, t)


def _derived(
    log: dict[str, np.ndarray], reference: Reference, scenario: Scenario, ref: RefSample | None = None
) -> dict[str, np.ndarray]:
    """The log's columns computed from the logged state after the run, all rows at once; ref:
    the reference at log["t"] when the caller has it already."""
    ref = reference(log["t"]) if ref is None else ref
    out = dict(log)
    out.update(
        q_ref=ref.q,
        dq_ref=ref.dq,
        e=log["q"] - ref.q,
        payload_ref=ref.payload,
        tips=analytic.tip_positions(log["q"], scenario.robot),
        tips_ref=ref.tips,
        mu_required=analytic.friction_required(log["grasp_force"].reshape(-1, 4), scenario.robot),
        phase=ref.phase,
    )
    order = ["t", "q", "dq", "q_ref", "dq_ref", "e", "u_cmd", "u_applied", "disturbance", "payload"]
    order += ["payload_ref", "tips", "tips_ref", "grasp_force", "mu_required", "phase", "grasp_violation"]
    return {key: out[key] for key in order + [k for k in out if k not in order]}


def _progress(total: int, controller: str, plant: str):
    from tqdm import tqdm

    # delay: shown only for runs longer than a couple of seconds; disable=None: only on a terminal
    return tqdm(
        total=total, desc=f"{controller} on {plant}", unit="step", delay=2.0, disable=None, leave=False
    )
