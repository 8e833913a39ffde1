"""The arm formulas, written once for numpy arrays and for numba-compiled kernels alike.

Each function is plain elementwise arithmetic (np.sin, np.cos, + - * /) on its arguments and
returns a tuple, so that the same source serves two callers:

- dar_mujoco.robot.analytic calls them on arrays (any leading axes) to build M, c, J, ...;
- dar_mujoco.core (arm, laws, checks) compiles them with numba and calls them on floats, inside the control
  laws and monitors that run once per physics step.

There is no second copy of these formulas anywhere: a test compiles and runs both paths.
Angles of one arm: q1 = its first joint (absolute, from +x), q12 = q1 + its second (relative).
"""

from __future__ import annotations

import numpy as np


def arm_mass_entries(cos_elbow, a_shoulder, a_upper, a_cross):
    """One arm's 2x2 inertia block (m11, m12, m22), kg m^2, from cos(elbow) and the
    dynamic coefficients (a1, a2, a3) of that arm (RobotParams.dynamic_coefficients)."""
    m12 = a_upper + a_cross * cos_elbow
    return a_shoulder + a_upper + 2.0 * a_cross * cos_elbow, m12, a_upper


def arm_mass_rate_entries(sin_elbow, a_cross, w_elbow):
    """The rate of one arm's inertia block (dm11, dm12, dm22)/dt, kg m^2/s, at elbow rate
    w_elbow (rad/s): the derivative of arm_mass_entries along cos(elbow)."""
    dm12 = -a_cross * sin_elbow * w_elbow
    return 2.0 * dm12, dm12, 0.0 * dm12


def arm_coriolis_entries(sin_elbow, a_cross, w1, w2):
    """One arm's Coriolis and centripetal torques (c1, c2), N m, at joint rates w1, w2 (rad/s)."""
    h = a_cross * sin_elbow
    return -h * (w2 * w2 + 2.0 * w1 * w2), h * w1 * w1


def arm_tip(base_x, base_y, la, lb, q1, q12):
    """One arm's tip position (x, y), m, for link lengths la, lb (m)."""
    return base_x + la * np.cos(q1) + lb * np.cos(q12), base_y + la * np.sin(q1) + lb * np.sin(q12)


def arm_jacobian_entries(la, lb, q1, q12):
    """One arm's tip Jacobian d(x, y)/d(joint 1, joint 2): (jx1, jx2, jy1, jy2), m/rad."""
    s12, c12 = lb * np.sin(q12), lb * np.cos(q12)
    return -la * np.sin(q1) - s12, -s12, la * np.cos(q1) + c12, c12


def arm_tip_bias(la, lb, q1, q12, w1, w12):
    """One arm's J_dot q_dot (ax, ay), m/s^2, at absolute link rates w1, w12 (rad/s)."""
    return (
        -la * np.cos(q1) * w1 * w1 - lb * np.cos(q12) * w12 * w12,
        -la * np.sin(q1) * w1 * w1 - lb * np.sin(q12) * w12 * w12,
    )


def grasp_from_tip_force_entries(t1x, t1y, t2x, t2y, cos_yaw, sin_yaw):
    """F = (F1, Fs1y, F2, Fs2y) in the payload frame from the world-frame forces (N) the payload
    exerts on tip 1 and tip 2; the payload's long axis is (cos, sin) of its yaw, its normal
    (-sin, cos). F1, F2 > 0 squeeze."""
    return (
        t1x * cos_yaw + t1y * sin_yaw,
        t1x * sin_yaw - t1y * cos_yaw,
        -(t2x * cos_yaw + t2y * sin_yaw),
        t2x * sin_yaw - t2y * cos_yaw,
    )


# The friction cone of eq. 6 is strict (|tangential| < mu normal). A grasp computed exactly on the
# cone (eq. 8/10 at margin 1) lands within rounding of it, on either side; holding is therefore
# judged with one relative tolerance: the margin below must exceed 1 + CONE_RTOL.
CONE_RTOL = 1e-9


def friction_margin(normal, tangential, mu, weight_share):
    """How far inside the friction cone a grasp is, mu / mu_required = mu max(F, 0) /
    sqrt(Fsy^2 + (m g / 2)^2) (dimensionless): above 1 holds (see cone_holds), 0 when it pulls
    (F <= 0). normal F and tangential Fsy in N, weight_share m g / 2 in N."""
    return mu * np.maximum(normal, 0.0) / np.sqrt(tangential * tangential + weight_share * weight_share)


def cone_holds(margin):
    """Whether a grasp of this friction_margin holds: strictly inside the cone, by CONE_RTOL."""
    return margin > 1.0 + CONE_RTOL


def actuator_output(u, deadzone, saturation):
    """The torque a motor gives for command u (N m): dead zone, then saturation (0 = off)."""
    out = u
    if deadzone > 0:
        out = np.sign(out) * np.maximum(np.abs(out) - deadzone, 0.0)
    if saturation > 0:
        out = np.minimum(np.maximum(out, -saturation), saturation)
    return out
