"""The closed loop's inner steps as one compiled loop: a built-in law and MuJoCo's mj_step.

Between two logged rows the runner has nothing to do but call the law and step the physics;
`run_steps` does that in numba, calling the law kernels of dar_mujoco.kernels (the same ones
the numpy API and the batch use) and MuJoCo's C function mj_step by its address
(dar_mujoco.native), on the MjModel/MjData addresses of the plant. It stops early at a
non-finite state or command, or at a grasp stretched past its limit, and says which step.

If MuJoCo's shared library cannot be found (an unusual build), native.MJ_STEP is None and
the runner steps from Python instead: slower, with the same results.

dar_mujoco.segment runs the same loop for one simulation of a batch, on the batch's threads.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import kernels, native

LAW_IDS = {kernels.pd_law: 0, kernels.computed_torque_law: 1, kernels.dsc_law: 2, kernels.rbfn_dsc_law: 3}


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
        for i in range(q.shape[0]):
            for k in range(4):
                qm[i, k], dqm[i, k] = q[i, k], dq[i, k]
                if noisy:
                    qm[i, k] += noise_q[j, i, k]
                    dqm[i, k] += noise_dq[j, i, k]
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
