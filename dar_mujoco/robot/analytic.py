"""The dual-arm robot's equations, corrected (see docs/errata.md), with a leading batch axis.

Every function takes arrays whose last axis is the natural one (theta: (..., 4)) and
broadcasts over any leading axes, so one call serves one state or a Monte Carlo batch.
Conventions (eq. 1): theta1, theta3 absolute from +x; theta2, theta4 relative; arm 1's
base at (+d2/2, 0) holding the payload's right end; arm 2's at (-d2/2, 0), the left end.

Free arms:        M(theta) theta_dd + c(theta, theta_d) + B theta_d = u + tau_F - T_d
Closed chain:     the same arms and the payload (x, y, yaw), with the four constraints
                  tip_i = payload end_i enforced by Lagrange multipliers.

Grasp forces use the paper's F = [F1, Fs1y, F2, Fs2y] in the payload's frame: F1, F2 the
squeeze (normal, > 0 pushes into the payload), Fs1y, Fs2y the in-plane tangential forces
each grasp applies to the payload. At yaw 0 the tips feel (+F1, -Fs1y) and (-F2, -Fs2y).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import formulas
from ..core.arm import geometry
from ..errors import KinematicsError
from ..params import RobotParams
from . import chain

# Two links of one arm: (first joint, second joint) indices into theta.
ARM_JOINTS = ((0, 1), (2, 3))


# The elbows-out branch of the printed theta(0): theta2 > 0 on arm 1, theta4 < 0 on arm 2.
ELBOWS_OUT = (1.0, -1.0)


def _arm_angles(theta: np.ndarray, arm: int) -> tuple[np.ndarray, np.ndarray]:
    a, b = ARM_JOINTS[arm]
    return theta[..., a], theta[..., a] + theta[..., b]


def mass_matrix(theta: np.ndarray, params: RobotParams) -> np.ndarray:
    """Joint-space inertia M(theta), (..., 4, 4), kg m^2; block-diagonal (one block an arm)."""
    theta = np.asarray(theta, dtype=float)
    coef = params.dynamic_coefficients
    m = np.zeros(theta.shape[:-1] + (4, 4))
    for arm, (a, b) in enumerate(ARM_JOINTS):
        m11, m12, m22 = formulas.arm_mass_entries(np.cos(theta[..., b]), *coef[3 * arm : 3 * arm + 3])
        m[..., a, a], m[..., a, b], m[..., b, a], m[..., b, b] = m11, m12, m12, m22
    return m


def mass_matrix_rate(theta: np.ndarray, dtheta: np.ndarray, params: RobotParams) -> np.ndarray:
    """dM/dt along the joint rates theta_d, (..., 4, 4), kg m^2/s; block-diagonal, as M."""
    theta, dtheta = np.asarray(theta, dtype=float), np.asarray(dtheta, dtype=float)
    coef = params.dynamic_coefficients
    out = np.zeros(np.broadcast_shapes(theta.shape, dtheta.shape)[:-1] + (4, 4))
    for arm, (a, b) in enumerate(ARM_JOINTS):
        d11, d12, d22 = formulas.arm_mass_rate_entries(
            np.sin(theta[..., b]), coef[3 * arm + 2], dtheta[..., b]
        )
        out[..., a, a], out[..., a, b], out[..., b, a], out[..., b, b] = d11, d12, d12, d22
    return out


def coriolis(theta: np.ndarray, dtheta: np.ndarray, params: RobotParams) -> np.ndarray:
    """Coriolis and centripetal torques c(theta, theta_d), (..., 4), N m; no friction."""
    theta, dtheta = np.asarray(theta, dtype=float), np.asarray(dtheta, dtype=float)
    coef = params.dynamic_coefficients
    out = np.empty(np.broadcast_shapes(theta.shape, dtheta.shape))
    for arm, (a, b) in enumerate(ARM_JOINTS):
        out[..., a], out[..., b] = formulas.arm_coriolis_entries(
            np.sin(theta[..., b]), coef[3 * arm + 2], dtheta[..., a], dtheta[..., b]
        )
    return out


def damping_torque(dtheta: np.ndarray, params: RobotParams) -> np.ndarray:
    """Viscous joint friction beta = B theta_d, (..., 4), N m."""
    return np.asarray(dtheta, dtype=float) * np.asarray(params.damping)


def tip_positions(theta: np.ndarray, params: RobotParams) -> np.ndarray:
    """Tip positions [[x1, y1], [x2, y2]], (..., 2, 2), m."""
    theta = np.asarray(theta, dtype=float)
    lengths, bases = params.link_length, params.base_positions
    tips = np.empty(theta.shape[:-1] + (2, 2))
    for arm in (0, 1):
        q1, q12 = _arm_angles(theta, arm)
        tips[..., arm, 0], tips[..., arm, 1] = formulas.arm_tip(
            bases[arm, 0], bases[arm, 1], lengths[2 * arm], lengths[2 * arm + 1], q1, q12
        )
    return tips


def tip_jacobians(theta: np.ndarray, params: RobotParams) -> np.ndarray:
    """J = d(x1, y1, x2, y2)/d(theta), (..., 4, 4): row per tip coordinate, column per joint."""
    theta = np.asarray(theta, dtype=float)
    lengths = params.link_length
    jac = np.zeros(theta.shape[:-1] + (4, 4))
    for arm in (0, 1):
        q1, q12 = _arm_angles(theta, arm)
        r = 2 * arm
        jac[..., r, r], jac[..., r, r + 1], jac[..., r + 1, r], jac[..., r + 1, r + 1] = (
            formulas.arm_jacobian_entries(lengths[r], lengths[r + 1], q1, q12)
        )
    return jac


def tip_bias_acceleration(theta: np.ndarray, dtheta: np.ndarray, params: RobotParams) -> np.ndarray:
    """J_dot theta_d: the tips' acceleration at theta_dd = 0, (..., 4), m/s^2."""
    theta, dtheta = np.asarray(theta, dtype=float), np.asarray(dtheta, dtype=float)
    lengths = params.link_length
    out = np.empty(np.broadcast_shapes(theta.shape, dtheta.shape))
    for arm in (0, 1):
        q1, q12 = _arm_angles(theta, arm)
        a, b = ARM_JOINTS[arm]
        w1 = dtheta[..., a]
        out[..., 2 * arm], out[..., 2 * arm + 1] = formulas.arm_tip_bias(
            lengths[2 * arm], lengths[2 * arm + 1], q1, q12, w1, w1 + dtheta[..., b]
        )
    return out


def tip_accelerations(
    theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray, params: RobotParams
) -> np.ndarray:
    """Tip accelerations J theta_dd + J_dot theta_d, (..., 2, 2), m/s^2."""
    jac = tip_jacobians(theta, params)
    acc = np.einsum("...ij,...j->...i", jac, np.asarray(ddtheta, dtype=float))
    acc = acc + tip_bias_acceleration(theta, dtheta, params)
    return acc.reshape(acc.shape[:-1] + (2, 2))


def forward_dynamics(
    theta: np.ndarray,
    dtheta: np.ndarray,
    u: np.ndarray,
    params: RobotParams,
    *,
    joint_force: np.ndarray | None = None,
) -> np.ndarray:
    """Free-arm accelerations from M theta_dd + c + B theta_d = u (+ joint_force), (..., 4).

    joint_force: any further joint torque (e.g. tau_F - T_d), (..., 4), N m.
    The compiled kernel dar_mujoco.robot.chain.free_arm_accelerations does the work.
    """
    tau = np.asarray(u, dtype=float)
    if joint_force is not None:
        tau = tau + joint_force
    batch, (theta, dtheta, tau) = _flat_rows((theta, 4), (dtheta, 4), (tau, 4))
    acc = np.empty_like(theta)
    chain.free_arm_accelerations(theta, dtheta, tau, geometry(params), acc)
    return acc.reshape(batch + (4,))


def _flat_rows(*arrays: tuple[np.ndarray, int]) -> tuple[tuple[int, ...], list[np.ndarray]]:
    """The broadcast leading axes of (array, last-axis size) pairs, and each array broadcast
    to them and flattened to contiguous float rows (N, size) for a kernel."""
    arrs = [np.asarray(a, dtype=float) for a, _ in arrays]
    batch = np.broadcast_shapes(*(a.shape[:-1] for a in arrs))
    rows = int(np.prod(batch, dtype=int))
    return batch, [
        np.ascontiguousarray(np.broadcast_to(a, batch + (size,))).reshape(rows, size)
        for a, (_, size) in zip(arrs, arrays, strict=True)
    ]


def _payload_axes(yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The payload's long axis (end 2 to end 1) and its in-plane normal, (..., 2) each."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c, s], axis=-1), np.stack([-s, c], axis=-1)


def tip_forces_from_grasp(grasp_force: np.ndarray, payload_yaw: np.ndarray | float = 0.0) -> np.ndarray:
    """World-frame forces the payload exerts on the tips, (..., 2, 2), from F (..., 4)."""
    f = np.asarray(grasp_force, dtype=float)
    axis, normal = _payload_axes(np.asarray(payload_yaw, dtype=float))
    tip1 = f[..., 0, None] * axis - f[..., 1, None] * normal
    tip2 = -f[..., 2, None] * axis - f[..., 3, None] * normal
    return np.stack([tip1, tip2], axis=-2)


def grasp_from_tip_forces(tip_forces: np.ndarray, payload_yaw: np.ndarray | float = 0.0) -> np.ndarray:
    """F = [F1, Fs1y, F2, Fs2y] in the payload frame, (..., 4), from tip forces (..., 2, 2)."""
    tf = np.asarray(tip_forces, dtype=float)
    yaw = np.asarray(payload_yaw, dtype=float)
    entries = formulas.grasp_from_tip_force_entries(
        tf[..., 0, 0], tf[..., 0, 1], tf[..., 1, 0], tf[..., 1, 1], np.cos(yaw), np.sin(yaw)
    )
    return np.stack(np.broadcast_arrays(*entries), axis=-1)


def grasp_torque(
    theta: np.ndarray,
    grasp_force: np.ndarray,
    params: RobotParams,
    *,
    payload_yaw: np.ndarray | float = 0.0,
) -> np.ndarray:
    """Joint torque tau_F of the grasp forces F = [F1, Fs1y, F2, Fs2y], (..., 4), N m.

    tau_F = J^T f_tips; at payload_yaw = 0, f_tips = [F1, -Fs1y, -F2, -Fs2y] (ERRATA).
    """
    tips = tip_forces_from_grasp(grasp_force, payload_yaw)
    flat = tips.reshape(tips.shape[:-2] + (4,))
    return np.einsum("...ji,...j->...i", tip_jacobians(theta, params), flat)


def payload_pose(theta: np.ndarray, params: RobotParams) -> np.ndarray:
    """Payload (x, y, yaw) implied by the tips, (..., 3): midpoint and tip-2-to-tip-1 angle."""
    tips = tip_positions(theta, params)
    centre = tips.mean(axis=-2)
    diff = tips[..., 0, :] - tips[..., 1, :]
    return np.concatenate([centre, np.arctan2(diff[..., 1], diff[..., 0])[..., None]], axis=-1)


def payload_acceleration(
    theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray, params: RobotParams
) -> np.ndarray:
    """(x_m_dd, y_m_dd), (..., 2), m/s^2: eq. 4 (from arm 1) and eq. 5 (from arm 2), corrected.

    With the payload horizontal (yaw 0) its centre moves as either tip; the paper takes x
    from arm 1 and y from arm 2.
    """
    acc = tip_accelerations(theta, dtheta, ddtheta, params)
    return np.stack([acc[..., 0, 0], acc[..., 1, 1]], axis=-1)


def grasp_forces(payload_acc: np.ndarray, params: RobotParams, *, margin: float = 1.0) -> np.ndarray:
    """F = [F1, Fs1y, F2, Fs2y] of eq. 8 / eq. 10 for payload accelerations (..., 2), N.

    The squeeze is margin / mu * sqrt((m y_dd / 2)^2 + (m g / 2)^2); margin = 1 is the
    paper's (exactly on the friction cone of eq. 6), margin > 1 keeps a safety factor.
    """
    acc = np.asarray(payload_acc, dtype=float)
    m, mu = params.payload_mass, params.friction_coefficient
    xdd, ydd = acc[..., 0], acc[..., 1]
    tangential = m * ydd / 2
    squeeze = margin / mu * np.hypot(tangential, params.payload_weight_share)
    push = m * xdd
    f1 = np.where(xdd >= 0, squeeze, squeeze - push)
    f2 = np.where(xdd >= 0, squeeze + push, squeeze)
    return np.stack([f1, tangential, f2, tangential], axis=-1)


def friction_required(
    grasp_force: np.ndarray, params: RobotParams, vertical: np.ndarray | None = None
) -> np.ndarray:
    """Friction coefficient each grasp needs, sqrt(Fsy^2 + V^2) / F, (..., 2): mu divided by
    friction_margin. Infinite where the squeeze is not positive (the grasp is in tension or
    slack). V: each grasp's vertical load, vertical (..., 2) N where measured (the contact
    grasp's pads), else m g / 2."""
    with np.errstate(divide="ignore"):
        return params.friction_coefficient / friction_margin(grasp_force, params, vertical)


def friction_margin(
    grasp_force: np.ndarray, params: RobotParams, vertical: np.ndarray | None = None
) -> np.ndarray:
    """formulas.friction_margin of each grasp of F = [F1, Fs1y, F2, Fs2y] (..., 4), (..., 2),
    with each grasp's vertical load vertical (..., 2) N where measured (None: m g / 2 each). A
    measured grasp that neither squeezes nor carries anything (a pad off the payload) has
    margin 0, as the loop's tally counts it (core.tally)."""
    f = np.asarray(grasp_force, dtype=float)
    mu = params.friction_coefficient
    load = params.payload_weight_share if vertical is None else np.asarray(vertical, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        margin = formulas.friction_margin(f[..., [0, 2]], f[..., [1, 3]], mu, load)
    return margin if vertical is None else np.nan_to_num(margin, nan=0.0, posinf=np.inf)


def inverse_kinematics(
    tips: np.ndarray,
    params: RobotParams,
    *,
    elbow: tuple[float, float] = ELBOWS_OUT,
    singular_tol: float = 1e-9,
) -> np.ndarray:
    """Joint angles that put the tips at `tips` (..., 2, 2), on the given elbow branch, (..., 4).

    elbow: the sign of theta2 and of theta4 (default: elbows out, as the printed theta(0)).
    Raises KinematicsError for a point out of reach or at a singularity (arm straight or
    folded), naming the first such point.
    """
    tips = np.asarray(tips, dtype=float)
    lengths, bases = params.link_length, params.base_positions
    out = np.empty(tips.shape[:-2] + (4,))
    for arm in (0, 1):
        la, lb = lengths[2 * arm], lengths[2 * arm + 1]
        r = tips[..., arm, :] - bases[arm]
        cos_q2 = (np.sum(r * r, axis=-1) - la**2 - lb**2) / (2 * la * lb)
        bad = ~(np.abs(cos_q2) < 1 - singular_tol)
        if np.any(bad):
            point = tips[..., arm, :][bad][0] if np.ndim(bad) else tips[arm]
            dist = float(np.hypot(*(point - bases[arm])))
            kind = "out of reach" if dist > la + lb or dist < abs(la - lb) else "singular"
            raise KinematicsError(
                f"arm {arm + 1}: tip point ({point[0]:.6g}, {point[1]:.6g}) is {kind} "
                f"(distance {dist:.6g} m from the base; the arm reaches {abs(la - lb):.6g} to "
                f"{la + lb:.6g} m, singular at either end)"
            )
        q2 = elbow[arm] * np.arccos(cos_q2)
        q1 = np.arctan2(r[..., 1], r[..., 0]) - np.arctan2(lb * np.sin(q2), la + lb * np.cos(q2))
        out[..., 2 * arm], out[..., 2 * arm + 1] = q1, q2
    return out


def solve_tip_jacobian(theta: np.ndarray, rhs: np.ndarray, params: RobotParams) -> np.ndarray:
    """x with J(theta) x = rhs, (..., 4), for rhs (..., 4) in tip coordinates (x1, y1, x2, y2).

    J is block-diagonal (one 2x2 block an arm), so each block is inverted in closed form; a
    singular arm (straight or folded) gives inf or nan.
    """
    theta, rhs = np.asarray(theta, dtype=float), np.asarray(rhs, dtype=float)
    lengths = params.link_length
    out = np.empty(np.broadcast_shapes(theta.shape, rhs.shape))
    with np.errstate(divide="ignore", invalid="ignore"):
        for arm in (0, 1):
            q1, q12 = _arm_angles(theta, arm)
            a, b = 2 * arm, 2 * arm + 1
            jx1, jx2, jy1, jy2 = formulas.arm_jacobian_entries(lengths[a], lengths[b], q1, q12)
            det = jx1 * jy2 - jx2 * jy1
            out[..., a] = (jy2 * rhs[..., a] - jx2 * rhs[..., b]) / det
            out[..., b] = (jx1 * rhs[..., b] - jy1 * rhs[..., a]) / det
    return out


def joint_velocities(theta: np.ndarray, tip_velocities: np.ndarray, params: RobotParams) -> np.ndarray:
    """theta_d = J^-1 v_tips for tip velocities (..., 2, 2), (..., 4), rad/s."""
    v = np.asarray(tip_velocities, dtype=float)
    return solve_tip_jacobian(theta, v.reshape(v.shape[:-2] + (4,)), params)


# ---------------------------------------------------------------------------------------
# The closed chain: arms + payload, the grasp held by Lagrange multipliers.


def payload_ends(pose: np.ndarray, params: RobotParams) -> np.ndarray:
    """Payload end points [[end1 (right)], [end2 (left)]], (..., 2, 2), for pose (..., 3)."""
    pose = np.asarray(pose, dtype=float)
    axis, _ = _payload_axes(pose[..., 2])
    half = params.payload_length / 2
    centre = pose[..., :2]
    return np.stack([centre + half * axis, centre - half * axis], axis=-2)


def closed_chain_state(
    pose: np.ndarray, pose_rate: np.ndarray, params: RobotParams, *, elbow: tuple[float, float] = ELBOWS_OUT
) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles and rates (..., 4) that hold the payload at pose (x, y, yaw), moving at pose_rate."""
    pose, pose_rate = np.asarray(pose, dtype=float), np.asarray(pose_rate, dtype=float)
    theta = inverse_kinematics(payload_ends(pose, params), params, elbow=elbow)
    axis, normal = _payload_axes(pose[..., 2])
    half = params.payload_length / 2
    lin, yaw_rate = pose_rate[..., :2], pose_rate[..., 2, None]
    ends_vel = np.stack([lin + half * yaw_rate * normal, lin - half * yaw_rate * normal], axis=-2)
    return theta, joint_velocities(theta, ends_vel, params)


def chain_mass_matrix(
    theta: np.ndarray, params: RobotParams, batch: tuple[int, ...] | None = None
) -> np.ndarray:
    """Inertia of q = (theta, payload x, y, yaw), (..., 7, 7): the arms' M and diag(m, m, I_p)."""
    theta = np.asarray(theta, dtype=float)
    batch = theta.shape[:-1] if batch is None else batch
    mass = np.zeros(batch + (7, 7))
    mass[..., :4, :4] = mass_matrix(theta, params)
    mass[..., 4, 4] = mass[..., 5, 5] = params.payload_mass
    mass[..., 6, 6] = params.payload_inertia
    return mass


def grasp_constraint_jacobian(theta: np.ndarray, pose: np.ndarray, params: RobotParams) -> np.ndarray:
    """G = d(tip_i - end_i)/dq for q = (theta, payload x, y, yaw), (..., 4, 7).

    Rows: x, y of grasp 1 then of grasp 2. G^T lambda is the generalized force of tip
    forces lambda (..., 4) on the arms and of -lambda on the payload's ends.
    """
    theta, pose = np.asarray(theta, dtype=float), np.asarray(pose, dtype=float)
    batch = np.broadcast_shapes(theta.shape[:-1], pose.shape[:-1])
    half, yaw = params.payload_length / 2, pose[..., 2]
    c, s = np.cos(yaw), np.sin(yaw)
    g = np.zeros(batch + (4, 7))
    g[..., :, :4] = tip_jacobians(theta, params)
    for end, sign in ((0, 1.0), (1, -1.0)):
        r = 2 * end
        g[..., r, 4] = g[..., r + 1, 5] = -1.0
        g[..., r, 6] = sign * half * s
        g[..., r + 1, 6] = -sign * half * c
    return g


@dataclass(frozen=True)
class ClosedChainAcceleration:
    """Result of closed_chain_dynamics; shapes for a batch (...,)."""

    joint_acc: np.ndarray  # (..., 4), rad/s^2
    payload_acc: np.ndarray  # (..., 3): x_dd, y_dd (m/s^2), yaw_dd (rad/s^2)
    tip_forces: np.ndarray  # (..., 2, 2): world-frame force of the payload on each tip, N
    grasp_force: np.ndarray  # (..., 4): [F1, Fs1y, F2, Fs2y] in the payload frame, N


def closed_chain_dynamics(
    theta: np.ndarray,
    dtheta: np.ndarray,
    pose: np.ndarray,
    pose_rate: np.ndarray,
    u: np.ndarray,
    params: RobotParams,
    *,
    joint_force: np.ndarray | None = None,
    payload_force: np.ndarray | None = None,
    constraint_acceleration: np.ndarray | None = None,
) -> ClosedChainAcceleration:
    """Constrained forward dynamics of the grasped chain by Lagrange multipliers.

    Coordinates q = (theta (4), payload x, y, yaw); M_q q_dd = tau - bias + G^T lambda with
    G q_dd = -G_dot q_d for the constraints tip_i - end_i = 0 (4 rows). lambda is the force
    on the tips. joint_force: extra joint torque (..., 4); payload_force: (fx, fy, mz)
    applied to the payload, (..., 3); constraint_acceleration: a term added to the right of
    G q_dd = -G_dot q_d (..., 4), e.g. Baumgarte's -2w G q_d - w^2 (tip - end) for integration.
    The compiled kernel dar_mujoco.robot.chain.closed_chain_accelerations does the work.
    """
    tau = np.asarray(u, dtype=float)
    if joint_force is not None:
        tau = tau + joint_force
    wrench = np.zeros(3) if payload_force is None else payload_force
    extra = np.zeros(4) if constraint_acceleration is None else constraint_acceleration
    batch, (theta, dtheta, pose, pose_rate, tau, wrench, extra) = _flat_rows(
        (theta, 4), (dtheta, 4), (pose, 3), (pose_rate, 3), (tau, 4), (wrench, 3), (extra, 4)
    )
    acc, lam, force = np.empty((len(theta), 7)), np.empty_like(theta), np.empty_like(theta)
    chain.closed_chain_accelerations(
        theta, dtheta, pose, pose_rate, tau, wrench, extra, chain.chain_geometry(params), acc, lam, force
    )
    return ClosedChainAcceleration(
        joint_acc=acc[:, :4].reshape(batch + (4,)),
        payload_acc=acc[:, 4:].reshape(batch + (3,)),
        tip_forces=lam.reshape(batch + (2, 2)),
        grasp_force=force.reshape(batch + (4,)),
    )
