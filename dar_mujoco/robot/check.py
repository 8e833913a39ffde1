"""Proof of agreement: MuJoCo against the corrected analytic model over seeded random states.

`check_model()` returns one CheckRow per quantity; `dar check-model` prints them, and the
tests assert them. MuJoCo is read through `MujocoProbe`, which sets a state and reads
M (mj_fullM), bias and passive forces, site positions, mj_jacSite, qacc, site
accelerations (mj_objectAcceleration) and the welds' constraint forces.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from ..params import RobotParams
from ..robots import Robot
from . import analytic
from .model import Indices, load_model

# Sampling boxes for the random states (rad, rad/s, N m; m, m/s for the payload).
JOINT_SPEED = 5.0
FREE_TORQUE = 200.0
GRASP_TORQUE = 100.0
PAYLOAD_BOX = ((-0.6, 0.6), (0.9, 1.7), (-0.5, 0.5))  # x, y, yaw of the grasped payload
PAYLOAD_RATE = 1.0


@dataclass(frozen=True)
class CheckRow:
    """One compared quantity: the worst error over `states` states against its tolerance."""

    quantity: str
    states: int
    max_error: float
    median_error: float
    tolerance: float
    relative: bool = False

    @property
    def passed(self) -> bool:
        return bool(np.isfinite(self.max_error) and self.max_error <= self.tolerance)


class MujocoProbe:
    """Sets arm and payload states on an MjData and reads what the comparisons need."""

    def __init__(self, model: mujoco.MjModel, robot: Robot | None = None):
        self.model, self.data, self.ix = model, mujoco.MjData(model), Indices(model, robot)
        self._full_m = np.zeros((model.nv, model.nv))

    def set_state(self, theta, dtheta, u, *, pose=None, pose_rate=None, grasped=False) -> None:
        m, d, ix = self.model, self.data, self.ix
        mujoco.mj_resetData(m, d)
        d.qpos[ix.arm_qpos], d.qvel[ix.arm_dof] = theta, dtheta
        if pose is not None:
            d.qpos[ix.payload_qpos], d.qvel[ix.payload_dof] = pose, pose_rate
        d.ctrl[ix.actuators] = u
        d.eq_active[ix.welds] = 1 if grasped else 0
        mujoco.mj_forward(m, d)

    def mass_matrix(self) -> np.ndarray:
        mujoco.mj_fullM(self.model, self.data, self._full_m)
        return self._full_m.copy()

    def tip_positions(self) -> np.ndarray:
        return self.data.site_xpos[self.ix.tip_sites, :2].copy()

    def tip_jacobians(self) -> np.ndarray:
        jacp, rows = np.zeros((3, self.model.nv)), []
        for site in self.ix.tip_sites:
            mujoco.mj_jacSite(self.model, self.data, jacp, None, site)
            rows.append(jacp[:2, self.ix.arm_dof].copy())
        return np.vstack(rows)

    def tip_accelerations(self) -> np.ndarray:
        mujoco.mj_rnePostConstraint(self.model, self.data)
        acc, out = np.zeros(6), []
        for site in self.ix.tip_sites:
            mujoco.mj_objectAcceleration(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, site, acc, 0)
            out.append(acc[3:5].copy())
        return np.array(out)

    def tip_forces(self) -> np.ndarray:
        """(2, 2): world-frame force of each weld on its tip (the weld's translational rows)."""
        d = self.data
        out = np.zeros((2, 2))
        for k, weld in enumerate(self.ix.welds):
            rows = np.flatnonzero((d.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY) & (d.efc_id == weld))
            out[k] = d.efc_force[rows[:2]]
        return out


def weld_impedance(model: mujoco.MjModel) -> float:
    """The smallest impedance d (solimp[0]) of the grasp welds."""
    ix = Indices(model)
    return float(np.min(model.eq_solimp[ix.welds, 0]))


def grasp_tolerance(model: mujoco.MjModel) -> float:
    """Relative tolerance of grasped quantities: 2 (1 - d) / d.

    MuJoCo's soft constraint solves (A + R) f = ... with R = (1 - d)/d diag(A) (approximately),
    against A f = ... for a hard Lagrange multiplier, so the constraint force, and the part of
    the acceleration it causes, differ by a relative (1 - d)/d; the factor 2 covers the
    approximate diagonal MuJoCo uses for R (measured: at most 1.4 (1 - d)/d).
    """
    d = weld_impedance(model)
    return 2.0 * (1.0 - d) / d


def sample_free_states(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n free-arm states: theta (n, 4), theta_d (n, 4), u (n, 4)."""
    return (
        rng.uniform(-np.pi, np.pi, (n, 4)),
        rng.uniform(-JOINT_SPEED, JOINT_SPEED, (n, 4)),
        rng.uniform(-FREE_TORQUE, FREE_TORQUE, (n, 4)),
    )


def sample_grasped_states(rng: np.random.Generator, n: int, params: RobotParams):
    """n states on the closed chain: theta, theta_d (n, 4), pose, pose rate (n, 3), u (n, 4)."""
    lo, hi = np.array(PAYLOAD_BOX).T
    pose = rng.uniform(lo, hi, (n, 3))
    rate = rng.uniform(-PAYLOAD_RATE, PAYLOAD_RATE, (n, 3))
    theta, dtheta = analytic.closed_chain_state(pose, rate, params)
    return theta, dtheta, pose, rate, rng.uniform(-GRASP_TORQUE, GRASP_TORQUE, (n, 4))


def _row(quantity: str, errors: list[float], tolerance: float, relative: bool = False) -> CheckRow:
    err = np.asarray(errors)
    return CheckRow(quantity, err.size, float(err.max()), float(np.median(err)), tolerance, relative)


def _rel(err: np.ndarray, scale: np.ndarray) -> float:
    return float(np.max(np.abs(err)) / max(float(np.max(np.abs(scale))), 1e-300))


def check_model(params: RobotParams | None = None, *, states: int = 1000, seed: int = 0) -> list[CheckRow]:
    """Compare MuJoCo with dar_mujoco.robot.analytic over `states` seeded random states per row."""
    params = params or RobotParams()
    model = load_model(params)
    probe = MujocoProbe(model, params.robot)
    ix, rng = probe.ix, np.random.default_rng(seed)

    names = (
        "mass matrix M",
        "Coriolis c",
        "damping B theta_d",
        "tip positions",
        "tip Jacobians",
        "free-arm accelerations",
        "tip accelerations (eq. 4/5)",
    )
    errors: dict[str, list[float]] = {n: [] for n in names}
    payload_m = np.diag([params.payload_mass, params.payload_mass, params.payload_inertia])
    for theta, dtheta, u in zip(*sample_free_states(rng, states), strict=True):
        probe.set_state(theta, dtheta, u)
        d = probe.data
        full_m = probe.mass_matrix()
        expected_m = np.zeros_like(full_m)
        expected_m[np.ix_(ix.arm_dof, ix.arm_dof)] = analytic.mass_matrix(theta, params)
        expected_m[np.ix_(ix.payload_dof, ix.payload_dof)] = payload_m
        qacc = analytic.forward_dynamics(theta, dtheta, u, params)
        errors["mass matrix M"].append(np.abs(full_m - expected_m).max())
        errors["Coriolis c"].append(
            np.abs(d.qfrc_bias[ix.arm_dof] - analytic.coriolis(theta, dtheta, params)).max()
        )
        errors["damping B theta_d"].append(
            np.abs(-d.qfrc_passive[ix.arm_dof] - analytic.damping_torque(dtheta, params)).max()
        )
        errors["tip positions"].append(
            np.abs(probe.tip_positions() - analytic.tip_positions(theta, params)).max()
        )
        errors["tip Jacobians"].append(
            np.abs(probe.tip_jacobians() - analytic.tip_jacobians(theta, params)).max()
        )
        errors["free-arm accelerations"].append(np.abs(d.qacc[ix.arm_dof] - qacc).max())
        errors["tip accelerations (eq. 4/5)"].append(
            np.abs(probe.tip_accelerations() - analytic.tip_accelerations(theta, dtheta, qacc, params)).max()
        )

    rel_tol = grasp_tolerance(model)
    grasp_acc, grasp_force = [], []
    for theta, dtheta, pose, rate, u in zip(*sample_grasped_states(rng, states, params), strict=True):
        probe.set_state(theta, dtheta, u, pose=pose, pose_rate=rate, grasped=True)
        chain = analytic.closed_chain_dynamics(theta, dtheta, pose, rate, u, params)
        expected = np.concatenate([chain.joint_acc, chain.payload_acc])
        mj_acc = np.concatenate([probe.data.qacc[ix.arm_dof], probe.data.qacc[ix.payload_dof]])
        # A relative force error e moves the accelerations by M^-1 G^T (e lambda): measure the
        # acceleration error against the most that a force error of lambda's size can cause.
        mobility = np.linalg.solve(
            analytic.chain_mass_matrix(theta, params),
            analytic.grasp_constraint_jacobian(theta, pose, params).T,
        )
        scale = np.abs(mobility).sum(axis=1).max() * np.abs(chain.tip_forces).max()
        grasp_acc.append(float(np.abs(mj_acc - expected).max() / scale))
        grasp_force.append(_rel(probe.tip_forces() - chain.tip_forces, chain.tip_forces))

    tolerances = {
        "mass matrix M": 1e-10,
        "Coriolis c": 1e-9,
        "damping B theta_d": 1e-9,
        "tip positions": 1e-12,
        "tip Jacobians": 1e-12,
        "free-arm accelerations": 1e-9,
        "tip accelerations (eq. 4/5)": 1e-9,
    }
    rows = [_row(name, errors[name], tolerances[name]) for name in names]
    rows.append(_row("grasped accelerations", grasp_acc, rel_tol, relative=True))
    rows.append(_row("grasp forces", grasp_force, rel_tol, relative=True))
    return rows


NOMINAL_TOLERANCE = 1e-10  # relative: the nominal model's quantities against the plant's MuJoCo
NOMINAL_ROWS = ("nominal M", "nominal M v", "nominal M^-1 v", "nominal bias c + g", "nominal tip Jacobians")


def check_nominal(params: RobotParams | None = None, *, states: int = 1000, seed: int = 0) -> list[CheckRow]:
    """The controllers' model from MuJoCo (robot.nominal.NominalModel, MuJoCo's C functions from
    compiled code) against the plant's MuJoCo model through the Python API (mj_fullM,
    qfrc_bias, mj_jacSite after mj_forward), for params' robot of any joint count, over
    `states` seeded random states: errors relative to the largest entry of the plant's."""
    from .nominal import NominalModel

    params = params or RobotParams()
    nominal, plant = NominalModel(params), load_model(params)
    data, ix, n = mujoco.MjData(plant), Indices(plant, params.robot), params.robot.dof
    rng, errors = np.random.default_rng(seed), {name: [] for name in NOMINAL_ROWS}
    full, jac = np.zeros((plant.nv, plant.nv)), np.zeros((3, plant.nv))
    for _ in range(states):
        q, dq, v = (
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(-JOINT_SPEED, JOINT_SPEED, n),
            rng.normal(size=n),
        )
        mujoco.mj_resetData(plant, data)
        data.qpos[ix.arm_qpos], data.qvel[ix.arm_dof] = q, dq
        mujoco.mj_forward(plant, data)
        mujoco.mj_fullM(plant, data, full)
        m = full[np.ix_(ix.arm_dof, ix.arm_dof)]
        tips = []
        for site in ix.tip_sites:
            mujoco.mj_jacSite(plant, data, jac, None, int(site))
            tips.append(jac[:, ix.arm_dof].copy())
        pairs = {
            "nominal M": (nominal.mass_matrix(q), m),
            "nominal M v": (nominal.mass_times(q, v), m @ v),
            "nominal M^-1 v": (nominal.mass_solve(q, v), np.linalg.solve(m, v)),
            "nominal bias c + g": (nominal.bias(q, dq), data.qfrc_bias[ix.arm_dof]),
            "nominal tip Jacobians": (nominal.tip_jacobians(q), np.concatenate(tips)),
        }
        for name, (got, expected) in pairs.items():
            errors[name].append(_rel(got - expected, expected))
    return [_row(name, errors[name], NOMINAL_TOLERANCE, relative=True) for name in NOMINAL_ROWS]


def format_table(rows: list[CheckRow]) -> str:
    """A Markdown table: quantity, states checked, max error, tolerance, verdict."""
    lines = [
        "| quantity | states | max error | median error | tolerance | verdict |",
        "|---|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        kind = " (rel.)" if r.relative else ""
        lines.append(
            f"| {r.quantity}{kind} | {r.states} | {r.max_error:.3g} | {r.median_error:.3g} | "
            f"{r.tolerance:.3g} | {'ok' if r.passed else 'FAIL'} |"
        )
    return "\n".join(lines)
