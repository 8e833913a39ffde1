"""Joint references from a path in task space, for any robot: the tips' positions over time
turned into joint angles, rates and accelerations by the robot's inverse kinematics on its
nominal model (MuJoCo's Jacobians: dar_mujoco.core.nominal), computed once before a run.

- Angles: damped least squares, sample after sample from the last answer, to `tol` (1e-12 m
  by default), with a redundant robot's spare freedom drawn toward a posture (its null-space
  projection; the start by default). A sample it cannot reach (out of reach, a singular
  pose, a path too fast for the iterations) is refused in one line naming its time.
- Rates and accelerations: dq = J^+ dp + N dq_n and ddq = J^+ (ddp - Jdot dq) + N ddq_n, exact
  in task space (J dq = dp, J ddq + Jdot dq = ddp) from the path's own derivatives; the
  null-space parts N dq_n, N ddq_n (zero for a robot with no spare joint) are the angles'
  finite differences in time, projected into J's null space.
"""

from __future__ import annotations

import numpy as np

from ..core import nominal as core
from ..errors import KinematicsError
from .nominal import NominalModel

TOL = 1e-12  # m: how close each tip must come to its path
ITERATIONS = 100  # per sample
DAMPING = 1e-6  # m: the least squares' damping (keeps a step finite near a singular pose)
POSTURE_GAIN = 0.5  # share of the posture error a step removes in the null space


def joint_path(
    nominal: NominalModel,
    t: np.ndarray,
    tips: np.ndarray,
    dtips: np.ndarray,
    ddtips: np.ndarray,
    q_start: np.ndarray,
    *,
    posture: np.ndarray | None = None,
    tol: float = TOL,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, dq, ddq), each (T, n), that move the robot's tips along tips (T, tips, d) with
    rates dtips and accelerations ddtips (d = 2: x, y, a planar robot's; 3: x, y, z), at the
    times t (T,) (evenly spaced or not), from the angles q_start (n,). KinematicsError, in one
    line, at the first time the path cannot be followed."""
    t = np.asarray(t, dtype=float)
    tips, dtips, ddtips = (np.asarray(a, dtype=float) for a in (tips, dtips, ddtips))
    count, d = t.size, tips.shape[-1]
    if tips.shape != (count, len(nominal.robot.tips), d) or d not in (2, 3) or dtips.shape != tips.shape:
        raise ValueError(f"tips: expected ({count}, {len(nominal.robot.tips)}, 2 or 3), got {tips.shape}")
    axes = np.arange(d)
    targets = np.zeros((count, tips.shape[1], 3))
    targets[..., :d] = tips
    q = np.array(q_start, dtype=float)
    posture = q.copy() if posture is None else np.array(posture, dtype=float)
    out = np.empty((count, nominal.n))
    k, residual = core.solve_path(
        nominal.nom, targets, axes, q, posture, POSTURE_GAIN, DAMPING, tol, ITERATIONS, out
    )
    if k >= 0:
        raise KinematicsError(
            f"the tips' path cannot be followed at t = {t[k]:.6g} s: a tip stays {residual:.3g} m from it "
            f"after {ITERATIONS} iterations (out of reach, or through a singular pose)"
        )
    m = tips.shape[1] * d
    jac, jdq = np.empty((count, m, nominal.n)), np.empty((count, m))
    zero = np.zeros_like(out)
    core.path_jacobians(nominal.nom, out, zero, axes, jac, jdq)
    pinv = np.linalg.pinv(jac)
    null = np.eye(nominal.n) - pinv @ jac
    fd = np.gradient(out, t, axis=0, edge_order=2) if count > 2 else np.zeros_like(out)
    dq = np.einsum("kjm,km->kj", pinv, dtips.reshape(count, m)) + np.einsum("kij,kj->ki", null, fd)
    core.path_jacobians(nominal.nom, out, dq, axes, jac, jdq)
    fdd = np.gradient(dq, t, axis=0, edge_order=2) if count > 2 else np.zeros_like(out)
    ddq = np.einsum("kjm,km->kj", pinv, ddtips.reshape(count, m) - jdq) + np.einsum("kij,kj->ki", null, fdd)
    return out, dq, ddq


REACH_STEPS = 50  # samples of the straight line from the home pose's tips to the first point


def reach(nominal: NominalModel, tips: np.ndarray, q_home: np.ndarray) -> np.ndarray:
    """The joint angles (n,) that put the tips at tips (tips, d), found from the pose q_home
    along the straight line from its tips (so that the answer keeps q_home's branch: elbow up
    or down), with q_home as the posture of a redundant robot. KinematicsError, in one line,
    where the point cannot be reached."""
    tips = np.asarray(tips, dtype=float)
    d = tips.shape[-1]
    start = nominal.tip_positions(q_home)[:, :d]
    s = np.linspace(0.0, 1.0, REACH_STEPS)[:, None, None]
    line = start + s * (tips - start)
    zero = np.zeros_like(line)
    try:
        q, _, _ = joint_path(nominal, s[:, 0, 0], line, zero, zero, q_home, posture=q_home)
    except KinematicsError:
        raise KinematicsError(
            f"the tips' first point {np.round(tips, 6).tolist()} cannot be reached from the robot's "
            "home pose (out of reach, or through a singular pose; a robot file's [[arms]] home sets it)"
        ) from None
    return q[-1]
