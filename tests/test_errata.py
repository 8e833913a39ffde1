"""Each printed misprint against MuJoCo: the printed formula misses by exactly the named error."""

import numpy as np
import pytest

from dar_mujoco.robot import analytic, printed
from dar_mujoco.robot.check import MujocoProbe, sample_free_states
from dar_mujoco.robot.model import load_model

N = 200


@pytest.fixture(scope="module")
def probe(asym):
    return MujocoProbe(load_model(asym))


@pytest.fixture(scope="module")
def free_states():
    return list(zip(*sample_free_states(np.random.default_rng(11), N), strict=True))


def test_printed_coriolis_misses_the_factor_2_and_counts_friction(probe, free_states, asym):
    p = asym  # b2 != b4, so the c41 index slip shows
    _, _, a3, _, _, a6 = p.dynamic_coefficients
    b1, b2, b3, _ = p.damping
    for theta, dtheta, u in free_states:
        probe.set_state(theta, dtheta, u)
        mj_c = probe.data.qfrc_bias[probe.ix.arm_dof]
        h, hp = a3 * np.sin(theta[1]), a6 * np.sin(theta[3])
        d1, d2, d3, d4 = dtheta
        named = np.array([h * d1 * d2 + b1 * d1, b2 * d2, hp * d3 * d4 + b3 * d3, b2 * d4])
        np.testing.assert_allclose(printed.coriolis(theta, dtheta, p) - mj_c, named, atol=1e-9)


def test_printed_dynamics_count_friction_twice(probe, free_states, asym):
    p = asym
    for theta, dtheta, u in free_states[:50]:
        probe.set_state(theta, dtheta, u)
        mj_acc = probe.data.qacc[probe.ix.arm_dof]
        wrong = printed.forward_dynamics(theta, dtheta, u, p)
        # the printed model equals the true one with an extra B theta_d and the missing Coriolis term
        extra = printed.coriolis(theta, dtheta, p) - analytic.coriolis(theta, dtheta, p)
        np.testing.assert_allclose(
            wrong, analytic.forward_dynamics(theta, dtheta, u, p, joint_force=-extra), atol=1e-8
        )
        assert np.abs(wrong - mj_acc).max() > 1e-3


def test_printed_jacobian_is_the_transposed_one_with_signs(probe, free_states, asym):
    signs = np.diag([1.0, -1.0, -1.0, -1.0])
    for theta, dtheta, u in free_states:
        probe.set_state(theta, dtheta, u)
        np.testing.assert_allclose(printed.jacobian(theta, asym), probe.tip_jacobians().T @ signs, atol=1e-12)


def test_printed_jacobian_product_is_wrong_and_j_printed_f_is_right(asym):
    """With the grasp on (payload horizontal), MuJoCo's weld torque on the joints is J_printed F."""
    p = asym
    probe = MujocoProbe(load_model(p))
    rng = np.random.default_rng(5)
    worst_printed = 0.0
    for _ in range(N):
        pose = np.array([rng.uniform(-0.5, 0.5), rng.uniform(1.0, 1.6), 0.0])
        rate = np.array([*rng.uniform(-1, 1, 2), 0.0])
        theta, dtheta = analytic.closed_chain_state(pose, rate, p)
        probe.set_state(theta, dtheta, rng.uniform(-100, 100, 4), pose=pose, pose_rate=rate, grasped=True)
        tau_mj = probe.data.qfrc_constraint[probe.ix.arm_dof]
        f = analytic.grasp_from_tip_forces(probe.tip_forces(), 0.0)  # [F1, Fs1y, F2, Fs2y]
        np.testing.assert_allclose(
            printed.jacobian(theta, p) @ f, tau_mj, atol=1e-9 * max(1, np.abs(tau_mj).max())
        )
        np.testing.assert_allclose(
            analytic.grasp_torque(theta, f, p), tau_mj, atol=1e-9 * max(1, np.abs(tau_mj).max())
        )
        worst_printed = max(worst_printed, np.abs(printed.grasp_torque(theta, f, p) - tau_mj).max())
    assert worst_printed > 1.0  # N m: J_printed^T F is not the grasp torque


def test_printed_eq4_and_eq5_miss_by_the_named_terms(probe, free_states, asym):
    l1, l2, l3, l4 = asym.link_length
    for theta, dtheta, u in free_states:
        probe.set_state(theta, dtheta, u)
        ddtheta = probe.data.qacc[probe.ix.arm_dof]
        tips = probe.tip_accelerations()  # MuJoCo's classical site accelerations
        xdd_true, ydd_true = tips[0, 0], tips[1, 1]
        xdd_p, ydd_p = printed.payload_acceleration(theta, dtheta, ddtheta, asym)
        t1, t12, t3, t34 = theta[0], theta[0] + theta[1], theta[2], theta[2] + theta[3]
        w1, w3, w34 = dtheta[0], dtheta[2], dtheta[2] + dtheta[3]
        a12, a34 = ddtheta[0] + ddtheta[1], ddtheta[2] + ddtheta[3]
        # eq. 4: theta_d1 for theta_d1^2, and (theta_dd1 + theta_dd2) squared
        eq4 = -l1 * (w1 - w1**2) * np.cos(t1) - l2 * (a12**2 - a12) * np.sin(t12)
        # eq. 5: three flipped signs
        eq5 = 2 * l3 * w3**2 * np.sin(t3) - 2 * l4 * a34 * np.cos(t34) + 2 * l4 * w34**2 * np.sin(t34)
        scale = 1e-9 * max(1.0, abs(xdd_p), abs(ydd_p))
        assert xdd_p - xdd_true == pytest.approx(eq4, abs=scale)
        assert ydd_p - ydd_true == pytest.approx(eq5, abs=scale)
        # and the corrected formulas hit MuJoCo
        np.testing.assert_allclose(
            analytic.payload_acceleration(theta, dtheta, ddtheta, asym), [xdd_true, ydd_true], atol=1e-9
        )


def test_gravity_produces_no_joint_torque_in_the_horizontal_plane(probe, free_states):
    """G(theta) of the K display is zero: gravity along -z, hinges about z."""
    for theta, _, _ in free_states[:20]:
        probe.set_state(theta, np.zeros(4), np.zeros(4))
        assert np.abs(probe.data.qfrc_bias[probe.ix.arm_dof]).max() < 1e-12
        assert np.linalg.norm(probe.model.opt.gravity) > 0
