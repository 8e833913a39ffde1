"""The paper's formulas exactly as printed, misprints included, to measure what they change.

Use dar_mujoco.robot.analytic for anything that should be right. Each function here names the
printed display it reproduces; docs/errata.md says what is wrong with it and which test
shows it against MuJoCo. Shapes as in dar_mujoco.robot.analytic (leading batch axes allowed).
"""

from __future__ import annotations

import numpy as np

from ..params import RobotParams
from .analytic import damping_torque, mass_matrix


def coriolis(theta: np.ndarray, dtheta: np.ndarray, params: RobotParams) -> np.ndarray:
    """The printed c11..c41, (..., 4): factor 2 missing in c11 and c31, friction b_i theta_d_i
    included (and counted again as beta in eq. 12), b2 where c41 needs b4."""
    theta, dtheta = np.asarray(theta, dtype=float), np.asarray(dtheta, dtype=float)
    _, _, a3, _, _, a6 = params.dynamic_coefficients
    b1, b2, b3, _ = params.damping
    s2, s4 = np.sin(theta[..., 1]), np.sin(theta[..., 3])
    d1, d2, d3, d4 = (dtheta[..., i] for i in range(4))
    return np.stack(
        [
            -a3 * s2 * (d2**2 + d1 * d2) + b1 * d1,
            a3 * d1**2 * s2 + b2 * d2,
            -a6 * s4 * (d4**2 + d3 * d4) + b3 * d3,
            a6 * d3**2 * s4 + b2 * d4,
        ],
        axis=-1,
    )


def jacobian(theta: np.ndarray, params: RobotParams) -> np.ndarray:
    """The printed 4x4 J (J11..J44), (..., 4, 4). It equals J_std^T diag(1, -1, -1, -1)."""
    theta = np.asarray(theta, dtype=float)
    l1, l2, l3, l4 = params.link_length
    t1, t12 = theta[..., 0], theta[..., 0] + theta[..., 1]
    t3, t34 = theta[..., 2], theta[..., 2] + theta[..., 3]
    j = np.zeros(theta.shape[:-1] + (4, 4))
    j[..., 0, 0] = -l1 * np.sin(t1) - l2 * np.sin(t12)
    j[..., 0, 1] = -l1 * np.cos(t1) - l2 * np.cos(t12)
    j[..., 1, 0] = -l2 * np.sin(t12)
    j[..., 1, 1] = -l2 * np.cos(t12)
    j[..., 2, 2] = l3 * np.sin(t3) + l4 * np.sin(t34)
    j[..., 2, 3] = -l3 * np.cos(t3) - l4 * np.cos(t34)
    j[..., 3, 2] = l4 * np.sin(t34)
    j[..., 3, 3] = -l4 * np.cos(t34)
    return j


def grasp_torque(theta: np.ndarray, grasp_force: np.ndarray, params: RobotParams) -> np.ndarray:
    """tau_F = J^T F of eq. 12 with the printed J, (..., 4). J is already transposed in print,
    so this product is wrong; the right one is J_printed F (see analytic.grasp_torque)."""
    return np.einsum("...ji,...j->...i", jacobian(theta, params), np.asarray(grasp_force, dtype=float))


def payload_acceleration(
    theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray, params: RobotParams
) -> np.ndarray:
    """Eq. 4 and eq. 5 as printed, (..., 2): theta_d1 not squared and (theta_dd1 + theta_dd2)
    squared in eq. 4; three sign errors in eq. 5."""
    th, dth, ddth = (np.asarray(a, dtype=float) for a in (theta, dtheta, ddtheta))
    l1, l2, l3, l4 = params.link_length
    t1, t12 = th[..., 0], th[..., 0] + th[..., 1]
    t3, t34 = th[..., 2], th[..., 2] + th[..., 3]
    w1, w12 = dth[..., 0], dth[..., 0] + dth[..., 1]
    w3, w34 = dth[..., 2], dth[..., 2] + dth[..., 3]
    a1, a12 = ddth[..., 0], ddth[..., 0] + ddth[..., 1]
    a3, a34 = ddth[..., 2], ddth[..., 2] + ddth[..., 3]
    xdd = -l1 * (w1 * np.cos(t1) + a1 * np.sin(t1)) - l2 * w12**2 * np.cos(t12) - l2 * a12**2 * np.sin(t12)
    ydd = l3 * (a3 * np.cos(t3) + w3**2 * np.sin(t3)) - l4 * a34 * np.cos(t34) + l4 * w34**2 * np.sin(t34)
    return np.stack([xdd, ydd], axis=-1)


def forward_dynamics(
    theta: np.ndarray,
    dtheta: np.ndarray,
    u: np.ndarray,
    params: RobotParams,
    *,
    joint_force: np.ndarray | None = None,
) -> np.ndarray:
    """Eq. 12 as printed for the free arms: M theta_dd + C = u - beta (+ joint_force), with the
    printed C that already holds the friction (so friction acts twice), (..., 4)."""
    rhs = np.asarray(u, dtype=float) - coriolis(theta, dtheta, params) - damping_torque(dtheta, params)
    if joint_force is not None:
        rhs = rhs + joint_force
    return np.linalg.solve(mass_matrix(theta, params), rhs[..., None])[..., 0]
