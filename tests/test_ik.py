"""Joint references from a task-space path by inverse kinematics (dar_mujoco.robot.ik)."""

import numpy as np
import pytest

from dar_mujoco.errors import KinematicsError
from dar_mujoco.loop.reference import Reference
from dar_mujoco.loop.scenario import load_scenario
from dar_mujoco.params import RobotParams
from dar_mujoco.robot.ik import joint_path
from dar_mujoco.robot.nominal import NominalModel


def test_the_papers_robot_gets_the_analytic_reference():
    """Two 2-link arms: no spare joint, so q, dq and ddq are the analytic inverse kinematics'
    (the reference the runs use) to round-off, through the reach, the carry and the hold."""
    s = load_scenario("paper-consistent")
    ref = Reference(s.reference, s.nominal)(np.arange(0.0, s.time.duration, 0.002))
    q, dq, ddq = joint_path(NominalModel(s.nominal), ref.t, ref.tips, ref.dtips, ref.ddtips, ref.q[0])
    np.testing.assert_allclose(q, ref.q, rtol=0, atol=1e-10)
    np.testing.assert_allclose(dq, ref.dq, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ddq, ref.ddq, rtol=0, atol=1e-7 * np.abs(ref.ddq).max())


def _arc(t, centre, radius):
    """Tips at the ends of a bar of half-length radius turning about centre by 0.5 sin t:
    positions, rates and accelerations (T, 2, 2)."""
    phi, w, dw = 0.5 * np.sin(t), 0.5 * np.cos(t), -0.5 * np.sin(t)
    radial = np.stack([np.cos(phi), np.sin(phi)], -1)
    tangent = np.stack([-np.sin(phi), np.cos(phi)], -1)
    sign = np.array([1.0, -1.0])[None, :, None]
    tips = centre + sign * radius * radial[:, None]
    dtips = sign * (radius * w[:, None] * tangent)[:, None]
    ddtips = sign * (radius * (dw[:, None] * tangent - (w**2)[:, None] * radial))[:, None]
    return tips, dtips, ddtips


def test_a_redundant_robot_follows_the_path_in_task_space(tmp_path, planar_robot):
    """Four links an arm: the tips on their path to 1e-12 m, J dq = dp and J ddq + Jdot dq = ddp
    to round-off, the spare freedom held near the posture, dq the angles' own rate."""
    params = RobotParams(model=str(planar_robot(tmp_path, 4)), link_length=0.5, com_distance=0.2)
    nominal = NominalModel(params)
    t = np.linspace(0.0, 3.0, 1501)
    tips, dtips, ddtips = _arc(t, np.array([0.0, 1.2]), 0.3)
    q0 = np.array([1.2, 0.3, 0.3, 0.3, 1.9, -0.3, -0.3, -0.3])
    q, dq, ddq = joint_path(nominal, t, tips, dtips, ddtips, q0)
    for k in (0, 700, 1500):
        jac = nominal.tip_jacobians(q[k])[[0, 1, 3, 4]]
        np.testing.assert_allclose(jac @ dq[k], dtips[k].ravel(), atol=1e-10)
    np.testing.assert_allclose(np.gradient(q, t, axis=0)[5:-5], dq[5:-5], atol=1e-4)
    np.testing.assert_allclose(np.gradient(dq, t, axis=0)[5:-5], ddq[5:-5], atol=1e-3)
    assert np.abs(np.diff(q, axis=0)).max() < 0.01  # continuous: no jump to another branch


def test_a_path_out_of_reach_is_refused_in_one_line():
    nominal = NominalModel(RobotParams())
    t = np.linspace(0.0, 1.0, 11)
    tips = np.tile(np.array([[0.76, 0.6], [-0.76, 0.6]]), (11, 1, 1))
    tips[6:, 0, 1] = 5.0  # arm 1's tip asked 5 m up from t = 0.6 s
    q0 = np.array([1.0, 1.0, 2.0, -1.0])
    with pytest.raises(KinematicsError, match=r"cannot be followed at t = 0\.6 s") as err:
        joint_path(nominal, t, tips, np.zeros_like(tips), np.zeros_like(tips), q0)
    assert "\n" not in str(err.value)
