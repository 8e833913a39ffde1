"""The compiled closed loop of one simulation of a batch, as the C function mjb_apply runs.

`apply_segment(m, d, sim, context)` is dar_mujoco.fused.run_steps, the single run's compiled
loop (law, log row, mj_step, checks), for simulation `sim` of a batch (dar_mujoco.batch) on its
rows of the batch's arrays, with the MjData the batch lent it. MjBatch.apply runs it on every
simulation on the batch's threads, so that each simulation's law runs beside its own physics, in
parallel, for a segment of control steps. Kept apart from dar_mujoco.fused so that single runs do
not compile it.
"""

from __future__ import annotations

import numpy as np
from numba import carray, cfunc, njit, types

from . import native
from .fused import run_steps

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
C_WARNINGS, WARNING_SLOTS = 112, 4
CONTEXT_SIZE = C_WARNINGS + WARNING_SLOTS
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
def _row2(ctx, slot, i):
    """Row i of a 2-D context array as a C-contiguous (1, m) array."""
    return carray(native.f64_at(ctx[slot] + 8 * i * ctx[slot + 2]), (1, ctx[slot + 2]))


@njit(cache=True)
def _row3(ctx, slot, i):
    """Row i of a 3-D context array as a C-contiguous (1, m, k) array."""
    size = ctx[slot + 2] * ctx[slot + 3]
    return carray(native.f64_at(ctx[slot] + 8 * i * size), (1, ctx[slot + 2], ctx[slot + 3]))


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
    watched = ctx[C_WARNINGS : C_WARNINGS + WARNING_SLOTS]
    saved = _a2(ctx, C_CONSTRAINT)[i]
    arm_constraint[:] = saved
    joint, payload = _a3(ctx, C_JOINT), _a3(ctx, C_PAYLOAD)
    noise_q, noise_dq = _a3(ctx, C_NOISE_Q), _a3(ctx, C_NOISE_DQ)
    done, verdict, residual = run_steps(
        ctx[C_STEP], model, data,
        ctx[C_LAW], _a1(ctx, C_GAINS), _a1(ctx, C_GEO), _row2(ctx, C_ALPHA, i), _row2(ctx, C_FLAGS, i)[0],
        _a2(ctx, C_CENTERS), _row3(ctx, C_WEIGHTS, i), _row2(ctx, C_S, i), _row2(ctx, C_OUTPUT, i),
        carray(native.f64_at(ctx[C_WNORM] + 8 * i), (1,)),
        qpos.reshape((1, 4)), qvel.reshape((1, 4)), pose.reshape((1, 3)), _a2(ctx, C_ROWS), ctx[C_J0],
        ctx[C_COUNT], _row2(ctx, C_U, i), _row2(ctx, C_IO, i), ctrl.reshape((1, 4)), qfrc, xfrc,
        joint[:, i : i + 1], payload[:, i : i + 1], ctx[C_SUBSTEPS], noise_q[:, i : i + 1],
        noise_dq[:, i : i + 1], ctx[C_GRASPED] != 0, _row3(ctx, C_ANCHORS, i), _row2(ctx, C_GEOS, i)[0],
        _a1(ctx, C_LIMITS)[i], warnings, watched, _a1(ctx, C_TIMES), ctx[C_K0],
        ctx[C_LOG_EVERY], _row3(ctx, C_BUF, i)[0], arm_constraint,
    )  # fmt: skip
    saved[:] = arm_constraint
    results = _a2(ctx, C_RESULTS)[i]
    results[0], results[1], results[2] = done, verdict, residual


APPLY_SEGMENT = apply_segment.address  # the C function's address, for MjBatch.apply
