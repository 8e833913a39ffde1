"""Plants: one interface, three physics (`--plant mujoco|analytic|paper`).

- `mujoco`: the MJCF model stepped by MuJoCo; the grasp is two point welds switched on at the
  grasp time; joint disturbances enter through qfrc_applied, payload forces through
  xfrc_applied; grasp forces are read from the welds' constraint forces.
- `analytic`: the corrected closed chain (dar_mujoco.analytic, Lagrange multipliers), fixed-step
  RK4 with Baumgarte stabilisation of the grasp constraints.
- `paper`: eq. 12 as the paper means it (corrected formulas): the arms are uncoupled except
  through F of eq. 8/10 evaluated on the reference payload accelerations; the chain is never
  enforced, and the payload is wherever the tips are.

Every plant holds n simulations (n = 1 for a single run) and exposes (n, ...) arrays.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import ClassVar

import mujoco
import numpy as np

from . import analytic, kernels
from .errors import DarError
from .model import Indices, activate_grasp, load_model
from .reference import Reference
from .scenario import Scenario

# Baumgarte stabilisation of the analytic closed chain, rad/s: fast against the motion
# (the chain's slowest time constant is the damping's, about 5 ms), slow against RK4's step.
BAUMGARTE_RATE = 200.0


class PlantError(DarError):
    """An unknown plant, or a plant asked for something it cannot do."""


class Plant(ABC):
    """n simulations of the dual-arm robot; state arrays are (n, ...)."""

    name: ClassVar[str]

    def __init__(self, scenario: Scenario, reference: Reference, n: int = 1):
        self.scenario, self.reference, self.n = scenario, reference, n
        self.params = scenario.robot
        self.dt = scenario.time.timestep
        self.substeps = scenario.time.substeps
        self.grasped = False

    @abstractmethod
    def reset(self, q0: np.ndarray, dq0: np.ndarray) -> None:
        """Arms at q0, dq0 (n, 4); payload at rest at the grasp pose; grasp off."""

    @abstractmethod
    def advance(self, t: float, joint: np.ndarray | None, payload: np.ndarray | None) -> None:
        """Advance one control period (scenario.time.substeps physics steps) from time t (s)
        under the motor torques in ctrl (see state_views), held; joint (substeps, n, 4) N m and
        payload (substeps, n, 3) are the disturbance of each physics step (None: zero)."""

    @abstractmethod
    def state_views(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Live (q (n, 4), dq (n, 4), payload pose (n, 3), ctrl (n, 4)) arrays until the next
        reset: the state follows the plant as it advances (read it, never write it); ctrl is
        the motor torque (N m) the next advance applies, written by the controller's kernel."""

    @abstractmethod
    def grasp(self) -> None:
        """Switch the grasp on (at the current state)."""

    q: np.ndarray  # (n, 4) rad
    dq: np.ndarray  # (n, 4) rad/s

    @property
    @abstractmethod
    def payload_pose(self) -> np.ndarray:
        """(n, 3): payload centre x, y (m) and yaw (rad)."""

    @property
    def tips(self) -> np.ndarray:
        """(n, 2, 2): tip positions, m."""
        return analytic.tip_positions(self.q, self.params)

    @property
    @abstractmethod
    def grasp_force(self) -> np.ndarray:
        """(n, 4): [F1, Fs1y, F2, Fs2y], the grasps' squeeze and tangential force on the payload, N."""

    @property
    @abstractmethod
    def grasp_violation(self) -> np.ndarray:
        """(n,): the larger grasp constraint residual, m."""

    def violation(self) -> float:
        """The largest grasp constraint residual over the simulations, m (0 before the grasp)."""
        return float(self.grasp_violation.max()) if self.grasped else 0.0

    def problem(self) -> str | None:
        """Why the physics cannot be trusted any more (None while it can)."""
        return None


def _block(arr: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """arr[idx] as a view: the model's named addresses are consecutive."""
    if not np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        raise PlantError(f"addresses {idx.tolist()} are not consecutive; the MJCF's joint order changed")
    return arr[idx[0] : idx[0] + idx.size]


class MujocoPlant(Plant):
    """The MJCF model stepped by MuJoCo (one MjData; n = 1)."""

    name = "mujoco"
    _WARNINGS = ("mjWARN_BADQACC", "mjWARN_BADQPOS", "mjWARN_BADQVEL", "mjWARN_BADCTRL")

    def __init__(self, scenario: Scenario, reference: Reference, n: int = 1):
        if n != 1:
            raise PlantError("the mujoco plant runs one simulation; use the batch plant for more")
        super().__init__(scenario, reference, n)
        self.model = load_model(scenario.robot, scenario.task)
        self.model.opt.timestep = self.dt
        self.data = mujoco.MjData(self.model)
        self.ix = Indices(self.model)
        self._payload_body = self.model.body("payload").id
        self._default_eq_data = self.model.eq_data.copy()
        # A bad acceleration leaves the state non-finite (caught at the next step) instead of
        # silently resetting the simulation to qpos0.
        self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET

    def reset(self, q0: np.ndarray, dq0: np.ndarray) -> None:
        m, d, ix = self.model, self.data, self.ix
        m.eq_data[:] = self._default_eq_data
        mujoco.mj_resetData(m, d)
        d.qpos[ix.arm_qpos], d.qvel[ix.arm_dof] = q0[0], dq0[0]
        d.eq_active[ix.welds] = 0
        self.grasped = False
        self._nefc = -1
        mujoco.mj_forward(m, d)
        self._views = (
            _block(d.qpos, ix.arm_qpos)[None, :],
            _block(d.qvel, ix.arm_dof)[None, :],
            _block(d.qpos, ix.payload_qpos)[None, :],
            _block(d.ctrl, ix.actuators)[None, :],
        )
        self._qfrc = _block(d.qfrc_applied, ix.arm_dof)

    def state_views(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self._views

    @property
    def q(self) -> np.ndarray:  # type: ignore[override]
        return self._views[0].copy()

    @property
    def dq(self) -> np.ndarray:  # type: ignore[override]
        return self._views[1].copy()

    def advance(self, t: float, joint: np.ndarray | None, payload: np.ndarray | None) -> None:
        m, d = self.model, self.data
        if joint is None and payload is None:
            mujoco.mj_step(m, d, self.substeps)
            return
        for j in range(self.substeps):
            if joint is not None:
                self._qfrc[:] = joint[j, 0]
            if payload is not None:
                d.xfrc_applied[self._payload_body, 0:2] = payload[j, 0, 0:2]
                d.xfrc_applied[self._payload_body, 5] = payload[j, 0, 2]
            mujoco.mj_step(m, d)

    def grasp(self) -> None:
        mujoco.mj_forward(self.model, self.data)
        if self.scenario.grasp.anchor == "current":
            activate_grasp(self.model, self.data)
        else:
            self.data.eq_active[self.ix.welds] = 1
        mujoco.mj_forward(self.model, self.data)  # the welds' constraint rows exist from now on
        self.grasped = True

    @property
    def payload_pose(self) -> np.ndarray:
        return self.data.qpos[self.ix.payload_qpos][None, :].copy()

    def _weld_rows(self) -> np.ndarray | None:
        """(2, 3): each weld's translational constraint rows (cached while nefc stays), or None
        before the welds' rows exist (they appear at the step after activation)."""
        d = self.data
        if d.nefc != self._nefc:
            self._nefc = d.nefc
            eq = d.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY
            rows = [np.flatnonzero(eq & (d.efc_id == weld))[:3] for weld in self.ix.welds]
            self._rows = np.array(rows) if all(r.size == 3 for r in rows) else None
        return self._rows if self.grasped else None

    @property
    def grasp_force(self) -> np.ndarray:
        rows = self._weld_rows()
        if rows is None:
            return np.zeros((1, 4))
        tip_forces = self.data.efc_force[rows[:, :2]]
        return analytic.grasp_from_tip_forces(tip_forces, self.data.qpos[self.ix.payload_qpos[2]])[None, :]

    @property
    def grasp_violation(self) -> np.ndarray:
        return np.array([self.violation()])

    def violation(self) -> float:
        rows = self._weld_rows()
        return 0.0 if rows is None else kernels.weld_violation(self.data.efc_pos, rows)

    def problem(self) -> str | None:
        for name in self._WARNINGS:
            if self.data.warning[getattr(mujoco.mjtWarning, name)].number > 0:
                return f"MuJoCo warning {name[7:]} at t = {self.data.time:.6g} s"
        return None


def _rk4(f: Callable[[float, np.ndarray], np.ndarray], t: float, x: np.ndarray, h: float) -> np.ndarray:
    k1 = f(t, x)
    k2 = f(t + h / 2, x + h / 2 * k1)
    k3 = f(t + h / 2, x + h / 2 * k2)
    k4 = f(t + h, x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


class AnalyticPlant(Plant):
    """The corrected closed chain, fixed-step RK4. State x = (theta, payload pose, rates)."""

    name = "analytic"

    def reset(self, q0: np.ndarray, dq0: np.ndarray) -> None:
        pose = np.zeros((self.n, 3))
        pose[:, :2] = self.scenario.task.grasp_center
        self.x = np.concatenate([q0, pose, dq0, np.zeros((self.n, 3))], axis=1).astype(float)
        self.u = np.zeros((self.n, 4))
        self.grasped = False
        self._forces = np.zeros((self.n, 4))

    q = property(lambda self: self.x[:, :4].copy())  # type: ignore[assignment]
    dq = property(lambda self: self.x[:, 7:11].copy())  # type: ignore[assignment]

    @property
    def payload_pose(self) -> np.ndarray:
        return self.x[:, 4:7].copy()

    def _derivative(
        self, u: np.ndarray, joint: np.ndarray | None, payload: np.ndarray | None, record: list
    ) -> Callable:
        p = self.params
        if payload is None:
            payload = np.zeros((self.n, 3))

        def f(t: float, x: np.ndarray) -> np.ndarray:
            theta, pose, dtheta, rate = x[:, :4], x[:, 4:7], x[:, 7:11], x[:, 11:]
            if self.grasped:
                g = analytic.grasp_constraint_jacobian(theta, pose, p)
                residual = (analytic.tip_positions(theta, p) - analytic.payload_ends(pose, p)).reshape(-1, 4)
                qd = np.concatenate([dtheta, rate], axis=1)
                w = BAUMGARTE_RATE
                stab = -2 * w * np.einsum("nij,nj->ni", g, qd) - w**2 * residual
                chain = analytic.closed_chain_dynamics(
                    theta,
                    dtheta,
                    pose,
                    rate,
                    u,
                    p,
                    joint_force=joint,
                    payload_force=payload,
                    constraint_acceleration=stab,
                )
                if not record:
                    record.append(chain.grasp_force)
                acc = np.concatenate([chain.joint_acc, chain.payload_acc], axis=1)
            else:
                arm = analytic.forward_dynamics(theta, dtheta, u, p, joint_force=joint)
                body = payload / np.array([p.payload_mass, p.payload_mass, p.payload_inertia])
                acc = np.concatenate([arm, body], axis=1)
            return np.concatenate([x[:, 7:], acc], axis=1)

        return f

    def advance(self, t: float, joint: np.ndarray | None, payload: np.ndarray | None) -> None:
        for j in range(self.substeps):
            record: list = []
            f = self._derivative(
                self.u, None if joint is None else joint[j], None if payload is None else payload[j], record
            )
            self.x[:] = _rk4(f, t + j * self.dt, self.x, self.dt)
            if record:
                self._forces = record[0]

    def state_views(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.x[:, :4], self.x[:, 7:11], self.x[:, 4:7], self.u

    def grasp(self) -> None:
        """The payload takes the pose the tips define; an inelastic grasp removes the velocity
        that breaks the constraints (q_d <- q_d - M^-1 G^T (G M^-1 G^T)^-1 G q_d)."""
        p = self.params
        theta = self.x[:, :4]
        pose = analytic.payload_pose(theta, p)
        self.x[:, 4:7], self.x[:, 11:] = pose, 0.0
        mass = analytic.chain_mass_matrix(theta, p)
        g = analytic.grasp_constraint_jacobian(theta, pose, p)
        minv_gt = np.linalg.solve(mass, np.swapaxes(g, -1, -2))
        qd = self.x[:, 7:]
        lam = np.linalg.solve(g @ minv_gt, np.einsum("nij,nj->ni", g, qd)[..., None])[..., 0]
        self.x[:, 7:] = qd - np.einsum("nij,nj->ni", minv_gt, lam)
        self.grasped = True

    @property
    def grasp_force(self) -> np.ndarray:
        return self._forces.copy()

    @property
    def grasp_violation(self) -> np.ndarray:
        if not self.grasped:
            return np.zeros(self.n)
        residual = analytic.tip_positions(self.q, self.params) - analytic.payload_ends(
            self.payload_pose, self.params
        )
        return np.linalg.norm(residual, axis=-1).max(axis=-1)

    def problem(self) -> str | None:
        return None if np.all(np.isfinite(self.x)) else "the analytic state is not finite"


class PaperPlant(Plant):
    """Eq. 12: free arms driven by u + tau_F(F) - T_d, F from eq. 8/10 on the reference."""

    name = "paper"

    def reset(self, q0: np.ndarray, dq0: np.ndarray) -> None:
        self.x = np.concatenate([q0, dq0], axis=1).astype(float)
        self.u = np.zeros((self.n, 4))
        self.grasped = False
        self._forces = np.zeros((self.n, 4))
        self._pose = self._payload_pose()

    q = property(lambda self: self.x[:, :4].copy())  # type: ignore[assignment]
    dq = property(lambda self: self.x[:, 4:].copy())  # type: ignore[assignment]

    def _grasp_forces(self, t: float) -> np.ndarray:
        if not self.grasped:
            return np.zeros((self.n, 4))
        acc = self.reference(t).ddpayload[:2]
        return np.broadcast_to(analytic.grasp_forces(acc, self.params), (self.n, 4))

    def advance(self, t: float, joint: np.ndarray | None, payload: np.ndarray | None) -> None:
        p, u = self.params, self.u
        for j in range(self.substeps):
            extra = np.zeros((self.n, 4)) if joint is None else joint[j]

            def f(tt: float, x: np.ndarray, extra=extra) -> np.ndarray:
                theta, dtheta = x[:, :4], x[:, 4:]
                tau_f = analytic.grasp_torque(theta, self._grasp_forces(tt), p)
                acc = analytic.forward_dynamics(theta, dtheta, u, p, joint_force=tau_f + extra)
                return np.concatenate([dtheta, acc], axis=1)

            start = t + j * self.dt
            self._forces = self._grasp_forces(start)
            self.x[:] = _rk4(f, start, self.x, self.dt)
        self._pose[:] = self._payload_pose()

    def state_views(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.x[:, :4], self.x[:, 4:], self._pose, self.u

    def grasp(self) -> None:
        self.grasped = True
        self._pose[:] = self._payload_pose()

    @property
    def payload_pose(self) -> np.ndarray:
        return self._pose.copy()

    def _payload_pose(self) -> np.ndarray:
        if not self.grasped:
            pose = np.zeros((self.n, 3))
            pose[:, :2] = self.scenario.task.grasp_center
            return pose
        return analytic.payload_pose(self.q, self.params)

    @property
    def grasp_force(self) -> np.ndarray:
        return np.array(self._forces)

    @property
    def grasp_violation(self) -> np.ndarray:
        """How far the tips are from holding a payload of length d1: | |p1 - p2| - d1 | / 2."""
        if not self.grasped:
            return np.zeros(self.n)
        tips = self.tips
        span = np.linalg.norm(tips[:, 0] - tips[:, 1], axis=-1)
        return np.abs(span - self.params.payload_length) / 2

    def problem(self) -> str | None:
        return None if np.all(np.isfinite(self.x)) else "the paper-model state is not finite"


PLANTS: dict[str, type[Plant]] = {cls.name: cls for cls in (MujocoPlant, AnalyticPlant, PaperPlant)}


def plant_class(name: str) -> type[Plant]:
    """The plant class called `name`; PlantError listing the available ones otherwise."""
    if name not in PLANTS:
        raise PlantError(f"unknown plant {name!r}; available: {', '.join(sorted(PLANTS))}")
    return PLANTS[name]


def create_plant(name: str, scenario: Scenario, reference: Reference, n: int = 1) -> Plant:
    """The plant called `name`, holding n simulations of the scenario."""
    return plant_class(name)(scenario, reference, n)
