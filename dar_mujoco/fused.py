"""The closed loop's inner steps as one compiled loop: a built-in law and MuJoCo's mj_step.

Between two logged rows the runner has nothing to do but call the law and step the physics;
`run_steps` does that in numba, calling the law kernels of dar_mujoco.kernels (the same ones
the numpy API and the batch use) and MuJoCo's C function mj_step by its address (dar_mujoco.native), on the
MjModel/MjData addresses of the plant. It stops early at a non-finite state or command, or at
a grasp stretched past its limit, and says which step.

If MuJoCo's shared library cannot be found (an unusual build), MJ_STEP is None and the runner
steps from Python instead: slower, with the same results.

`apply_segment` is the same loop for one simulation of a batch (dar_mujoco.batch): a C
function that mjb_apply runs on each simulation on the batch's threads, so that every
simulation's law, log and physics run together, in parallel, for a segment of control steps.
"""

from __future__ import annotations

import numpy as np
from numba import carray, cfunc, njit, types

from . import kernels, native

LAW_IDS = {kernels.pd_law: 0, kernels.computed_torque_law: 1, kernels.dsc_law: 2, kernels.rbfn_dsc_law: 3}


MJ_STEP = native.MJ_STEP  # the address of mj_step, or None
_EMPTY3 = np.zeros((0, 0, 0))


def law_arguments(law, state: tuple[np.ndarray, ...], n: int):
    """(law id, alpha_f, flags, centers, weights, s, output, w_norm) for run_steps, with
    placeholders for what the law does not have."""
    law_id = LAW_IDS[law]
    if law_id <= 1:
        return (
            law_id,
            np.zeros((n, 4)),
            np.zeros(1),
            np.zeros((1, 8)),
            np.zeros((n, 1, 4)),
            np.zeros((n, 4)),
            np.zeros((n, 4)),
            np.zeros(n),
        )
    if law_id == 2:
        alpha_f, flags, s = state
        return law_id, alpha_f, flags, np.zeros((1, 8)), np.zeros((n, 1, 4)), s, np.zeros((n, 4)), np.zeros(n)
    alpha_f, flags, centers, weights, s, output, w_norm = state
    return law_id, alpha_f, flags, centers, weights, s, output, w_norm


@njit(cache=True)
def run_steps(
    mj_step, model, data,
    law_id, gains, geo, alpha_f, flags, centers, weights, s, output, w_norm,
    q, dq, pose, rows, j0, count, u, io, ctrl,
    qfrc, xfrc, joint, payload, substeps, noise_q, noise_dq,
    grasped, anchors, true_geo, limit, warnings, warning_ids,
    times, k0, log_every, log_buf, arm_constraint,
):  # fmt: skip
    """Control steps j0 .. j0 + count - 1 of a block: law, then `substeps` mj_step calls (mj_step:
    its address, model and data: the MjModel's and MjData's) with
    that step's disturbance (joint (k*substeps, 1, 4) into qfrc (4,), payload (k*substeps, 1,
    3) into xfrc (6,); empty: none). q, dq, pose, ctrl are views of the MjData. Returns (steps
    done, verdict, grasp residual m): verdict kernels.OK, BAD_STATE, BAD_COMMAND (that step
    not done), GRASP_TORN (done, then the residual exceeded limit) or MUJOCO_WARNING (done,
    and one of MuJoCo's warning counters `warnings` at `warning_ids` went up).

    Steps whose global index k0 + j is a multiple of log_every write log row (k0 + j) //
    log_every of log_buf, after the law and before the physics, as the runner does
    (dar_mujoco.kernels.log_row; grasp force from arm_constraint, MjData.qfrc_constraint)."""
    qm, dqm = np.empty_like(q), np.empty_like(dq)
    force, no_dist = np.zeros(4), np.zeros(0)
    noisy = noise_q.shape[0] > 0
    for c in range(count):
        j = j0 + c
        if noisy:
            for i in range(q.shape[0]):
                for k in range(4):
                    qm[i, k] = q[i, k] + noise_q[j, i, k]
                    dqm[i, k] = dq[i, k] + noise_dq[j, i, k]
        else:
            qm[:, :] = q
            dqm[:, :] = dq
        if law_id == 0:
            code = kernels.pd_law(gains, geo, qm, dqm, rows, j, u, io, ctrl)
        elif law_id == 1:
            code = kernels.computed_torque_law(gains, geo, qm, dqm, rows, j, u, io, ctrl)
        elif law_id == 2:
            code = kernels.dsc_law(gains, geo, alpha_f, flags, s, qm, dqm, rows, j, u, io, ctrl)
        else:
            code = kernels.rbfn_dsc_law(
                gains, geo, alpha_f, flags, centers, weights, s, output, w_norm, qm, dqm, rows, j, u, io, ctrl
            )
        if code != kernels.OK:
            return c, code, 0.0
        k = k0 + j
        if k % log_every == 0:
            violation = 0.0
            if grasped:
                kernels.grasp_force_from_constraint(q[0], arm_constraint, pose[0, 2], true_geo, force)
                violation = kernels.weld_residual(q, pose, true_geo, anchors)
            dist = joint[j * substeps, 0] if joint.shape[0] > 0 else no_dist
            kernels.log_row(
                log_buf,
                k // log_every,
                times[j],
                q,
                dq,
                u,
                ctrl,
                dist,
                pose,
                force,
                violation,
                s,
                w_norm,
                output,
            )
        for sub in range(substeps):
            row = j * substeps + sub
            if joint.shape[0] > 0:
                for k in range(4):
                    qfrc[k] = joint[row, 0, k]
            if payload.shape[0] > 0:
                xfrc[0], xfrc[1], xfrc[5] = payload[row, 0, 0], payload[row, 0, 1], payload[row, 0, 2]
            native.call2(mj_step, model, data)
        for w in warning_ids:
            if warnings[w] > 0:
                return c + 1, kernels.MUJOCO_WARNING, 0.0
        if grasped:
            residual = kernels.weld_residual(q, pose, true_geo, anchors)
            if residual > limit:
                return c + 1, kernels.GRASP_TORN, residual
    return count, kernels.OK, 0.0


# -- one simulation of a batch, on the batch's threads (dar_mujoco.batch) -------------------------
# apply_segment's argument is a context: an int64 array of addresses, sizes and indices. Each
# array of the loop takes four slots (address, then up to three dimensions); the batch's arrays
# have the simulations on their first axis (the tables of the block on their second), and each
# simulation works on its own rows.
(
    C_GAINS, C_GEO, C_ALPHA, C_FLAGS, C_CENTERS, C_WEIGHTS, C_S, C_OUTPUT, C_WNORM, C_ROWS, C_U, C_IO,
    C_JOINT, C_PAYLOAD, C_NOISE_Q, C_NOISE_DQ, C_ANCHORS, C_GEOS, C_LIMITS, C_TIMES, C_BUF,
    C_CONSTRAINT, C_RESULTS,
) = range(0, 92, 4)  # fmt: skip
# scalars: mj_step, law id, first step of the block and count, substeps, grasped, the block's
# first global step, log_every; mjData byte offsets (native.DATA_FIELDS order); indices of the
# arm qpos, payload qpos, arm dofs, motors, payload body; then the warning ids (4)
C_STEP, C_LAW, C_J0, C_COUNT, C_SUBSTEPS, C_GRASPED, C_K0, C_LOG_EVERY = range(92, 100)
C_OFFSETS = 100
C_ARM_QPOS, C_PAYLOAD_QPOS, C_ARM_DOF, C_MOTORS, C_PAYLOAD_BODY = range(107, 112)
C_WARNINGS = 112
CONTEXT_SIZE = 116
RESULT_SIZE = 3  # per simulation: steps done, verdict, grasp residual (run_steps' return)


def pack(context: np.ndarray, slot: int, array: np.ndarray) -> None:
    """Put a float64 C-contiguous array (up to 3 dimensions) into the context at slot."""
    if array.dtype != np.float64 or not array.flags.c_contiguous or array.ndim > 3:
        raise ValueError(f"context slot {slot}: a C-contiguous float64 array of <= 3 dimensions is needed")
    context[slot] = array.ctypes.data
    context[slot + 1 : slot + 4] = 1
    context[slot + 1 : slot + 1 + array.ndim] = array.shape


@njit(cache=True)
def _a1(ctx, slot):
    return carray(native.f64_at(ctx[slot]), (ctx[slot + 1],))


@njit(cache=True)
def _a2(ctx, slot):
    return carray(native.f64_at(ctx[slot]), (ctx[slot + 1], ctx[slot + 2]))


@njit(cache=True)
def _a3(ctx, slot):
    return carray(native.f64_at(ctx[slot]), (ctx[slot + 1], ctx[slot + 2], ctx[slot + 3]))


@njit(cache=True)
def _field(ctx, data, which, start, size):
    """A (size,) view of an mjtNum array field of mjData (native.DATA_FIELDS[which]) from start."""
    return carray(native.f64_at(native.word_at(data + ctx[C_OFFSETS + which]) + 8 * start), (size,))


@cfunc(types.void(types.voidptr, types.voidptr, types.int32, types.voidptr), cache=True)
def apply_segment(model_ptr, data_ptr, sim, arg):
    """mjb_apply's function: run_steps for simulation `sim` on its rows of the context's
    arrays; its (steps done, verdict, residual) into results[sim]. The arms' constraint force,
    which the log reads from the last physics step, comes from the context's constraint[sim]
    (a batch's MjData serves many simulations) and goes back there."""
    ctx = carray(native.i64_at(native.address(arg)), (CONTEXT_SIZE,))
    model, data = native.address(model_ptr), native.address(data_ptr)
    i = sim
    qpos = _field(ctx, data, 0, ctx[C_ARM_QPOS], 4)
    pose = _field(ctx, data, 0, ctx[C_PAYLOAD_QPOS], 3)
    qvel = _field(ctx, data, 1, ctx[C_ARM_DOF], 4)
    ctrl = _field(ctx, data, 2, ctx[C_MOTORS], 4)
    qfrc = _field(ctx, data, 3, ctx[C_ARM_DOF], 4)
    xfrc = _field(ctx, data, 4, 6 * ctx[C_PAYLOAD_BODY], 6)
    arm_constraint = _field(ctx, data, 5, ctx[C_ARM_DOF], 4)
    warnings = carray(native.i32_at(data + ctx[C_OFFSETS + 6]), (native.NWARNING, 2))[:, 1]
    saved = _a2(ctx, C_CONSTRAINT)[i]
    arm_constraint[:] = saved
    weights = _a3(ctx, C_WEIGHTS)
    joint, payload = _a3(ctx, C_JOINT), _a3(ctx, C_PAYLOAD)
    noise_q, noise_dq = _a3(ctx, C_NOISE_Q), _a3(ctx, C_NOISE_DQ)
    done, verdict, residual = run_steps(
        ctx[C_STEP], model, data,
        ctx[C_LAW], _a1(ctx, C_GAINS), _a1(ctx, C_GEO), _a2(ctx, C_ALPHA)[i : i + 1], _a2(ctx, C_FLAGS)[i],
        _a2(ctx, C_CENTERS), weights[i : i + 1], _a2(ctx, C_S)[i : i + 1], _a2(ctx, C_OUTPUT)[i : i + 1],
        _a1(ctx, C_WNORM)[i : i + 1],
        qpos.reshape((1, 4)), qvel.reshape((1, 4)), pose.reshape((1, 3)), _a2(ctx, C_ROWS), ctx[C_J0],
        ctx[C_COUNT], _a2(ctx, C_U)[i : i + 1], _a2(ctx, C_IO)[i : i + 1], ctrl.reshape((1, 4)), qfrc, xfrc,
        joint[:, i : i + 1], payload[:, i : i + 1], ctx[C_SUBSTEPS], noise_q[:, i : i + 1],
        noise_dq[:, i : i + 1], ctx[C_GRASPED] != 0, _a3(ctx, C_ANCHORS)[i : i + 1], _a2(ctx, C_GEOS)[i],
        _a1(ctx, C_LIMITS)[i], warnings, ctx[C_WARNINGS : C_WARNINGS + 4], _a1(ctx, C_TIMES), ctx[C_K0],
        ctx[C_LOG_EVERY], _a3(ctx, C_BUF)[i], arm_constraint,
    )  # fmt: skip
    saved[:] = arm_constraint
    results = _a2(ctx, C_RESULTS)[i]
    results[0], results[1], results[2] = done, verdict, residual


APPLY_SEGMENT = apply_segment.address  # the C function's address, for MjBatch.apply
