"""The corrected analytic model against MuJoCo (check_model) and against itself."""

import mujoco
import numpy as np
import pytest

from dar_mujoco import KinematicsError, RobotParams, analytic
from dar_mujoco.robot.check import MujocoProbe, check_model, grasp_tolerance, sample_grasped_states
from dar_mujoco.robot.model import load_model

ROWS = {r.quantity: r for r in check_model(states=1000, seed=0)}


@pytest.mark.parametrize("quantity", sorted(ROWS))
def test_mujoco_agrees_with_the_analytic_model(quantity):
    row = ROWS[quantity]
    assert row.states == 1000
    assert row.passed, row


def test_the_issue_tolerances_are_the_ones_checked():
    tol = {q: r.tolerance for q, r in ROWS.items()}
    assert tol["mass matrix M"] <= 1e-10 and tol["Coriolis c"] <= 1e-9
    assert tol["tip positions"] <= 1e-12 and tol["tip Jacobians"] <= 1e-12
    assert tol["free-arm accelerations"] <= 1e-9


def test_agreement_holds_for_asymmetric_parameters(asym):
    rows = check_model(asym, states=200, seed=7)
    assert all(r.passed for r in rows), [r for r in rows if not r.passed]


def test_grasp_tolerance_follows_the_weld_impedance():
    """A softer weld (d = 0.99) gives errors 100x larger: the tolerance is not slack."""
    model = load_model()
    assert grasp_tolerance(model) == pytest.approx(2e-4, rel=1e-3)
    rows = {r.quantity: r for r in check_model(states=200, seed=1)}
    soft = load_model()
    soft.eq_solimp[:, 0:2] = 0.99
    probe, params = MujocoProbe(soft), RobotParams()
    rng = np.random.default_rng(1)
    worst = 0.0
    for theta, dtheta, pose, rate, u in zip(*sample_grasped_states(rng, 50, params), strict=True):
        probe.set_state(theta, dtheta, u, pose=pose, pose_rate=rate, grasped=True)
        lam = analytic.closed_chain_dynamics(theta, dtheta, pose, rate, u, params).tip_forces
        worst = max(worst, np.abs(probe.tip_forces() - lam).max() / np.abs(lam).max())
    assert worst > 10 * rows["grasp forces"].max_error
    assert worst > grasp_tolerance(model)


def test_batch_axis_matches_one_state_at_a_time(rng, params):
    theta, dtheta = rng.uniform(-3, 3, (5, 3, 4)), rng.uniform(-3, 3, (5, 3, 4))
    u = rng.uniform(-50, 50, (5, 3, 4))
    batched = {
        "M": analytic.mass_matrix(theta, params),
        "c": analytic.coriolis(theta, dtheta, params),
        "tips": analytic.tip_positions(theta, params),
        "J": analytic.tip_jacobians(theta, params),
        "acc": analytic.forward_dynamics(theta, dtheta, u, params),
    }
    assert batched["M"].shape == (5, 3, 4, 4) and batched["tips"].shape == (5, 3, 2, 2)
    for i in range(5):
        for j in range(3):
            t, dt, uu = theta[i, j], dtheta[i, j], u[i, j]
            np.testing.assert_array_equal(batched["M"][i, j], analytic.mass_matrix(t, params))
            np.testing.assert_array_equal(batched["c"][i, j], analytic.coriolis(t, dt, params))
            np.testing.assert_array_equal(batched["tips"][i, j], analytic.tip_positions(t, params))
            np.testing.assert_array_equal(batched["J"][i, j], analytic.tip_jacobians(t, params))
            np.testing.assert_allclose(
                batched["acc"][i, j], analytic.forward_dynamics(t, dt, uu, params), rtol=1e-12
            )


def test_jacobian_and_bias_acceleration_match_finite_differences(rng, asym):
    p = asym
    theta, dtheta = rng.uniform(-3, 3, 4), rng.uniform(-2, 2, 4)
    h = 1e-6
    fd = np.stack(
        [
            (analytic.tip_positions(theta + h * e, p) - analytic.tip_positions(theta - h * e, p)).ravel()
            / (2 * h)
            for e in np.eye(4)
        ],
        axis=1,
    )
    np.testing.assert_allclose(analytic.tip_jacobians(theta, p), fd, atol=1e-8)
    # J_dot theta_d: d/dt (J theta_d) along theta(t) = theta + t theta_d
    jd = (analytic.tip_jacobians(theta + h * dtheta, p) - analytic.tip_jacobians(theta - h * dtheta, p)) / (
        2 * h
    )
    np.testing.assert_allclose(analytic.tip_bias_acceleration(theta, dtheta, p), jd @ dtheta, atol=1e-7)


def test_inverse_kinematics_round_trip_on_the_elbows_out_branch(rng, asym):
    p = asym
    tips = np.array([[0.3, 1.2], [-0.2, 1.1]]) + rng.uniform(-0.2, 0.2, (10, 2, 2))
    theta = analytic.inverse_kinematics(tips, p)
    np.testing.assert_allclose(analytic.tip_positions(theta, p), tips, atol=1e-12)
    assert np.all(theta[:, 1] > 0) and np.all(theta[:, 3] < 0)


@pytest.mark.parametrize("point, kind", [((5.0, 0.0), "out of reach"), ((0.6, 2.4), "singular")])
def test_inverse_kinematics_names_the_bad_point(point, kind, params):
    tips = np.array([point, [-0.5, 1.4]])
    with pytest.raises(KinematicsError, match=f"arm 1: tip point .* is {kind}"):
        analytic.inverse_kinematics(tips, params)


def test_printed_theta0_puts_the_tips_where_errata_says(params):
    theta0 = np.array([np.pi / 6, np.pi / 2, np.pi, -2 * np.pi / 3])
    np.testing.assert_allclose(
        analytic.tip_positions(theta0, params), [[1.039, 1.639], [-1.2, 1.039]], atol=1e-3
    )
    start = analytic.inverse_kinematics(np.array([[0.76, 0.6], [-0.76, 0.6]]), params)
    np.testing.assert_allclose(start, [0, 5 * np.pi / 6, np.pi, -5 * np.pi / 6], atol=2e-3)


def test_grasp_forces_of_eq8_10_satisfy_eq3_and_sit_on_the_cone(rng, params):
    acc = rng.uniform(-3, 3, (200, 2))
    f = analytic.grasp_forces(acc, params)
    m = params.payload_mass
    np.testing.assert_allclose(f[:, 2] - f[:, 0], m * acc[:, 0], atol=1e-12)  # m x_dd = F2 - F1
    np.testing.assert_allclose(f[:, 1] + f[:, 3], m * acc[:, 1], atol=1e-12)  # m y_dd = 2 Fs_y
    mu_req = analytic.friction_required(f, params)
    # the lighter-loaded grasp sits exactly on the cone of eq. 6 (the strict < never holds)
    np.testing.assert_allclose(mu_req.max(axis=1), params.friction_coefficient, rtol=1e-12)
    with_margin = analytic.friction_required(analytic.grasp_forces(acc, params, margin=1.2), params)
    assert np.all(with_margin.max(axis=1) < params.friction_coefficient)


def test_friction_required_is_infinite_in_tension(params):
    assert np.all(np.isinf(analytic.friction_required(np.array([-1.0, 0.0, 0.0, 0.0]), params)))


def test_grasp_torque_is_errata_form_at_yaw_0(rng, params):
    theta, f = rng.uniform(-3, 3, 4), rng.uniform(-20, 20, 4)
    j = analytic.tip_jacobians(theta, params)
    expected = j.T @ np.array([f[0], -f[1], -f[2], -f[3]])
    np.testing.assert_allclose(analytic.grasp_torque(theta, f, params), expected, atol=1e-12)


def test_tip_forces_and_payload_frame_forces_round_trip(rng):
    f, yaw = rng.uniform(-20, 20, (30, 4)), rng.uniform(-1, 1, 30)
    tips = analytic.tip_forces_from_grasp(f, yaw)
    np.testing.assert_allclose(analytic.grasp_from_tip_forces(tips, yaw), f, atol=1e-12)


def test_closed_chain_keeps_the_constraint_and_newtons_law(rng, asym):
    p = asym
    pose = np.array([[0.1, 1.3, 0.2], [-0.3, 1.5, -0.3]])
    rate = rng.uniform(-1, 1, (2, 3))
    theta, dtheta = analytic.closed_chain_state(pose, rate, p)
    u = rng.uniform(-50, 50, (2, 4))
    r = analytic.closed_chain_dynamics(theta, dtheta, pose, rate, u, p)
    # tip accelerations equal the payload end accelerations
    tips = analytic.tip_accelerations(theta, dtheta, r.joint_acc, p)
    half, yaw, w, a = p.payload_length / 2, pose[:, 2], rate[:, 2], r.payload_acc[:, 2]
    axis = np.stack([np.cos(yaw), np.sin(yaw)], -1)
    normal = np.stack([-np.sin(yaw), np.cos(yaw)], -1)
    end1 = r.payload_acc[:, :2] + half * (a[:, None] * normal - w[:, None] ** 2 * axis)
    end2 = r.payload_acc[:, :2] - half * (a[:, None] * normal - w[:, None] ** 2 * axis)
    np.testing.assert_allclose(tips[:, 0], end1, atol=1e-9)
    np.testing.assert_allclose(tips[:, 1], end2, atol=1e-9)
    # the payload moves under the reaction of the tip forces
    np.testing.assert_allclose(p.payload_mass * r.payload_acc[:, :2], -r.tip_forces.sum(axis=1), atol=1e-9)


def test_free_arms_in_mujoco_ignore_the_payload_until_the_grasp(model, params, rng):
    data = mujoco.MjData(model)
    data.qpos[:4], data.ctrl[:] = rng.uniform(-3, 3, 4), rng.uniform(-50, 50, 4)
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.qacc[4:], 0.0, atol=1e-12)


def test_the_mass_matrix_rate_is_the_derivative_of_m_along_the_joint_rates(rng):
    p = RobotParams()
    theta, dtheta = rng.uniform(-np.pi, np.pi, (50, 4)), rng.uniform(-20, 20, (50, 4))
    h = 1e-6
    numeric = (analytic.mass_matrix(theta + h * dtheta, p) - analytic.mass_matrix(theta - h * dtheta, p)) / (
        2 * h
    )
    np.testing.assert_allclose(analytic.mass_matrix_rate(theta, dtheta, p), numeric, atol=1e-6)
