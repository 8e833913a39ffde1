"""The compiled segment: control steps of one MuJoCo simulation, law and physics in one loop.

`run_segment(ctx, model, data, sim)` runs control steps j0 .. j0 + count - 1 of the current
block for simulation `sim`: sensor noise, the law (its compiled step by address, through
dar_mujoco.core.laws.law_call), the log row (and the law's logged state),
`substeps` calls of MuJoCo's mj_step by its address with that step's disturbance, then the
checks (MuJoCo's warnings, the weld residual). It reads everything from `ctx`, an int64 vector
laid out as layouts.CONTEXT (addresses, sizes, indices; `Context` fills it by name), and
mjData's fields at the byte offsets of dar_mujoco.core.native. Its answer goes into row `sim`
of the context's results (layouts.RESULT: steps done, Stop code, grasp residual).

A single run calls it from Python with its own MjModel and MjData (sim 0 of a batch of one);
a batch runs it on each simulation on the batch's threads through mjb_apply
(dar_mujoco.core.apply). It is the one compiled body of both.
"""

from __future__ import annotations

import numpy as np
from numba import carray, njit

from . import native
from .arm import jit
from .checks import grasp_force_from_constraint, weld_residual
from .contacts import read_pads
from .laws import law_call
from .layouts import (
    CONTACT_FIELDS,
    CONTEXT,
    CONTEXT_ARRAYS,
    DATA_FIELDS,
    REF,
    RESULT,
    WATCHED_SLOTS,
    Stop,
)
from .loop import lag_substep, lagging, log_row, log_state
from .tally import tally_contact, tally_grasp, tally_state, tally_violation

C, F = CONTEXT.at, {name: k for k, name in enumerate(DATA_FIELDS)}
QPOS, QVEL, CTRL, QFRC, XFRC, CONSTRAINT, WARNING = (
    F[name] for name in ("qpos", "qvel", "ctrl", "qfrc_applied", "xfrc_applied", "qfrc_constraint", "warning")
)
N_DATA, N_CONTACT = len(DATA_FIELDS), len(CONTACT_FIELDS) + 1
OK, TORN, WARNED = int(Stop.OK), int(Stop.GRASP_TORN), int(Stop.MUJOCO_WARNING)
DONE, STOP, RESIDUAL = RESULT.at
REF_Q = REF.at.q


class Context:
    """A layouts.CONTEXT vector filled by name: arrays (float64, C-contiguous, up to three
    dimensions) by address and shape, scalars as integers. The arrays must outlive its use."""

    def __init__(self) -> None:
        self.vector = CONTEXT.zeros(dtype=np.int64)
        self._keep: dict[str, np.ndarray] = {}

    def arrays(self, **arrays: np.ndarray) -> None:
        for name, array in arrays.items():
            if name not in CONTEXT_ARRAYS:
                raise KeyError(f"context: no array field {name!r}")
            if array.dtype != np.float64 or not array.flags.c_contiguous or array.ndim > 3:
                raise ValueError(
                    f"context array {name}: a C-contiguous float64 array of <= 3 dimensions is needed"
                )
            start = getattr(C, name)
            self.vector[start] = array.ctypes.data
            self.vector[start + 1 : start + 4] = 1
            self.vector[start + 1 : start + 1 + array.ndim] = array.shape
            self._keep[name] = array

    def scalars(self, **values) -> None:
        for name, value in values.items():
            if name in CONTEXT_ARRAYS:
                raise KeyError(f"context: {name!r} is an array field")
            self.vector[CONTEXT.slice(name)] = value

    @property
    def address(self) -> int:
        return self.vector.ctypes.data


@jit
def _a1(ctx, field):
    return carray(native.f64_at(ctx[field]), (ctx[field + 1],))


@jit
def _a2(ctx, field):
    return carray(native.f64_at(ctx[field]), (ctx[field + 1], ctx[field + 2]))


@jit
def _row2(ctx, field, i):
    """Row i of a 2-D context array as a C-contiguous (1, m) array."""
    return carray(native.f64_at(ctx[field] + 8 * i * ctx[field + 2]), (1, ctx[field + 2]))


@jit
def _row3(ctx, field, i):
    """Row i of a 3-D context array as a C-contiguous (1, m, k) array."""
    size = ctx[field + 2] * ctx[field + 3]
    return carray(native.f64_at(ctx[field] + 8 * i * size), (1, ctx[field + 2], ctx[field + 3]))


@jit
def _data(ctx, data, which, start, size):
    """A (size,) view of the mjtNum array field DATA_FIELDS[which] of mjData from index start."""
    return carray(native.f64_at(native.word_at(data + ctx[C.data_offsets + which]) + 8 * start), (size,))


@njit(cache=True, nogil=True)
def run_segment(ctx, model, data, i):
    """Simulation i's control steps j0 .. j0 + count - 1 of the block (see the module docstring).

    A law's failure (BAD_STATE, BAD_COMMAND) leaves its step undone; GRASP_TORN and
    MUJOCO_WARNING come after that step's physics. Steps whose global index k0 + j is a multiple
    of log_every write log row (k0 + j) // log_every after the law and before the physics. Every
    step is accounted (dar_mujoco.core.tally): its state and torque before the physics, its
    grasp force after the period's first physics step (qfrc_constraint at the arms, which
    mj_step leaves as computed at the step's state under its command; the Jacobian is taken
    at that state too), which also fills the log row's grasp columns. With the contact grasp
    (ctx contact = 1) the force is read from the pads' contacts (dar_mujoco.core.contacts), the
    vertical load is the measured one, and the weld residual is not checked: a payload that
    falls does not stop the run."""
    n = ctx[C.joints]
    q = _data(ctx, data, QPOS, ctx[C.arm_qpos], n).reshape((1, n))
    pose = _data(ctx, data, QPOS, ctx[C.payload_qpos], 3).reshape((1, 3))
    dq = _data(ctx, data, QVEL, ctx[C.arm_dof], n).reshape((1, n))
    ctrl = _data(ctx, data, CTRL, ctx[C.motors], n).reshape((1, n))
    qfrc = _data(ctx, data, QFRC, ctx[C.arm_dof], n)
    xfrc = _data(ctx, data, XFRC, 6 * ctx[C.payload_body], 6)
    arm_constraint = _data(ctx, data, CONSTRAINT, ctx[C.arm_dof], n)
    warnings = carray(native.i32_at(data + ctx[C.data_offsets + WARNING]), (native.NWARNING, 2))[:, 1]
    watched = ctx[C.warnings : C.warnings + WATCHED_SLOTS]
    law, settings, state, logged = ctx[C.law], _a1(ctx, C.settings), _row2(ctx, C.state, i), ctx[C.logged]
    u, io, rows, times = _row2(ctx, C.u, i), _row2(ctx, C.io, i), _a2(ctx, C.rows), _a1(ctx, C.times)
    # the block's tables of simulation i, its steps in order (n, m, w in the context)
    joint, payload = _row3(ctx, C.joint, i)[0], _row3(ctx, C.payload, i)[0]
    noise_q, noise_dq = _row3(ctx, C.noise_q, i)[0], _row3(ctx, C.noise_dq, i)[0]
    anchors, true_geo, limit = _row3(ctx, C.anchors, i), _a2(ctx, C.geos)[i], _a1(ctx, C.limits)[i]
    log, result = _row3(ctx, C.log, i)[0], _a2(ctx, C.results)[i]
    phases, tally, friction = _a1(ctx, C.phases), _a2(ctx, C.tally)[i], _a2(ctx, C.friction)[i]
    mu, weight = friction[0], friction[1]
    contact, payload_geom = ctx[C.contact] != 0, ctx[C.payload_geom]
    pads, layout = ctx[C.pads : C.pads + 2], ctx[C.contact_layout : C.contact_layout + N_CONTACT]
    data_offsets = ctx[C.data_offsets : C.data_offsets + N_DATA]
    # the contact grasp's payload_z, payload_roll, payload_pitch (consecutive: plants check it)
    height = _data(ctx, data, QPOS, ctx[C.payload_z] if contact else ctx[C.payload_qpos], 3)
    mj_step, substeps, grasped = ctx[C.mj_step], ctx[C.substeps], ctx[C.grasped] != 0
    j0, count, k0, log_every = ctx[C.j0], ctx[C.count], ctx[C.k0], ctx[C.log_every]

    qm, dqm = np.empty((1, n)), np.empty((1, n))
    # the law's model row (the nominal robot and its work space: simulation i's own), the
    # checks' work: nothing is allocated per step
    nominal = _row2(ctx, C.model, i)
    jac, tip = np.empty((4, 4)), np.empty(4)
    force, no_dist, q_k, pose_k, height_k = np.zeros(4), np.zeros(0), np.empty(n), np.empty(3), np.empty(3)
    vertical, points, found = np.full(2, weight), np.zeros((2, 3)), np.zeros(2)
    noisy, disturbed, pushed = noise_q.shape[0] > 0, joint.shape[0] > 0, payload.shape[0] > 0
    lags = substeps > 1 and lagging(io)  # the lag's torque changes from one physics step to the next
    done, stop, residual = count, OK, 0.0
    for c in range(count):
        j = j0 + c
        for k in range(n):
            qm[0, k], dqm[0, k] = q[0, k], dq[0, k]
            if noisy:
                qm[0, k] += noise_q[j, k]
                dqm[0, k] += noise_dq[j, k]
        code = law_call(law, settings, state, rows, j, qm, dqm, nominal, u, io, ctrl)
        if code != OK:
            done, stop = c, code
            break
        step, t, phase = k0 + j, times[j], phases[j]
        tally_state(tally, t, phase, q[0], rows[j, REF_Q : REF_Q + n], ctrl[0])
        line, opens = log[step // log_every], step % log_every == 0
        if opens:
            violation = weld_residual(q, pose, true_geo, anchors, tip) if grasped and not contact else 0.0
            dist = joint[j * substeps] if disturbed else no_dist
            log_row(line, 0, t, (q, dq, pose), (u, ctrl), dist, (force, violation))
            log_state(line, state[0], logged)
        q_k[:], pose_k[:], height_k[:] = q[0], pose[0], height
        for sub in range(substeps):
            row = j * substeps + sub
            if sub > 0 and lags:
                lag_substep(u, io, ctrl)
            if disturbed:
                for k in range(n):
                    qfrc[k] = joint[row, k]
            if pushed:
                xfrc[0], xfrc[1], xfrc[5] = payload[row, 0], payload[row, 1], payload[row, 2]
            native.call2(mj_step, model, data)
            if sub == 0:
                if contact:
                    read_pads(
                        data,
                        data_offsets,
                        layout,
                        pads,
                        payload_geom,
                        pose_k,
                        height_k,
                        force,
                        vertical,
                        points,
                        found,
                    )
                    tally_contact(tally, line, opens, t, grasped, height_k, force, vertical, points, found)
                elif grasped:
                    grasp_force_from_constraint(q_k, arm_constraint, pose_k[2], true_geo, jac, tip, force)
                tally_grasp(tally, line, opens, t, phase, grasped, force, mu, vertical)
        warned = False
        for w in watched:
            if warnings[w] > 0:
                warned = True
        if warned:
            done, stop = c + 1, WARNED
            break
        if grasped and not contact:
            residual = weld_residual(q, pose, true_geo, anchors, tip)
            tally_violation(tally, residual)
            if residual > limit:
                done, stop = c + 1, TORN
                break
            residual = 0.0
    result[DONE], result[STOP], result[RESIDUAL] = done, stop, residual
