"""The controller protocol and the helpers the built-ins share.

Every array has a leading batch axis of n simulations: q, dq, u are (n, 4), in rad, rad/s and
N m. A controller knows the robot only through dar_mujoco.robot.analytic with the *nominal*
RobotParams it is given at reset; it never sees the plant (nor imports mujoco).

Sign convention of the grasp (ERRATA, "Dynamics"): M q_dd + c + B q_d = u + tau_F - T_d, where
tau_F is the joint torque the payload exerts on the arms. A controller that wants the arms to
squeeze with the grasp forces F therefore commands u = ... - tau_F(F).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from ..controller_settings import ControllerSettings, Switching
from ..core.arm import geometry
from ..core.laws import CompiledLaw, gains, project_rows, reference_rows, squeeze_directions, switch_values
from ..core.layouts import LawId
from ..core.loop import loop_io
from ..params import RobotParams
from ..robot import analytic
from .registry import ControllerError

if TYPE_CHECKING:
    from ..loop.reference import RefSample


# the settings of eq. 16-23's front end, read by DSC and RBFN-DSC
DSC_FRONT_END = ("lam", "c1", "c2", "c3", "filter_tau", "switching", "boundary_layer")
SWITCHING = {kind.name.lower(): int(kind) for kind in Switching}  # ControllerSettings.switching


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
        params: dict[str, Any] | None = None,
    ) -> None:
        """Start a run of n simulations from q0, dq0 (n, 4); reference(t) evaluates it at any t;
        params: the scenario's [controller.params] (a plugin's own settings, which it validates;
        a reset without this argument is called without it when there are none)."""
        ...

    def compute(self, t: float, q: np.ndarray, dq: np.ndarray, ref: RefSample) -> np.ndarray:
        """The command u (n, 4), N m, at time t (s) from the measured q, dq (n, 4); held for a period."""
        ...

    def extras(self) -> dict[str, np.ndarray]:
        """Per-simulation values of the last compute to log (leading axis n); {} if none."""
        ...


def switching(s: np.ndarray, kind: str, boundary_layer: float) -> np.ndarray:
    """sign(s), sat(s/phi) or tanh(s/phi), elementwise; same shape as s, dimensionless."""
    if kind not in SWITCHING:
        raise ControllerError(f"switching: unknown kind {kind!r}")
    flat = np.ascontiguousarray(s, dtype=float).ravel()
    out = np.empty_like(flat)
    switch_values(flat, SWITCHING[kind], float(boundary_layer), out)
    return out.reshape(np.shape(s))


def reference_grasp_force(ref: RefSample, params: RobotParams, *, margin: float) -> np.ndarray:
    """F_ref = [F1, Fs1y, F2, Fs2y] of eq. 8/10 on the reference payload acceleration, (..., 4), N.

    Zero before the grasp. Eq. 8/10 need the payload's acceleration, which depends on q_dd (an
    algebraic loop); the reference's breaks it (ERRATA, "Payload").
    """
    force = analytic.grasp_forces(np.asarray(ref.ddpayload, dtype=float)[..., :2], params, margin=margin)
    return np.where(np.asarray(ref.grasped, dtype=bool)[..., None], force, 0.0)


def _rows_of(x: Any) -> np.ndarray:
    return np.ascontiguousarray(np.atleast_2d(np.asarray(x, dtype=float)))


def squeeze_direction(q: np.ndarray, params: RobotParams) -> np.ndarray:
    """g = d|p1 - p2|/dq, the joint-space direction of a pure squeeze, (n, 4), m/rad.

    A torque along g only pushes the tips together or apart; zero where the tips coincide.
    """
    q = _rows_of(q)
    out = np.empty_like(q)
    squeeze_directions(q, geometry(params), out)
    return out


def project_out(u: np.ndarray, g: np.ndarray) -> np.ndarray:
    """u - (u.g)/(g.g) g row by row, (n, 4); rows with g = 0 are left as they are."""
    out = _rows_of(u).copy()
    project_rows(out, _rows_of(g))
    return out


class ControllerBase:
    """Shared state and helpers of the built-in controllers; subclasses write compute."""

    name: ClassVar[str] = "base"
    # the [controller] settings the law reads (the rest of ControllerSettings it never sees):
    # `dar tune --param` refuses a field outside them, whose trials would all score the same
    reads: ClassVar[tuple[str, ...]] = ()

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
        params: dict[str, Any] | None = None,
    ) -> None:
        """Start a run of n simulations (see Controller.reset); the built-ins take their settings
        from `settings` and ignore a plugin's `params`."""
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
        self._geo = geometry(nominal)
        self._gains = gains(settings, self.control_period)
        self._on_reset()
        self._ready = True

    def _on_reset(self) -> None:
        """Hook: set up the controller's own state after reset stored the common one."""

    def reference_rows(self, ref: RefSample) -> np.ndarray:
        """The law's reference rows (..., REF.size) of a RefSample, F_ref on the nominal model."""
        force = reference_grasp_force(ref, self.nominal, margin=self.settings.grasp_margin)
        return reference_rows(ref, force)

    def compute(self, t: float, q: np.ndarray, dq: np.ndarray, ref: RefSample) -> np.ndarray:
        """The command u (n, 4), N m (see Controller.compute)."""
        q, dq = self._state(q, dq)
        u = np.empty((self.n, 4))
        rows = np.atleast_2d(self.reference_rows(ref))
        io, applied = loop_io(self.n), np.empty((self.n, 4))
        self.law.step(np.ascontiguousarray(q), np.ascontiguousarray(dq), rows, 0, u, io, applied)
        return u

    def _bind(self, law: LawId, centers: np.ndarray | None = None) -> CompiledLaw:
        """The compiled law of this run (settings, nominal model, fresh state for n simulations):
        self.law.step(q, dq, rows, j, u, io, ctrl) is the closed loop's one call per control
        step (see dar_mujoco.core.laws)."""
        self.law = CompiledLaw.make(law, self._gains, self._geo, self.n, centers)
        return self.law

    def extras(self) -> dict[str, np.ndarray]:
        """Copies of the values logged by the last compute."""
        return {key: value.copy() for key, value in self._extras.items()}

    # -- helpers ---------------------------------------------------------------------------------
    def _rows(self, what: str, x: Any) -> np.ndarray:
        arr = np.asarray(x, dtype=float)
        if arr.shape != (self.n, 4):
            raise ControllerError(f"{self.name}: {what} must have shape ({self.n}, 4), got {arr.shape}")
        return arr

    def _state(self, q: Any, dq: Any) -> tuple[np.ndarray, np.ndarray]:
        if not self._ready:
            raise ControllerError(f"{self.name}: compute called before reset")
        return self._rows("q", q), self._rows("dq", dq)
