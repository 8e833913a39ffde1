"""Many perturbed runs at once: the closed loop over mujoco.batch.Batch, one law call for all.

`simulate_batch(scenarios, controller)` runs N scenarios that differ only on the plant's side
(robot parameters, initial state, disturbance, actuator, sensor noise, seed, grasp limits) as
one batch: N MuJoCo simulations stepped on a thread pool (each on its own MjModel, compiled
from its RobotParams), one call of the compiled law (dar_mujoco.kernels) for all N commands,
the same reference, sensor-noise streams, disturbance tables, grasp activation and log rows as
dar_mujoco.runner.simulate. Each result is bit-identical to running that scenario alone (a
test, at 1 and 2 threads). A simulation that fails stops alone at the same step as alone, and
the rest go on; its reason says what and when as a single run does, except that a MuJoCo
warning is not named (a single run quotes MuJoCo's message, which a batch does not get).

What must be shared (else BatchError): the time settings, the reference, the nominal model and
the controller settings, the grasp time and anchor mode, and with `rbf_centers = "random"` the
seed (the centres are drawn from it).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Sequence

import mujoco
import numpy as np
from mujoco.batch import Batch

from . import kernels
from .controllers import create as create_controller
from .controllers.base import ControllerBase
from .errors import DarError
from .model import Indices, activate_grasp, load_model
from .plants import _block
from .reference import Reference
from .runner import (
    BLOCK_STEPS,
    RunResult,
    _derived,
    _law_outputs,
    _Log,
    _reset_controller,
    _torn,
    grasp_step,
    initial_state,
    law_reason,
    random_streams,
)
from .scenario import Scenario
from .uncertainty import Disturbance

# the scenario sections a batch shares: the controller's side of the loop
SHARED = ("time", "reference", "nominal", "controller")
_WARNINGS = ("mjWARN_BADQACC", "mjWARN_BADQPOS", "mjWARN_BADQVEL", "mjWARN_BADCTRL")


class BatchError(DarError):
    """Scenarios that cannot share one batch, or a batch asked for something it cannot do."""


def shared_key(scenario: Scenario) -> tuple:
    """What the scenarios of one batch must have in common (see the module docstring)."""
    key = tuple(getattr(scenario, name) for name in SHARED)
    key += (scenario.grasp_time, scenario.grasp.anchor)
    if scenario.controller.rbf_centers == "random":
        key += (scenario.seed,)
    return key


class BatchPlant:
    """N MuJoCo simulations of the dual-arm model, simulation i on scenario i's robot."""

    name = "mujoco"

    def __init__(self, scenarios: Sequence[Scenario], *, threads: int = 1):
        self.scenarios = list(scenarios)
        self.n = len(self.scenarios)
        first = self.scenarios[0]
        self.substeps = first.time.substeps
        self.models = []
        compiled: dict[tuple, mujoco.MjModel] = {}
        for sc in self.scenarios:
            key = (sc.robot, sc.task, sc.time.timestep)
            if key not in compiled:  # one compile per distinct robot; copies are 5x cheaper
                model = load_model(sc.robot, sc.task)
                model.opt.timestep = sc.time.timestep
                model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
                compiled[key] = model
            self.models.append(copy.copy(compiled[key]))  # each its own: grasp() writes eq_data
        self.ix = Indices(self.models[0])
        self._default_eq = [m.eq_data.copy() for m in self.models]
        self.batch = Batch(self.models[0], self.n, nthread=threads)
        self.batch.set_models(self.models)
        b, ix = self.batch, self.ix
        qpos, qvel = b.bind("qpos"), b.bind("qvel")
        arm, pay, dof = _slice(ix.arm_qpos), _slice(ix.payload_qpos), _slice(ix.arm_dof)
        self.q, self.dq, self.pose = qpos[:, arm], qvel[:, dof], qpos[:, pay]
        self.ctrl = b.bind("ctrl")[:, _slice(ix.actuators)]
        self.qfrc = b.bind("qfrc_applied")[:, dof]
        self.xfrc = b.bind("xfrc_applied")[:, self.models[0].body("payload").id]
        self.eq_active = b.bind("eq_active")
        self.arm_constraint = b.bind("qfrc_constraint")[:, dof]
        self.geos = np.stack([kernels.geometry(sc.robot) for sc in self.scenarios])
        self.anchors = np.zeros((self.n, 2, 2))
        self.warning_ids = np.array([int(getattr(mujoco.mjtWarning, w)) for w in _WARNINGS])
        self.grasped = False

    def reset(self, q0: np.ndarray, dq0: np.ndarray) -> None:
        """Every simulation at its q0, dq0 (n, 4); payload at rest at the grasp pose; welds off."""
        for model, eq in zip(self.models, self._default_eq, strict=True):
            model.eq_data[:] = eq
        self.batch.set_models(self.models)
        self.batch.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
        self.q[:], self.dq[:] = q0, dq0
        self.eq_active[:, self.ix.welds] = 0.0
        self.batch.forward()
        self.grasped = False

    def grasp(self) -> None:
        """The welds on where each simulation's tips are (model.activate_grasp, as a single run)."""
        data = mujoco.MjData(self.models[0])
        for i, model in enumerate(self.models):
            self.batch.get_data(i, data)
            mujoco.mj_forward(model, data)
            activate_grasp(model, data)
            self.anchors[i] = model.eq_data[self.ix.welds, 0:2]
        self.batch.set_models(self.models)
        self.eq_active[:, self.ix.welds] = 1.0
        self.batch.forward()  # as a single run's mj_forward after activation: the weld rows exist
        self.grasped = True

    def advance(self, alive: np.ndarray | None, joint: np.ndarray | None, payload: np.ndarray | None) -> None:
        """One control period of the simulations `alive` (ids; None: all); joint (substeps, n, 4),
        payload (substeps, n, 3) the disturbance of each physics step, or None."""
        if joint is None and payload is None:
            self.batch.step(alive, nstep=self.substeps)
            return
        for s in range(self.substeps):
            if joint is not None:
                self.qfrc[:] = joint[s]
            if payload is not None:
                self.xfrc[:, 0:2], self.xfrc[:, 5] = payload[s, :, 0:2], payload[s, :, 2]
            self.batch.step(alive)

    def warned(self) -> np.ndarray:
        """(n,) bool: the simulations one of whose warning counters has gone up."""
        return (self.batch.warning[:, self.warning_ids, 1] > 0).any(axis=1)


def _slice(idx: np.ndarray) -> slice:
    view = _block(np.arange(idx.max() + 1), idx)  # checks the addresses are consecutive
    return slice(int(view[0]), int(view[-1]) + 1)


def simulate_batch(
    scenarios: Sequence[Scenario], controller: str, *, threads: int = 1, keep_logs: bool = True
) -> list[RunResult]:
    """Run every scenario as one batch; results in the scenarios' order (see the module docstring).

    keep_logs False drops each result's log after its metrics are computed.
    """
    from .metrics import compute_metrics

    scenarios = list(scenarios)
    if not scenarios:
        raise BatchError("simulate_batch: no scenarios")
    key = shared_key(scenarios[0])
    for i, sc in enumerate(scenarios):
        if shared_key(sc) != key:
            raise BatchError(
                f"scenario {i} differs from scenario 0 in what a batch shares ({', '.join(SHARED)}, the "
                "grasp time and anchor, the seed with random RBF centres); run it in another batch"
            )
    first = scenarios[0]
    n, tm = len(scenarios), first.time
    reference = Reference(first.reference, first.nominal)
    ctl = create_controller(controller)
    if not isinstance(ctl, ControllerBase):
        raise BatchError(f"controller {controller!r}: a batch runs the built-in compiled laws only")
    starts = [initial_state(sc, reference) for sc in scenarios]
    q0 = np.concatenate([s[0] for s in starts])
    dq0 = np.concatenate([s[1] for s in starts])
    streams = [random_streams(sc) for sc in scenarios]
    sensors = [sensor for sensor, _ in streams]
    ctl_rng = streams[0][1]  # one controller: its generator is the first's (shared_key ensures it can be)
    disturbances = [Disturbance(sc.disturbance, 1) for sc in scenarios]
    plant = BatchPlant(scenarios, threads=threads)
    plant.reset(q0, dq0)
    steps = tm.control_steps
    times = np.arange(steps) * tm.control_period
    _reset_controller(ctl, controller, first, reference, q0, dq0, ctl_rng)
    deadzone = np.array([sc.actuator.deadzone for sc in scenarios])
    saturation = np.array([sc.actuator.saturation for sc in scenarios])
    limits = np.array([sc.grasp.violation_limit for sc in scenarios])
    io = kernels.loop_io(n, deadzone, saturation)
    u = np.zeros((n, 4))
    log_every, sub = tm.log_every, tm.substeps
    rows = -(-steps // log_every)
    buf = np.zeros((n, rows, kernels.LOG_SIZE))
    outputs = _law_outputs(ctl)
    status, reason = ["ok"] * n, [""] * n
    stop = np.full(n, steps)  # the step each simulation stopped at
    ran = np.zeros(n, dtype=bool)  # whether that step's law ran (its log row then stands)
    active = np.ones(n, dtype=bool)
    forces, violations = np.zeros((n, 4)), np.zeros(n)
    grasp_k = grasp_step(first)
    offsets = np.arange(sub) * tm.timestep
    no_dist = np.zeros((0, 4))
    start = time.perf_counter()

    def fail(i: int, k: int, why: str, *, law_ran: bool) -> None:
        status[i], reason[i], stop[i], ran[i], active[i] = "diverged", why, k, law_ran, False
        io[i, kernels.IO_STATUS] = io[i, kernels.IO_STATUS] or kernels.BAD_COMMAND

    try:
        for b0 in range(0, steps, BLOCK_STEPS):
            b1 = min(b0 + BLOCK_STEPS, steps)
            ref_rows = ctl.reference_rows(reference(times[b0:b1]))
            noisy = any(s.active for s in sensors)
            if noisy:
                blocks = [s.block(b1 - b0) for s in sensors]
                noise_q = np.concatenate([b[0] for b in blocks], axis=1)
                noise_dq = np.concatenate([b[1] for b in blocks], axis=1)
            phys = (times[b0:b1, None] + offsets).ravel()
            joint, payload = _disturbance_tables(disturbances, phys)
            for k in range(b0, b1):
                j, t = k - b0, float(times[k])
                if k == grasp_k:
                    plant.grasp()
                qm, dqm = (plant.q, plant.dq) if not noisy else (plant.q + noise_q[j], plant.dq + noise_dq[j])
                before = io[:, kernels.IO_STATUS].copy()
                ctl.step(qm, dqm, ref_rows, j, u, io, plant.ctrl)
                for i in np.flatnonzero((io[:, kernels.IO_STATUS] != before) & active):
                    fail(i, k, law_reason(int(io[i, kernels.IO_STATUS]), t), law_ran=False)
                joint_j = None if joint is None else joint[j * sub : (j + 1) * sub]
                if k % log_every == 0:
                    if plant.grasped:
                        kernels.grasp_forces_from_constraint(
                            plant.q, plant.arm_constraint, plant.pose, plant.geos, forces
                        )
                        kernels.weld_residuals(plant.q, plant.pose, plant.geos, plant.anchors, violations)
                    dist = no_dist if joint_j is None else joint_j[0]
                    kernels.log_rows(
                        buf, k // log_every, t, plant.q, plant.dq, u, plant.ctrl, dist, plant.pose,
                        forces, violations, *outputs, active,
                    )  # fmt: skip
                alive = np.flatnonzero(active)
                if alive.size == 0:
                    break
                plant.advance(
                    None if alive.size == n else alive,
                    joint_j,
                    None if payload is None else payload[j * sub : (j + 1) * sub],
                )
                for i in np.flatnonzero(plant.warned() & active):
                    fail(i, k, f"MuJoCo warning at t = {t:.6g} s", law_ran=True)
                if plant.grasped:
                    kernels.weld_residuals(plant.q, plant.pose, plant.geos, plant.anchors, violations)
                    for i in np.flatnonzero((violations > limits) & active):
                        fail(i, k, _torn(violations[i], t, limits[i]), law_ran=True)
            if not active.any():
                break
    except KeyboardInterrupt:
        for i in np.flatnonzero(active):
            status[i], reason[i], stop[i] = "interrupted", f"interrupted at t = {float(times[k]):.6g} s", k
    wall = time.perf_counter() - start

    results = []
    full_ref = None  # the reference at every log row: the same for every run that went the distance
    for i, sc in enumerate(scenarios):
        log = _Log(rows, log_every, list(ctl.extras()))
        log.buf = buf[i]
        # rows up to the step it stopped at: that step's row is kept when its law ran (as alone)
        last = int(stop[i])
        log.count = -(-(last + int(ran[i])) // log_every) if status[i] != "ok" else rows
        arrays = log.arrays() if log.count else {}
        if arrays:
            whole = log.count == rows
            if whole and full_ref is None:
                full_ref = reference(arrays["t"])
            arrays = _derived(arrays, reference, sc, full_ref if whole else None)
        result = RunResult(sc, controller, plant.name, arrays, status=status[i], reason=reason[i])
        simulated = steps * tm.control_period if status[i] == "ok" else float(times[min(last, steps - 1)])
        acted = io[i, kernels.IO_COUNT]
        result.metrics = compute_metrics(
            result,
            chattering_index=float(io[i, kernels.IO_CHATTER]) / max(acted - 1, 1),
            wall_time=wall / n,
            simulated_time=simulated,
        )
        if not keep_logs:
            result.log = {}
        results.append(result)
    return results


def _disturbance_tables(disturbances: list[Disturbance], t: np.ndarray):
    """(joint (k, n, 4) or None, payload (k, n, 3) or None) of each simulation's disturbance."""
    tables = [d.tables(t) for d in disturbances]
    out = []
    for which, width in ((0, 4), (1, 3)):
        if all(tab[which] is None for tab in tables):
            out.append(None)
            continue
        out.append(
            np.concatenate(
                [np.zeros((t.size, 1, width)) if tab[which] is None else tab[which] for tab in tables], axis=1
            )
        )
    return out[0], out[1]
