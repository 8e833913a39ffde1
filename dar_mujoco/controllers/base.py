"""The controller protocol and the helpers the built-ins share.

Every array has a leading batch axis of n simulations: q, dq, u are (n, 4), in rad, rad/s and
N m. A controller knows the robot only through dar_mujoco.analytic with the *nominal*
RobotParams it is given at reset; it never sees the plant (nor imports mujoco).

Sign convention of the grasp (ERRATA, "Dynamics"): M q_dd + c + B q_d = u + tau_F - T_d, where
tau_F is the joint torque the payload exerts on the arms. A controller that wants the arms to
squeeze with the grasp forces F therefore commands u = ... - tau_F(F).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from .. import analytic
from ..params import RobotParams
from .registry import ControllerError
from .settings import ControllerSettings

if TYPE_CHECKING:
    from ..reference import RefSample


@runtime_checkable
class Controller(Protocol):
    """What the runner drives: reset once per run, then compute once per control period."""

    name: ClassVar[str]

    def reset(
        self,
        *,
        n: int,
        nominal: RobotParams,
        settings: ControllerSettings,
        control_period: float,
        q0: np.ndarray,
        dq0: np.ndarray,
        reference: Callable[[float | np.ndarray], RefSample],
        duration: float,
        rng: np.random.Generator,
    ) -> None:
        """Start a run of n simulations from q0, dq0 (n, 4); reference(t) evaluates it at any t."""
        ...

    def compute(self, t: float, q: np.ndarray, dq: np.ndarray, ref: RefSample) -> np.ndarray:
        """The command u (n, 4), N m, at time t (s) from the measured q, dq (n, 4); held for a period."""
        ...

    def extras(self) -> dict[str, np.ndarray]:
        """Per-simulation values of the last compute to log (leading axis n); {} if none."""
        ...


def switching(s: np.ndarray, kind: str, boundary_layer: float) -> np.ndarray:
    """sign(s), sat(s/phi) or tanh(s/phi), elementwise; same shape as s, dimensionless."""
    if kind == "sign":
        return np.sign(s)
    if kind == "sat":
        return np.clip(s / boundary_layer, -1.0, 1.0)
    if kind == "tanh":
        return np.tanh(s / boundary_layer)
    raise ControllerError(f"switching: unknown kind {kind!r}")


def mass_times(q: np.ndarray, acc: np.ndarray, params: RobotParams) -> np.ndarray:
    """M(q) acc with the given parameters, (n, 4), N m, for q, acc (n, 4)."""
    return np.einsum("nij,nj->ni", analytic.mass_matrix(q, params), acc)


def reference_grasp_force(ref: RefSample, params: RobotParams, *, margin: float) -> np.ndarray:
    """F_ref = [F1, Fs1y, F2, Fs2y] of eq. 8/10 on the reference payload acceleration, (4,), N.

    Zero before the grasp. Eq. 8/10 need the payload's acceleration, which depends on q_dd (an
    algebraic loop); the reference's breaks it (ERRATA, "Payload").
    """
    if not bool(ref.grasped):
        return np.zeros(4)
    return analytic.grasp_forces(np.asarray(ref.ddpayload, dtype=float)[:2], params, margin=margin)


def squeeze_direction(q: np.ndarray, params: RobotParams) -> np.ndarray:
    """g = d|p1 - p2|/dq, the joint-space direction of a pure squeeze, (n, 4), m/rad.

    A torque along g only pushes the tips together or apart; zero where the tips coincide.
    """
    tips = analytic.tip_positions(q, params)
    jac = analytic.tip_jacobians(q, params)
    diff = tips[:, 0, :] - tips[:, 1, :]
    dist = np.linalg.norm(diff, axis=-1, keepdims=True)
    unit = np.divide(diff, dist, out=np.zeros_like(diff), where=dist > 0)
    return np.einsum("ni,nij->nj", unit, jac[:, 0:2, :] - jac[:, 2:4, :])


def project_out(u: np.ndarray, g: np.ndarray) -> np.ndarray:
    """u - (u.g)/(g.g) g row by row, (n, 4); rows with g = 0 are left as they are."""
    gg = np.sum(g * g, axis=-1, keepdims=True)
    coef = np.divide(np.sum(u * g, axis=-1, keepdims=True), gg, out=np.zeros_like(gg), where=gg > 0)
    return u - coef * g


class ControllerBase:
    """Shared state and helpers of the built-in controllers; subclasses write compute."""

    name: ClassVar[str] = "base"

    def __init__(self) -> None:
        self._ready = False
        self._extras: dict[str, np.ndarray] = {}

    def reset(
        self,
        *,
        n: int,
        nominal: RobotParams,
        settings: ControllerSettings,
        control_period: float,
        q0: np.ndarray,
        dq0: np.ndarray,
        reference: Callable[[float | np.ndarray], RefSample],
        duration: float,
        rng: np.random.Generator,
    ) -> None:
        """Start a run of n simulations (see Controller.reset)."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ControllerError(f"{self.name}: n must be an integer >= 1, got {n!r}")
        if not (np.isfinite(control_period) and control_period > 0):
            raise ControllerError(f"{self.name}: control_period must be > 0, got {control_period!r}")
        if not (np.isfinite(duration) and duration >= 0):
            raise ControllerError(f"{self.name}: duration must be >= 0, got {duration!r}")
        self.n = int(n)
        self.nominal = nominal
        self.settings = settings
        self.control_period = float(control_period)
        self.reference = reference
        self.duration = float(duration)
        self.rng = rng
        self.q0 = self._rows("q0", q0)
        self.dq0 = self._rows("dq0", dq0)
        self._extras = {}
        self._on_reset()
        self._ready = True

    def _on_reset(self) -> None:
        """Hook: set up the controller's own state after reset stored the common one."""

    def compute(self, t: float, q: np.ndarray, dq: np.ndarray, ref: RefSample) -> np.ndarray:
        """The command u (n, 4), N m (see Controller.compute)."""
        raise NotImplementedError

    def extras(self) -> dict[str, np.ndarray]:
        """Copies of the values logged by the last compute."""
        return {key: value.copy() for key, value in self._extras.items()}

    # -- helpers for compute -----------------------------------------------------------------
    def _rows(self, what: str, x: Any) -> np.ndarray:
        arr = np.asarray(x, dtype=float)
        if arr.shape != (self.n, 4):
            raise ControllerError(f"{self.name}: {what} must have shape ({self.n}, 4), got {arr.shape}")
        return arr

    def _state(self, q: Any, dq: Any) -> tuple[np.ndarray, np.ndarray]:
        if not self._ready:
            raise ControllerError(f"{self.name}: compute called before reset")
        return self._rows("q", q), self._rows("dq", dq)

    def switch(self, s: np.ndarray) -> np.ndarray:
        """The settings' switching function of s, (n, 4)."""
        return switching(s, self.settings.switching, self.settings.boundary_layer)

    def grasp_torque(self, q: np.ndarray, ref: RefSample) -> np.ndarray:
        """tau_F of the reference grasp forces on the nominal arms, (n, 4), N m; zero before the grasp.

        This is the torque the payload exerts on the arms: command -tau_F to squeeze.
        """
        force = reference_grasp_force(ref, self.nominal, margin=self.settings.grasp_margin)
        if not force.any():
            return np.zeros_like(q)
        # The reference payload's yaw (0 in the protocol) is the frame F is written in.
        yaw = float(np.asarray(ref.payload, dtype=float)[2])
        return analytic.grasp_torque(q, np.broadcast_to(force, q.shape), self.nominal, payload_yaw=yaw)

    def nominal_k(self, q: np.ndarray, dq: np.ndarray, ref: RefSample) -> np.ndarray:
        """K of eq. 15 on the nominal model without T_d (unknown) and G (zero in-plane), (n, 4), N m.

        K = tau_F(F_ref) - c(q, dq) - B dq; the law that cancels it commands -K.
        """
        return (
            self.grasp_torque(q, ref)
            - analytic.coriolis(q, dq, self.nominal)
            - analytic.damping_torque(dq, self.nominal)
        )

    def project_feedback(self, u_fb: np.ndarray, q: np.ndarray, ref: RefSample) -> np.ndarray:
        """u_fb without its component along the squeeze direction g, when squeeze_projection is on
        and the payload is grasped (otherwise u_fb itself), (n, 4), N m.

        While grasped, a torque along g is a pair of equal and opposite tip forces on the line
        between the tips: the rigid payload absorbs it, so feedback there moves nothing and only
        fights the squeeze the feed-forward commands.
        """
        if not (self.settings.squeeze_projection and bool(ref.grasped)):
            return u_fb
        return project_out(u_fb, squeeze_direction(q, self.nominal))
