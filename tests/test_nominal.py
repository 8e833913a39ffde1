"""The controllers' model from MuJoCo (dar_mujoco.robot.nominal, core.nominal) and its check."""

import subprocess
import sys

import numpy as np
import pytest

from dar_mujoco.params import RobotParams
from dar_mujoco.robot import analytic, check
from dar_mujoco.robot.nominal import NominalModel


def test_the_nominal_model_of_the_papers_robot_is_the_analytic_one(rng):
    params = RobotParams(link_mass=[1.5, 1.8, 1.2, 2.0], com_distance=[0.48, 0.5, 0.4, 0.6])
    nominal = NominalModel(params)
    for _ in range(20):
        q, dq, v = rng.uniform(-np.pi, np.pi, 4), rng.uniform(-3, 3, 4), rng.normal(size=4)
        m = analytic.mass_matrix(q, params)
        np.testing.assert_allclose(nominal.mass_matrix(q), m, rtol=0, atol=1e-12)
        np.testing.assert_allclose(nominal.mass_times(q, v), m @ v, rtol=0, atol=1e-12)
        np.testing.assert_allclose(nominal.mass_solve(q, v), np.linalg.solve(m, v), rtol=1e-11, atol=0)
        # planar arms under gravity along -z: the bias is the Coriolis and centrifugal part alone
        np.testing.assert_allclose(nominal.bias(q, dq), analytic.coriolis(q, dq, params), rtol=0, atol=1e-12)
        jac = nominal.tip_jacobians(q)  # rows x, y, z of tip 1, then of tip 2
        np.testing.assert_allclose(jac[[0, 1, 3, 4]], analytic.tip_jacobians(q, params), rtol=0, atol=1e-12)
        assert not jac[[2, 5]].any()


def test_the_nominal_model_follows_the_nominal_numbers():
    q = np.array([0.3, -0.5, 1.0, 0.4])
    light, heavy = NominalModel(RobotParams()), NominalModel(RobotParams(link_mass=3.0))
    assert not np.allclose(light.mass_matrix(q), heavy.mass_matrix(q))
    np.testing.assert_allclose(
        heavy.mass_matrix(q), analytic.mass_matrix(q, RobotParams(link_mass=3.0)), atol=1e-12
    )


def test_the_nominal_check_holds_for_a_robot_of_four_links_an_arm(tmp_path, planar_robot):
    """A robot file written from scratch (8 joints) needs no code for its nominal model."""
    path = planar_robot(tmp_path, 4)
    params = RobotParams(model=str(path), link_length=0.5, com_distance=0.2)
    rows = check.check_nominal(params, states=30, seed=1)
    assert [r.quantity for r in rows] == list(check.NOMINAL_ROWS) and all(r.passed for r in rows), rows
    assert NominalModel(params).mass_matrix(np.zeros(8)).shape == (8, 8)
    out = subprocess.run(
        [sys.executable, "-m", "dar_mujoco", "check-model", "--robot", str(path), "--states", "20",
         "--param", "link_length=0.5", "--param", "com_distance=0.2"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "robot planar-test" in out.stdout and out.stdout.count("| ok |") == len(check.NOMINAL_ROWS)
    assert "mass matrix M |" not in out.stdout  # the paper's analytic rows are of 2-link arms


def test_the_nominal_check_fails_a_wrong_model(monkeypatch):
    monkeypatch.setattr(NominalModel, "bias", lambda self, q, dq: np.zeros(self.n) + 1e-3)
    rows = {r.quantity: r for r in check.check_nominal(states=5)}
    assert not rows["nominal bias c + g"].passed and rows["nominal M"].passed


def test_a_joint_vector_of_the_wrong_length_is_refused():
    with pytest.raises(ValueError, match="expected 4 joint values"):
        NominalModel().mass_matrix(np.zeros(3))
