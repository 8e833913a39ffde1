"""Many perturbed runs at once: the closed loop over mujoco 4's batch engine, law and physics side by side.

`simulate_batch(scenarios, controller)` runs N scenarios that differ only on the plant's side
(robot parameters, initial state, disturbance, actuator, sensor noise, seed, grasp limits) as
one batch: N MuJoCo simulations, each on its own MjModel compiled from its RobotParams, on a
thread pool (an mjBatch, dar_mujoco.native.MjBatch), with the same reference, sensor-noise
streams, disturbance tables, grasp activation and log rows as dar_mujoco.runner.simulate.

The closed loop itself runs on the batch's threads: for a segment of control steps at a
time, mjb_apply runs dar_mujoco.segment.apply_segment on each simulation, which is the single
run's compiled loop (fused.run_steps: the law kernel, the log row, mj_step, the checks) on that
simulation's rows of the batch's arrays. So each simulation's law runs beside its own physics,
in parallel, and its data stay in cache for the segment; Python only cuts the blocks into
segments, switches the grasp on between two of them and reads the verdicts. Each result is
bit-identical to running that scenario alone (a test, at 1 and 2 threads). A simulation that
fails stops alone at the same step as alone, and the rest go on; its reason says what and when
as a single run does, except that a MuJoCo warning is named without MuJoCo's own message.

Where MuJoCo's C library cannot be driven this way (dar_mujoco.native.problem(), an unusual
build), the scenarios run one at a time through runner.simulate: the same results, slower.

What must be shared (else BatchError): the time settings, the reference, the nominal model and
the controller settings, the grasp time and anchor mode, and with `rbf_centers = "random"` the
seed (the centres are drawn from it).
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Sequence

import mujoco
import numpy as np

from . import fused, kernels, native
from . import segment as sg
from .controllers import create as create_controller
from .controllers.base import ControllerBase
from .errors import DarError
from .model import Indices, activate_grasp, load_model
from .plants import WATCHED_WARNING_IDS, _block, quiet_mujoco_warnings, raised_warnings
from .reference import Reference
from .runner import (
    BLOCK_STEPS,
    RunResult,
    _derived,
    _Log,
    _reset_controller,
    _torn,
    grasp_step,
    initial_state,
    law_reason,
    random_streams,
    simulate,
)
from .scenario import Scenario
from .uncertainty import Disturbance

# the scenario sections a batch shares: the controller's side of the loop
SHARED = ("time", "reference", "nominal", "controller")
_LOG = logging.getLogger(__name__)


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
    """N MuJoCo simulations of the dual-arm model, simulation i on scenario i's robot, as one
    mjBatch (dar_mujoco.native.MjBatch: mujoco 4's batch engine through its C API)."""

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
        self.ix = ix = Indices(self.models[0])
        self._default_eq = [m.eq_data.copy() for m in self.models]
        try:
            self.batch = b = native.MjBatch(self.models[0], self.n, threads)
        except native.NativeError as exc:
            raise BatchError(str(exc)) from None
        b.set_models(self.models)
        qpos, qvel = b.component(mujoco.mjtState.mjSTATE_QPOS), b.component(mujoco.mjtState.mjSTATE_QVEL)
        arm, pay, dof = _slice(ix.arm_qpos), _slice(ix.payload_qpos), _slice(ix.arm_dof)
        self.q, self.dq, self.pose = qpos[:, arm], qvel[:, dof], qpos[:, pay]
        self.ctrl = b.component(mujoco.mjtState.mjSTATE_CTRL)[:, _slice(ix.actuators)]
        self.eq_active = b.component(mujoco.mjtState.mjSTATE_EQ_ACTIVE)
        self._arm_constraint = b.output("qfrc_constraint")[:, dof]
        # each simulation's arm constraint force of its last physics step (segment.apply_segment)
        self.constraint = np.zeros((self.n, 4))
        self.geos = np.stack([kernels.geometry(sc.robot) for sc in self.scenarios])
        self.anchors = np.zeros((self.n, 2, 2))
        self.payload_body = self.models[0].body("payload").id
        self.grasped = False
        quiet_mujoco_warnings()

    def reset(self, q0: np.ndarray, dq0: np.ndarray) -> None:
        """Every simulation at its q0, dq0 (n, 4); payload at rest at the grasp pose; welds off."""
        for model, eq in zip(self.models, self._default_eq, strict=True):
            model.eq_data[:] = eq
        self.batch.set_models(self.models)
        self.batch.reset(stage=int(mujoco.mjtStage.mjSTAGE_NONE))
        self.q[:], self.dq[:] = q0, dq0
        self.eq_active[:, self.ix.welds] = 0.0
        self.batch.forward()
        self.constraint[:] = self._arm_constraint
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
        self.constraint[:] = self._arm_constraint
        self.grasped = True

    def run(self, alive: np.ndarray | None, context: np.ndarray) -> dict[int, str]:
        """segment.apply_segment on the simulations alive (None: all) on the batch's threads;
        returns {simulation: MuJoCo's error} for those in which MuJoCo raised."""
        return self.batch.apply(alive, sg.APPLY_SEGMENT, context.ctypes.data)

    def context(self) -> np.ndarray:
        """A context for segment.apply_segment with the plant's part filled in."""
        ctx = np.zeros(sg.CONTEXT_SIZE, dtype=np.int64)
        ctx[sg.C_STEP], ctx[sg.C_SUBSTEPS] = native.MJ_STEP, self.substeps
        ctx[sg.C_OFFSETS : sg.C_OFFSETS + len(native.DATA_FIELDS)] = [
            native.DATA_OFFSETS[f] for f in native.DATA_FIELDS
        ]
        ix = self.ix
        ctx[sg.C_ARM_QPOS], ctx[sg.C_PAYLOAD_QPOS] = ix.arm_qpos[0], ix.payload_qpos[0]
        ctx[sg.C_ARM_DOF], ctx[sg.C_MOTORS] = ix.arm_dof[0], ix.actuators[0]
        ctx[sg.C_PAYLOAD_BODY] = self.payload_body
        ctx[sg.C_WARNINGS : sg.C_WARNINGS + sg.WARNING_SLOTS] = WATCHED_WARNING_IDS
        for slot, array in (
            (sg.C_ANCHORS, self.anchors), (sg.C_GEOS, self.geos), (sg.C_CONSTRAINT, self.constraint),
        ):  # fmt: skip
            sg.pack(ctx, slot, array)
        return ctx

    def warning_name(self, i: int) -> str:
        """The first of the watched MuJoCo warnings simulation i raised ('' if none)."""
        return next(iter(raised_warnings(self.batch.warning[i, WATCHED_WARNING_IDS, 1])), "")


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
    ctl = create_controller(controller)
    if not isinstance(ctl, ControllerBase):
        raise BatchError(f"controller {controller!r}: a batch runs the built-in compiled laws only")
    if native.problem() is not None:  # an unusual mujoco build: the same results, one at a time
        _LOG.warning("running the batch one simulation at a time: %s", native.problem())
        return [_alone(sc, controller, keep_logs) for sc in scenarios]
    first = scenarios[0]
    n, tm = len(scenarios), first.time
    reference = Reference(first.reference, first.nominal)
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
    results_buf = np.zeros((n, sg.RESULT_SIZE))
    law_id, alpha_f, flags, centers, weights, s, output, w_norm = fused.law_arguments(
        ctl.step.func, ctl.step.args[2:], n
    )
    flags = np.repeat(flags[None, :1], n, axis=0)  # per simulation: each starts its filter itself
    ctx = plant.context()
    ctx[sg.C_LAW], ctx[sg.C_LOG_EVERY] = law_id, log_every
    for slot, array in (
        (sg.C_GAINS, ctl.step.args[0]), (sg.C_GEO, ctl.step.args[1]), (sg.C_ALPHA, alpha_f),
        (sg.C_FLAGS, flags), (sg.C_CENTERS, centers), (sg.C_WEIGHTS, weights), (sg.C_S, s),
        (sg.C_OUTPUT, output), (sg.C_WNORM, w_norm), (sg.C_U, u), (sg.C_IO, io),
        (sg.C_LIMITS, limits), (sg.C_BUF, buf), (sg.C_RESULTS, results_buf),
    ):  # fmt: skip
        sg.pack(ctx, slot, array)
    status, reason = ["ok"] * n, [""] * n
    stop = np.full(n, steps)  # the step each simulation stopped at
    ran = np.zeros(n, dtype=bool)  # whether that step's law ran (its log row then stands)
    active = np.ones(n, dtype=bool)
    grasp_k = grasp_step(first)
    offsets = np.arange(sub) * tm.timestep
    done_to = 0  # every simulation still active has run the steps before this one
    start = time.perf_counter()

    def fail(i: int, k: int, why: str, *, law_ran: bool) -> None:
        status[i], reason[i], stop[i], ran[i], active[i] = "diverged", why, k, law_ran, False

    try:
        for b0 in range(0, steps, BLOCK_STEPS):
            b1 = min(b0 + BLOCK_STEPS, steps)
            block = {
                sg.C_ROWS: ctl.reference_rows(reference(times[b0:b1])),
                sg.C_TIMES: np.ascontiguousarray(times[b0:b1]),
            }
            if any(s.active for s in sensors):
                noise = [sensor.block(b1 - b0) for sensor in sensors]
                block[sg.C_NOISE_Q] = np.concatenate([x[0] for x in noise], axis=1)
                block[sg.C_NOISE_DQ] = np.concatenate([x[1] for x in noise], axis=1)
            else:
                block[sg.C_NOISE_Q] = block[sg.C_NOISE_DQ] = np.zeros((0, n, 4))
            joint, payload = _disturbance_tables(disturbances, (times[b0:b1, None] + offsets).ravel())
            block[sg.C_JOINT] = np.zeros((0, n, 4)) if joint is None else joint
            block[sg.C_PAYLOAD] = np.zeros((0, n, 3)) if payload is None else payload
            for slot, array in block.items():
                sg.pack(ctx, slot, array)
            ctx[sg.C_K0] = b0
            for s0, s1 in _segments(b0, b1, grasp_k):
                if s0 == grasp_k:
                    plant.grasp()
                alive = np.flatnonzero(active)
                ctx[sg.C_J0], ctx[sg.C_COUNT], ctx[sg.C_GRASPED] = s0 - b0, s1 - s0, plant.grasped
                errors = plant.run(None if alive.size == n else alive, ctx)
                for i in alive:
                    if i in errors:
                        why = f"MuJoCo raised after t = {float(times[s0]):.6g} s: {errors[i]}"
                        fail(i, s0, why, law_ran=False)
                        continue
                    count, verdict = int(results_buf[i, 0]), int(results_buf[i, 1])
                    if verdict == kernels.OK:
                        continue
                    k = s0 + count
                    if verdict in (kernels.GRASP_TORN, kernels.MUJOCO_WARNING):
                        k -= 1  # that step ran; its physics went wrong (as a single run)
                        t = float(times[k])
                        why = (
                            _torn(results_buf[i, 2], t, limits[i])
                            if verdict == kernels.GRASP_TORN
                            else f"MuJoCo warning {plant.warning_name(i)} at t = {t:.6g} s"
                        )
                        fail(i, k, why, law_ran=True)
                    else:
                        fail(i, k, law_reason(verdict, float(times[k])), law_ran=False)
                done_to = s1
                if not active.any():
                    break
            if not active.any():
                break
    except KeyboardInterrupt:
        t = float(times[min(done_to, steps - 1)])
        for i in np.flatnonzero(active):
            status[i], reason[i], stop[i] = "interrupted", f"interrupted at t = {t:.6g} s", done_to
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


SEGMENT_STEPS = 512  # control steps per mjb_apply call: what a Ctrl-C waits for at most


def _segments(b0: int, b1: int, grasp_k: int) -> list[tuple[int, int]]:
    """The block's steps [b0, b1) in runs of at most SEGMENT_STEPS, one starting at grasp_k."""
    cuts = sorted({b0, b1, *range(b0, b1, SEGMENT_STEPS)} | ({grasp_k} if b0 < grasp_k < b1 else set()))
    return list(zip(cuts[:-1], cuts[1:], strict=True))


def _alone(scenario: Scenario, controller: str, keep_logs: bool) -> RunResult:
    result = simulate(scenario, controller, "mujoco")
    if not keep_logs:
        result.log = {}
    return result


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
