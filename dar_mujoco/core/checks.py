"""Plant-side compiled checks and read-outs: the welds' residual and the grasp forces from the
arms' constraint force (the MuJoCo plants), the closed chain's residual (the analytic plant)."""

from __future__ import annotations

import math

import numpy as np

from .. import formulas
from .arm import inline, jacobian_rows, jit, tips
from .layouts import GEO

G = GEO.at
_grasp_from_tips = inline(formulas.grasp_from_tip_force_entries)


@jit
def _weld_residual_sim(q, pose, geo, anchors, tip):
    """|tip - grasp point| (m) of the worse weld of one simulation (q (4,), pose (3,), anchors
    (2, 2) in the payload frame)."""
    tips(q, geo, tip)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    worst = 0.0
    for k in range(2):
        ax, ay = anchors[k, 0], anchors[k, 1]
        dx = tip[2 * k] - (pose[0] + c * ax - s * ay)
        dy = tip[2 * k + 1] - (pose[1] + s * ax + c * ay)
        worst = max(worst, math.sqrt(dx * dx + dy * dy))
    return worst


@jit
def weld_residual(q, pose, geo, anchors, tip):
    """The largest |tip_i - grasp point i| (m) over the simulations: tips from q (n, 4) on the
    geometry geo, grasp points anchors (n, 2, 2) in the payload frame (x, y) moved to the world
    by pose (n, 3). What a weld's translational residual measures. tip: a (4,) work array."""
    worst = 0.0
    for i in range(q.shape[0]):
        worst = max(worst, _weld_residual_sim(q[i], pose[i], geo, anchors[i], tip))
    return worst


@jit
def grasp_force_from_constraint(q, arm_force, yaw, geo, jac, tip, out):
    """out (4,) = F = [F1, Fs1y, F2, Fs2y] in the payload frame from the joint-space constraint
    force on the arms arm_force (4,) (MjData.qfrc_constraint at the arm joints): each arm's
    J^T f_tip = arm_force gives the force f_tip the payload exerts on its tip. jac (4, 4) and
    tip (4,): work arrays."""
    jacobian_rows(q, geo, jac)
    for arm in range(2):
        a, b = 2 * arm, 2 * arm + 1
        # [jxa jya; jxb jyb] f = [arm_force a, b]: the arm's transposed 2x2 block
        m11, m12, m21, m22 = jac[a, a], jac[b, a], jac[a, b], jac[b, b]
        det = m11 * m22 - m12 * m21
        tip[a] = (m22 * arm_force[a] - m12 * arm_force[b]) / det
        tip[b] = (m11 * arm_force[b] - m21 * arm_force[a]) / det
    c, s = math.cos(yaw), math.sin(yaw)
    out[0], out[1], out[2], out[3] = _grasp_from_tips(tip[0], tip[1], tip[2], tip[3], c, s)


@jit
def grasp_residuals(q, pose, geo, out):
    """out (n,) = the larger |tip_i - payload end_i| (m) of each simulation."""
    tip = np.empty(4)
    for i in range(q.shape[0]):
        tips(q[i], geo, tip)
        c, s = math.cos(pose[i, 2]), math.sin(pose[i, 2])
        half = geo[G.half]
        r1 = math.hypot(tip[0] - (pose[i, 0] + half * c), tip[1] - (pose[i, 1] + half * s))
        r2 = math.hypot(tip[2] - (pose[i, 0] - half * c), tip[3] - (pose[i, 1] - half * s))
        out[i] = max(r1, r2)
