"""Compiled (numba) dynamics of the free arms and of the grasped closed chain, and the RK4 steps
of the `analytic` and `paper` plants.

This is the one implementation of both dynamics: dar_mujoco.robot.analytic.forward_dynamics and
closed_chain_dynamics are numpy wrappers over the batch kernels here, and the plants step
their simulations through the RK4 kernels, which call the same single-simulation pieces. The
arm formulas (M, c, J, tips, J_dot q_dot) come from dar_mujoco.formulas, compiled once in
dar_mujoco.core.arm (tip bias here); the small solves are written out: each arm's 2x2 inertia
block is inverted in closed form, the 4x4 Schur complement G M^-1 G^T (symmetric positive
definite away from singular arms) is solved by Cholesky.

Layouts (float64):

- cg (CHAIN_SIZE,): core.arm.geometry of the robot, then the payload's mass and inertia
  about z; see `chain_geometry`.
- the closed chain's coordinates q = (theta (4), payload x, y, yaw); the constraints are
  tip_i - end_i = 0, rows x1, y1, x2, y2 (end 1 = centre + d1/2 (cos yaw, sin yaw), the
  payload's right end, held by arm 1); lambda is the world-frame force of the payload on the
  tips, F = [F1, Fs1y, F2, Fs2y] the same force in the payload frame (dar_mujoco.robot.analytic).
- the analytic plant's state x (n, 14): theta, payload pose, theta_d, payload rate.
- the paper plant's state x (n, 8): theta, theta_d.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.arm import cholesky_solve, geometry
from ..core.arm import coriolis_entries as _coriolis
from ..core.arm import jacobian_entries as _jacobian
from ..core.arm import jit as _jit
from ..core.arm import mass_entries as _mass
from ..core.arm import tip as _tip
from ..core.arm import tip_bias as _tip_bias
from ..core.arm import tips as _tips
from ..core.checks import grasp_residuals
from ..core.laws import grasp_torque
from ..core.layouts import ANALYTIC_STATE, CHAIN, PAPER_STATE
from ..params import RobotParams

# cg (layouts.CHAIN): the geo vector, then the payload's mass (kg) and inertia about z (kg m^2).
GEO_COEF, GEO_DAMPING, GEO_LENGTH, GEO_BASE, GEO_HALF, CG_MASS, CG_INERTIA = CHAIN.at
CHAIN_SIZE = CHAIN.size
# The analytic plant's state columns (layouts.ANALYTIC_STATE).
X_THETA, X_POSE, X_DTHETA, X_RATE = ANALYTIC_STATE.at
X_SIZE = ANALYTIC_STATE.size
# The paper plant's state columns (layouts.PAPER_STATE).
P_THETA, P_DTHETA = PAPER_STATE.at
P_SIZE = PAPER_STATE.size


def chain_geometry(params: RobotParams) -> np.ndarray:
    """The cg vector (CHAIN_SIZE,) of a RobotParams."""
    return np.concatenate([geometry(params), [params.payload_mass, params.payload_inertia]])


# -- one simulation -----------------------------------------------------------------------------


@_jit
def _arm_block(q, dq, tau, geo, arm):
    """One arm's inverse inertia block (i11, i12, i22) and free accelerations (acc_a, acc_b) =
    M_arm^-1 (tau - c - B dq), the 2x2 block inverted in closed form."""
    a, b = 2 * arm, 2 * arm + 1
    c = GEO_COEF + 3 * arm
    m11, m12, m22 = _mass(math.cos(q[b]), geo[c], geo[c + 1], geo[c + 2])
    ca, cb = _coriolis(math.sin(q[b]), geo[c + 2], dq[a], dq[b])
    ra = tau[a] - ca - geo[GEO_DAMPING + a] * dq[a]
    rb = tau[b] - cb - geo[GEO_DAMPING + b] * dq[b]
    det = m11 * m22 - m12 * m12
    i11, i12, i22 = m22 / det, -m12 / det, m11 / det
    return i11, i12, i22, i11 * ra + i12 * rb, i12 * ra + i22 * rb


@_jit
def _free_arm(q, dq, tau, geo, acc):
    """acc[:4] = M(q)^-1 (tau - c(q, dq) - B dq): the free arms."""
    for arm in range(2):
        _, _, _, acc[2 * arm], acc[2 * arm + 1] = _arm_block(q, dq, tau, geo, arm)


@_jit
def _chain_work():
    """Scratch for _chain_acc: g (4, 7), mg (7, 4), schur (4, 4), rhs (4)."""
    return np.empty((4, 7)), np.empty((7, 4)), np.empty((4, 4)), np.empty(4)


@_jit
def _chain_acc(q, dq, pose, rate, tau, wrench, extra, w, cg, acc, lam, force, work):
    """The grasped chain's accelerations by Lagrange multipliers, one simulation.

    M_q q_dd = (tau - c - B dq, wrench) + G^T lam with G q_dd = -G_dot q_d + extra, and with
    w != 0 Baumgarte's -2 w G q_d - w^2 (tip - end) added to the right; tau (4) the joint
    torque, wrench (3) the payload's (fx, fy, mz). Writes acc (7), lam (4: the force on the
    tips, world frame) and force (4: F in the payload frame); work is _chain_work's scratch.
    """
    g, mg, schur, rhs = work
    half, mass, inertia = cg[GEO_HALF], cg[CG_MASS], cg[CG_INERTIA]
    cy, sy = math.cos(pose[2]), math.sin(pose[2])
    g[:, :] = 0.0
    mg[:, :] = 0.0
    for arm in range(2):
        a, b = 2 * arm, 2 * arm + 1
        la, lb = cg[GEO_LENGTH + a], cg[GEO_LENGTH + b]
        q1, q12 = q[a], q[a] + q[b]
        w1 = dq[a]
        # the free acceleration and the inverse of the arm's block
        i11, i12, i22, acc[a], acc[b] = _arm_block(q, dq, tau, cg, arm)
        # this arm's rows of G (tip x, y: rows a, b) and its block of M^-1 G^T
        jx1, jx2, jy1, jy2 = _jacobian(la, lb, q1, q12)
        g[a, a], g[a, b], g[b, a], g[b, b] = jx1, jx2, jy1, jy2
        mg[a, a], mg[b, a] = i11 * jx1 + i12 * jx2, i12 * jx1 + i22 * jx2
        mg[a, b], mg[b, b] = i11 * jy1 + i12 * jy2, i12 * jy1 + i22 * jy2
        # the payload end's columns: d(tip - end)/d(x, y, yaw)
        sign = 1.0 if arm == 0 else -1.0
        g[a, 4], g[b, 5] = -1.0, -1.0
        g[a, 6], g[b, 6] = sign * half * sy, -sign * half * cy
        mg[4, a], mg[5, b] = -1.0 / mass, -1.0 / mass
        mg[6, a], mg[6, b] = g[a, 6] / inertia, g[b, 6] / inertia
        # rhs = -G_dot q_d + extra: the tip's J_dot q_dot minus the end's centripetal part
        bx, by = _tip_bias(la, lb, q1, q12, w1, w1 + dq[b])
        ex, ey = -sign * half * cy * rate[2] * rate[2], -sign * half * sy * rate[2] * rate[2]
        rhs[a] = -(bx - ex) + extra[a]
        rhs[b] = -(by - ey) + extra[b]
        if w != 0.0:
            tx, ty = _tip(cg[GEO_BASE + a], cg[GEO_BASE + b], la, lb, q1, q12)
            rx = tx - (pose[0] + sign * half * cy)
            ry = ty - (pose[1] + sign * half * sy)
            vx = jx1 * dq[a] + jx2 * dq[b] - rate[0] + g[a, 6] * rate[2]
            vy = jy1 * dq[a] + jy2 * dq[b] - rate[1] + g[b, 6] * rate[2]
            rhs[a] += -2.0 * w * vx - w * w * rx
            rhs[b] += -2.0 * w * vy - w * w * ry
    acc[4], acc[5], acc[6] = wrench[0] / mass, wrench[1] / mass, wrench[2] / inertia
    for r in range(4):
        for j in range(7):
            rhs[r] -= g[r, j] * acc[j]
        for k in range(4):
            v = 0.0
            for j in range(7):
                v += g[r, j] * mg[j, k]
            schur[r, k] = v
    cholesky_solve(schur, rhs, lam)
    for j in range(7):
        for k in range(4):
            acc[j] += mg[j, k] * lam[k]
    # F: tip 1 feels F1 along the payload axis (cy, sy) and -Fs1y along its normal (-sy, cy);
    # tip 2 feels -F2 along the axis and -Fs2y along the normal.
    force[0] = lam[0] * cy + lam[1] * sy
    force[1] = lam[0] * sy - lam[1] * cy
    force[2] = -(lam[2] * cy + lam[3] * sy)
    force[3] = lam[2] * sy - lam[3] * cy


@_jit
def _paper_pose(q, geo, tips, pose):
    """The payload (x, y, yaw) the tips define (their midpoint, the tip-2-to-tip-1 angle), and
    returns | |p1 - p2| - d1 | / 2, the paper plant's grasp violation."""
    _tips(q, geo, tips)
    dx, dy = tips[0] - tips[2], tips[1] - tips[3]
    pose[0], pose[1] = (tips[0] + tips[2]) / 2, (tips[1] + tips[3]) / 2
    pose[2] = math.atan2(dy, dx)
    return abs(math.sqrt(dx * dx + dy * dy) - 2.0 * geo[GEO_HALF]) / 2


# -- batch kernels for dar_mujoco.robot.analytic ----------------------------------------------------


@_jit
def free_arm_accelerations(q, dq, tau, geo, acc):
    """acc (N, 4) = M^-1 (tau - c - B dq) row by row; q, dq, tau (N, 4)."""
    for i in range(q.shape[0]):
        _free_arm(q[i], dq[i], tau[i], geo, acc[i])


@_jit
def closed_chain_accelerations(q, dq, pose, rate, tau, wrench, extra, cg, acc, lam, force):
    """The grasped chain row by row (N simulations): q, dq, tau (N, 4); pose, rate, wrench
    (N, 3); extra (N, 4) added to the constraint acceleration. Writes acc (N, 7), lam (N, 4),
    force (N, 4); see _chain_acc."""
    work = _chain_work()
    for i in range(q.shape[0]):
        _chain_acc(
            q[i],
            dq[i],
            pose[i],
            rate[i],
            tau[i],
            wrench[i],
            extra[i],
            0.0,
            cg,
            acc[i],
            lam[i],
            force[i],
            work,
        )


# -- the plants' RK4 steps ----------------------------------------------------------------------


@_jit
def _rk4_stage(x, k, h, out):
    """out = x + h k."""
    for j in range(x.shape[0]):
        out[j] = x[j] + h * k[j]


@_jit
def _rk4_finish(x, k1, k2, k3, k4, h):
    """x <- x + h / 6 (k1 + 2 k2 + 2 k3 + k4)."""
    for j in range(x.shape[0]):
        x[j] = x[j] + h / 6 * (k1[j] + 2 * k2[j] + 2 * k3[j] + k4[j])


@_jit
def _analytic_derivative(xs, u, joint, wrench, grasped, w, cg, k, force, work):
    """k (14) = d/dt of the analytic plant's state xs (14); force <- F when grasped."""
    tau, lam, zero, chain = work
    for j in range(4):
        tau[j] = u[j] + joint[j]
    k[:7] = xs[X_DTHETA:]
    q, dq = xs[X_THETA:X_POSE], xs[X_DTHETA:X_RATE]
    if grasped:
        _chain_acc(
            q, dq, xs[X_POSE:X_DTHETA], xs[X_RATE:], tau, wrench, zero, w, cg, k[7:], lam, force, chain
        )
    else:
        _free_arm(q, dq, tau, cg, k[7:])
        k[11], k[12], k[13] = wrench[0] / cg[CG_MASS], wrench[1] / cg[CG_MASS], wrench[2] / cg[CG_INERTIA]


@_jit
def analytic_advance(x, u, joint, wrench, h, grasped, w, cg, forces, violation):
    """The analytic plant over len(joint) RK4 steps of h (s): x (n, 14) in place, motor
    torques u (n, 4) held, joint (steps, n, 4) N m and wrench (steps, n, 3) the disturbance
    of each step (held over it); grasped: the chain by Lagrange multipliers with Baumgarte
    rate w (1/s), else free arms and a free payload. forces (n, 4) <- F at the first stage of
    the first step, the state the period starts from (left alone when not grasped); violation
    (n,) <- max |tip_i - end_i| after the steps (0 when not grasped). Returns the largest violation."""
    stages = np.empty((5, X_SIZE))
    k1, k2, k3, k4, xs = stages[0], stages[1], stages[2], stages[3], stages[4]
    force = np.empty(4)
    work = (np.empty(4), np.empty(4), np.zeros(4), _chain_work())
    for i in range(x.shape[0]):
        xi, ui = x[i], u[i]
        for s in range(joint.shape[0]):
            jt, wr = joint[s, i], wrench[s, i]
            _analytic_derivative(xi, ui, jt, wr, grasped, w, cg, k1, force, work)
            if grasped and s == 0:
                forces[i, :] = force
            _rk4_stage(xi, k1, h / 2, xs)
            _analytic_derivative(xs, ui, jt, wr, grasped, w, cg, k2, force, work)
            _rk4_stage(xi, k2, h / 2, xs)
            _analytic_derivative(xs, ui, jt, wr, grasped, w, cg, k3, force, work)
            _rk4_stage(xi, k3, h, xs)
            _analytic_derivative(xs, ui, jt, wr, grasped, w, cg, k4, force, work)
            _rk4_finish(xi, k1, k2, k3, k4, h)
    return analytic_violation(x, grasped, cg, violation)


@_jit
def analytic_violation(x, grasped, cg, violation):
    """violation (n,) = the larger |tip_i - end_i| (m) of each state x (n, 14), 0 when not
    grasped; returns the largest."""
    if grasped:
        grasp_residuals(x[:, X_THETA:X_POSE], x[:, X_POSE:X_DTHETA], cg, violation)
    else:
        violation[:] = 0.0
    return violation.max()


@_jit
def _paper_derivative(xs, u, joint, grasp_force, grasped, geo, k, work):
    """k (8) = d/dt of the paper plant's state xs (8) (eq. 12) under the grasp forces
    F = grasp_force (4,) when grasped."""
    tau, tau_f, jac = work
    for j in range(4):
        tau[j] = u[j] + joint[j]
    q = xs[P_THETA:P_DTHETA]
    if grasped:
        f = grasp_force
        grasp_torque(q, f[0], f[1], f[2], f[3], 0.0, geo, jac, tau_f)  # the paper's payload: yaw 0
        for j in range(4):
            tau[j] += tau_f[j]
    k[:4] = xs[P_DTHETA:]
    _free_arm(q, xs[P_DTHETA:], tau, geo, k[4:])


@_jit
def paper_advance(x, u, joint, h, table, grasped, geo, centre, forces, pose, violation):
    """The paper plant over len(joint) RK4 steps of h (s): x (n, 8) in place, u (n, 4) held,
    joint (steps, n, 4) N m held over each step. table (2 steps + 1, 4): the grasp forces F of
    eq. 8/10 at t + m h / 2 (used when grasped, else F = 0), tau_F = J^T f_tips(F) at yaw 0.
    forces (n, 4) <- F at the start of the first step; pose (n, 3) and violation (n,) <- see
    paper_pose, whose value it returns."""
    stages = np.empty((5, P_SIZE))
    k1, k2, k3, k4, xs = stages[0], stages[1], stages[2], stages[3], stages[4]
    work = (np.empty(4), np.empty(4), np.empty((4, 4)))
    steps = joint.shape[0]
    for i in range(x.shape[0]):
        xi, ui = x[i], u[i]
        for s in range(steps):
            jt = joint[s, i]
            f0, fh, f1 = table[2 * s], table[2 * s + 1], table[2 * s + 2]
            _paper_derivative(xi, ui, jt, f0, grasped, geo, k1, work)
            _rk4_stage(xi, k1, h / 2, xs)
            _paper_derivative(xs, ui, jt, fh, grasped, geo, k2, work)
            _rk4_stage(xi, k2, h / 2, xs)
            _paper_derivative(xs, ui, jt, fh, grasped, geo, k3, work)
            _rk4_stage(xi, k3, h, xs)
            _paper_derivative(xs, ui, jt, f1, grasped, geo, k4, work)
            _rk4_finish(xi, k1, k2, k3, k4, h)
        for j in range(4):
            forces[i, j] = table[0, j] if grasped else 0.0
    return paper_pose(x, grasped, geo, centre, pose, violation)


@_jit
def paper_pose(x, grasped, geo, centre, pose, violation):
    """The paper plant's payload pose (n, 3) and grasp violation (n,) for states x (n, 8):
    when grasped, the pose the tips define (analytic.payload_pose) and | |p1 - p2| - d1 | / 2;
    before, the grasp centre (centre (2,), yaw 0) and 0. Returns the largest violation."""
    tips = np.empty(4)
    for i in range(x.shape[0]):
        if grasped:
            violation[i] = _paper_pose(x[i, P_THETA:P_DTHETA], geo, tips, pose[i])
        else:
            pose[i, 0], pose[i, 1], pose[i, 2] = centre[0], centre[1], 0.0
            violation[i] = 0.0
    return violation.max()
