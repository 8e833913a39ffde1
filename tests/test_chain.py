"""The compiled dynamics (dar_mujoco.robot.chain) against dense numpy formulations, and the analytic and
paper plants' compiled RK4 steps against RK4 steps built from dar_mujoco.robot.analytic."""

import dataclasses

import numpy as np
import pytest

from dar_mujoco.core.arm import cholesky_solve
from dar_mujoco.loop.plants import BAUMGARTE_RATE, create_plant
from dar_mujoco.loop.reference import Reference
from dar_mujoco.loop.scenario import load_scenario, with_overrides
from dar_mujoco.robot import analytic
from dar_mujoco.robot.check import sample_grasped_states

# 1e-4 s physics steps, three of them a control period: the stage indexing is exercised.
TIME = ["time.timestep=1e-4", "time.control_period=3e-4", "time.duration=3.0"]


@pytest.fixture(scope="module")
def scenario():
    return with_overrides(load_scenario("paper-consistent"), TIME)


@pytest.fixture(scope="module")
def asym_scenario(scenario, asym):
    return dataclasses.replace(scenario, robot=asym)


@pytest.fixture(scope="module")
def reference(scenario):
    return Reference(scenario.reference, scenario.nominal)


def _off_manifold(rng, n, p, spread=1e-3):
    """Grasped states moved off the chain manifold by about spread (m, m/s)."""
    theta, dtheta, pose, rate, u = sample_grasped_states(rng, n, p)
    theta = theta + rng.uniform(-spread, spread, theta.shape)
    dtheta = dtheta + rng.uniform(-spread, spread, dtheta.shape)
    return theta, dtheta, pose, rate, u


def _dense_chain(theta, dtheta, pose, rate, tau, wrench, extra, p):
    """The closed chain from the KKT system [[M, -G^T], [G, 0]] [q_dd, lam] = [f, -G_dot q_d + extra]."""
    n = theta.shape[0]
    mass = analytic.chain_mass_matrix(theta, p)
    g = analytic.grasp_constraint_jacobian(theta, pose, p)
    force = np.concatenate(
        [tau - analytic.coriolis(theta, dtheta, p) - analytic.damping_torque(dtheta, p), wrench], axis=1
    )
    half, yaw, w = p.payload_length / 2, pose[:, 2], rate[:, 2]
    ends_acc = (
        np.stack([-np.cos(yaw), -np.sin(yaw), np.cos(yaw), np.sin(yaw)], axis=1) * half * w[:, None] ** 2
    )
    kkt = np.zeros((n, 11, 11))
    kkt[:, :7, :7], kkt[:, :7, 7:], kkt[:, 7:, :7] = mass, -np.swapaxes(g, 1, 2), g
    rhs = np.concatenate(
        [force, -(analytic.tip_bias_acceleration(theta, dtheta, p) - ends_acc) + extra], axis=1
    )
    sol = np.linalg.solve(kkt, rhs[..., None])[..., 0]
    return sol[:, :7], sol[:, 7:]


def test_free_arm_kernel_matches_a_dense_solve(rng, asym):
    theta, dtheta = rng.uniform(-3, 3, (50, 4)), rng.uniform(-3, 3, (50, 4))
    u, extra = rng.uniform(-50, 50, (50, 4)), rng.uniform(-20, 20, (50, 4))
    rhs = u + extra - analytic.coriolis(theta, dtheta, asym) - analytic.damping_torque(dtheta, asym)
    dense = np.linalg.solve(analytic.mass_matrix(theta, asym), rhs[..., None])[..., 0]
    acc = analytic.forward_dynamics(theta, dtheta, u, asym, joint_force=extra)
    np.testing.assert_allclose(acc, dense, rtol=1e-11, atol=1e-11 * np.abs(dense).max())


def test_closed_chain_kernel_matches_the_kkt_system(rng, asym):
    theta, dtheta, pose, rate, u = _off_manifold(rng, 50, asym)
    joint, wrench = rng.uniform(-20, 20, (50, 4)), rng.uniform(-5, 5, (50, 3))
    extra = rng.uniform(-1, 1, (50, 4))
    r = analytic.closed_chain_dynamics(
        theta,
        dtheta,
        pose,
        rate,
        u,
        asym,
        joint_force=joint,
        payload_force=wrench,
        constraint_acceleration=extra,
    )
    acc, lam = _dense_chain(theta, dtheta, pose, rate, u + joint, wrench, extra, asym)
    got = np.concatenate([r.joint_acc, r.payload_acc], axis=1)
    np.testing.assert_allclose(got, acc, rtol=1e-10, atol=1e-12 * np.abs(acc).max())
    np.testing.assert_allclose(r.tip_forces.reshape(-1, 4), lam, rtol=1e-10, atol=1e-12 * np.abs(lam).max())
    np.testing.assert_allclose(
        r.grasp_force, analytic.grasp_from_tip_forces(r.tip_forces, pose[:, 2]), rtol=1e-13, atol=1e-12
    )


def test_closed_chain_accelerations_satisfy_the_constraint_acceleration_equation(rng, asym):
    theta, dtheta, pose, rate, u = _off_manifold(rng, 50, asym)
    extra = rng.uniform(-1, 1, (50, 4))
    r = analytic.closed_chain_dynamics(theta, dtheta, pose, rate, u, asym, constraint_acceleration=extra)
    g = analytic.grasp_constraint_jacobian(theta, pose, asym)
    qdd = np.concatenate([r.joint_acc, r.payload_acc], axis=1)
    half, yaw, w = asym.payload_length / 2, pose[:, 2], rate[:, 2]
    ends_acc = (
        np.stack([-np.cos(yaw), -np.sin(yaw), np.cos(yaw), np.sin(yaw)], axis=1) * half * w[:, None] ** 2
    )
    g_dot_qd = analytic.tip_bias_acceleration(theta, dtheta, asym) - ends_acc
    lhs = np.einsum("nij,nj->ni", g, qdd)
    np.testing.assert_allclose(lhs, -g_dot_qd + extra, atol=1e-10 * np.abs(qdd).max())


def test_wrappers_keep_the_broadcast_shapes(rng, params):
    theta, dtheta, pose, rate, u = sample_grasped_states(rng, 6, params)
    r = analytic.closed_chain_dynamics(
        theta.reshape(2, 3, 4),
        dtheta.reshape(2, 3, 4),
        pose.reshape(2, 3, 3),
        rate.reshape(2, 3, 3),
        u[0],
        params,
    )
    assert r.joint_acc.shape == (2, 3, 4) and r.payload_acc.shape == (2, 3, 3)
    assert r.tip_forces.shape == (2, 3, 2, 2) and r.grasp_force.shape == (2, 3, 4)
    one = analytic.closed_chain_dynamics(theta[4], dtheta[4], pose[4], rate[4], u[0], params)
    assert one.joint_acc.shape == (4,) and one.tip_forces.shape == (2, 2)
    np.testing.assert_array_equal(one.joint_acc, r.joint_acc[1, 1])
    assert analytic.forward_dynamics(theta[0], dtheta[0], u[:3], params).shape == (3, 4)


# -- the plants' RK4 steps ----------------------------------------------------------------------


def _rk4(f, t, x, h):
    k1 = f(t, x)
    k2 = f(t + h / 2, x + h / 2 * k1)
    k3 = f(t + h / 2, x + h / 2 * k2)
    k4 = f(t + h, x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), k1


def _analytic_derivative(u, joint, wrench, grasped, p, forces):
    """The analytic plant's right-hand side from dar_mujoco.robot.analytic (Baumgarte in numpy)."""

    def f(t, x):
        theta, pose, dtheta, rate = x[:, :4], x[:, 4:7], x[:, 7:11], x[:, 11:]
        if grasped:
            g = analytic.grasp_constraint_jacobian(theta, pose, p)
            residual = (analytic.tip_positions(theta, p) - analytic.payload_ends(pose, p)).reshape(-1, 4)
            qd = np.concatenate([dtheta, rate], axis=1)
            w = BAUMGARTE_RATE
            stab = -2 * w * np.einsum("nij,nj->ni", g, qd) - w**2 * residual
            r = analytic.closed_chain_dynamics(
                theta,
                dtheta,
                pose,
                rate,
                u,
                p,
                joint_force=joint,
                payload_force=wrench,
                constraint_acceleration=stab,
            )
            forces.append(r.grasp_force)
            acc = np.concatenate([r.joint_acc, r.payload_acc], axis=1)
        else:
            arm = analytic.forward_dynamics(theta, dtheta, u, p, joint_force=joint)
            acc = np.concatenate(
                [arm, wrench / np.array([p.payload_mass, p.payload_mass, p.payload_inertia])], axis=1
            )
        return np.concatenate([x[:, 7:], acc], axis=1)

    return f


def _analytic_plant(scenario, reference, rng, n, grasped):
    """An analytic plant with n random states (on the chain, then moved off it a little)."""
    p = scenario.robot
    plant = create_plant("analytic", scenario, reference, n)
    theta, dtheta, pose, rate, u = _off_manifold(rng, n, p)
    plant.reset(theta, dtheta)
    if grasped:
        plant.grasp()  # the inelastic projection: rates on the manifold, the payload where the tips are
        plant.x[:, 4:7] = pose + rng.uniform(-1e-3, 1e-3, (n, 3))  # and off it again
        plant.x[:, 11:] = rate
    plant.u[:] = u
    return plant


@pytest.mark.parametrize("grasped", [False, True], ids=["free", "grasped"])
def test_analytic_plant_steps_as_rk4_of_the_closed_chain(asym_scenario, reference, rng, grasped):
    plant = _analytic_plant(asym_scenario, reference, rng, 4, grasped)
    sub = plant.substeps
    joint, wrench = rng.uniform(-20, 20, (sub, 4, 4)), rng.uniform(-5, 5, (sub, 4, 3))
    x = plant.x.copy()
    forces: list = []
    for j in range(sub):
        f = _analytic_derivative(plant.u, joint[j], wrench[j], grasped, plant.params, forces)
        x, _ = _rk4(f, 0.0, x, plant.dt)
    start = plant.x.copy()
    plant.advance(0.0, joint, wrench)
    scale = np.abs(x - start).max(axis=0)
    np.testing.assert_allclose(plant.x - start, x - start, rtol=1e-11, atol=1e-12 * scale.max())
    if grasped:
        np.testing.assert_allclose(
            plant.grasp_force, forces[0], rtol=1e-10, atol=1e-9
        )  # k1 of the first step: the period's own state and command
        residual = analytic.tip_positions(plant.q, plant.params) - analytic.payload_ends(
            plant.payload_pose, plant.params
        )
        np.testing.assert_allclose(
            plant.grasp_violation, np.linalg.norm(residual, axis=-1).max(-1), rtol=1e-12
        )
    else:
        np.testing.assert_array_equal(plant.grasp_force, 0.0)
        np.testing.assert_array_equal(plant.grasp_violation, 0.0)


def test_grasped_chain_keeps_its_constraint_and_dissipates_its_energy(scenario, reference, rng):
    """Unforced (u = 0), the grasped chain loses kinetic energy exactly at the rate B dq . dq
    and stays on the manifold."""
    fine = with_overrides(scenario, ["time.control_period=1e-4"])
    plant = create_plant("analytic", fine, reference, 1)
    p = plant.params
    theta, dtheta, _, _, _ = sample_grasped_states(rng, 1, p)
    plant.reset(theta, dtheta)
    plant.grasp()

    def energy():
        theta, qd = plant.x[:, :4], plant.x[:, 7:]
        return 0.5 * np.einsum("ni,nij,nj->n", qd, analytic.chain_mass_matrix(theta, p), qd)[0]

    e0, dissipated, worst = energy(), 0.0, 0.0
    power = lambda: float(np.sum(np.asarray(p.damping) * plant.x[0, 7:11] ** 2))  # noqa: E731
    h = plant.dt * plant.substeps
    for _ in range(300):
        before = power()
        plant.advance(0.0, None, None)
        dissipated += h * (before + power()) / 2
        worst = max(worst, plant.violation())
    assert energy() < 0.9 * e0  # the damping is strong
    assert energy() + dissipated == pytest.approx(e0, rel=1e-4)
    assert worst < 1e-9


def _paper_derivative(u, joint, plant, reference):
    """Eq. 12 from dar_mujoco.robot.analytic, F from the reference at every stage time (the direct way)."""
    p = plant.params

    def f(t, x):
        theta, dtheta = x[:, :4], x[:, 4:]
        grasp = analytic.grasp_forces(reference(t).ddpayload[:2], p) if plant.grasped else np.zeros(4)
        tau_f = analytic.grasp_torque(theta, np.broadcast_to(grasp, (len(x), 4)), p)
        return np.concatenate(
            [dtheta, analytic.forward_dynamics(theta, dtheta, u, p, joint_force=tau_f + joint)], 1
        )

    return f


@pytest.mark.parametrize("grasped", [False, True], ids=["free", "grasped"])
def test_paper_plant_steps_as_rk4_of_eq12(asym_scenario, reference, rng, monkeypatch, grasped):
    from dar_mujoco.loop import plants

    monkeypatch.setattr(plants, "PAPER_TABLE_PERIODS", 3)  # cross the grasp-force table's blocks
    n = 3
    plant = create_plant("paper", asym_scenario, reference, n)
    plant.reset(rng.uniform(-3, 3, (n, 4)), rng.uniform(-1, 1, (n, 4)))
    if grasped:
        plant.grasp()
    sub, period = plant.substeps, asym_scenario.time.control_period
    x = plant.x.copy()
    for k in range(7):
        t = 2.1 + k * period  # during the carry
        plant.u[:] = rng.uniform(-50, 50, (n, 4))
        joint = rng.uniform(-20, 20, (sub, n, 4))
        for j in range(sub):
            start = t + j * plant.dt
            x, _ = _rk4(_paper_derivative(plant.u, joint[j], plant, reference), start, x, plant.dt)
        before = plant.x.copy()
        plant.advance(t, joint, None)
        np.testing.assert_allclose(plant.x - before, x - before, rtol=1e-11, atol=1e-13)
        x = plant.x.copy()  # the next period from the same state
    grasp = analytic.grasp_forces(reference(t).ddpayload[:2], plant.params)  # the period's first step
    np.testing.assert_allclose(plant.grasp_force, np.broadcast_to(grasp * grasped, (n, 4)), rtol=1e-12)
    view = plant.state_views()[2]
    if grasped:
        np.testing.assert_allclose(view, analytic.payload_pose(plant.q, plant.params), rtol=1e-13, atol=1e-14)
        tips = plant.tips
        span = np.linalg.norm(tips[:, 0] - tips[:, 1], axis=-1)
        np.testing.assert_allclose(plant.violation(), np.abs(span - plant.params.payload_length).max() / 2)
    else:
        np.testing.assert_array_equal(view[:, :2], np.broadcast_to(asym_scenario.task.grasp_center, (n, 2)))
        assert plant.violation() == 0.0


@pytest.mark.parametrize("name", ["analytic", "paper"])
def test_n_simulations_at_once_are_each_simulation_alone(scenario, reference, rng, name):
    n, sub = 3, scenario.time.substeps
    q0, dq0, _, _, _ = sample_grasped_states(rng, n, scenario.robot)
    joint = rng.uniform(-20, 20, (6, sub, n, 4))
    payload = rng.uniform(-5, 5, (6, sub, n, 3))
    u = rng.uniform(-50, 50, (6, n, 4))

    def run(rows):
        plant = create_plant(name, scenario, reference, len(rows))
        plant.reset(q0[rows], dq0[rows])
        out = []
        for k in range(6):
            if k == 3:
                plant.grasp()
            plant.u[:] = u[k, rows]
            plant.advance(2.0 + k * scenario.time.control_period, joint[k][:, rows], payload[k][:, rows])
            out.append(
                (plant.x.copy(), plant.grasp_force, plant.grasp_violation, plant.state_views()[2].copy())
            )
        return out

    together = run([0, 1, 2])
    for i in range(n):
        alone = run([i])
        for step_all, step_one in zip(together, alone, strict=True):
            for a, b in zip(step_all, step_one, strict=True):
                np.testing.assert_array_equal(a[i], b[0])


@pytest.mark.parametrize("size", [4, 6])
def test_cholesky_solve_solves_spd_systems_and_flags_the_others(rng, size):
    """The chain's solver (core.arm.cholesky_solve; the nominal model's inverse kinematics uses
    it too, at the size of its task)."""
    a = rng.normal(size=(size, size))
    spd, b, x = a @ a.T + 0.1 * np.eye(size), rng.normal(size=size), np.empty(size)
    cholesky_solve(spd.copy(), b, x)
    np.testing.assert_allclose(x, np.linalg.solve(spd, b), rtol=1e-10)
    cholesky_solve(np.diag([1.0, -1.0] + [1.0] * (size - 2)), b, x)  # indefinite: no silent answer
    assert np.isnan(x).all()
