"""Dynamic surface control, eq. 16-28, on the nominal model (the paper's "certain" DSC).

The front end (errors, virtual control, filter, sliding surface) lives here once and serves
RBFN-DSC too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from .base import ControllerBase, mass_times, switching
from .settings import ControllerSettings

if TYPE_CHECKING:
    from ..reference import RefSample


@dataclass(frozen=True)
class Surface:
    """The DSC front end at one control instant; every field (n, 4)."""

    z1: np.ndarray  # q - q_ref, rad (eq. 16)
    dz1: np.ndarray  # z1_dot = dq - dq_ref, rad/s
    alpha: np.ndarray  # virtual control dq_ref - c1 z1, rad/s (eq. 23)
    alpha_dot: np.ndarray  # filter output rate (alpha - alpha_2f)/tau, rad/s^2 (eq. 20)
    s: np.ndarray  # sliding surface lam z1 + z2, z2 = dq - alpha_2f, rad/s (eq. 19, 21)


class DscFrontEnd:
    """Eq. 16-23 for n simulations: tracking error, virtual control, filter and surface.

    The filter tau alpha_2f_dot + alpha_2f = alpha starts at alpha_2f = alpha (first call) and
    is advanced over each control period by the exact update for alpha held constant.
    """

    def __init__(self, settings: ControllerSettings, *, control_period: float) -> None:
        self._lam = np.asarray(settings.lam)
        self._c1 = np.asarray(settings.c1)
        self._c2 = np.asarray(settings.c2)
        self._c3 = np.asarray(settings.c3)
        self._tau = settings.filter_tau
        self._kind, self._phi = settings.switching, settings.boundary_layer
        self._decay = -np.expm1(-control_period / settings.filter_tau)  # 1 - exp(-T/tau)
        self._alpha_f: np.ndarray | None = None
        self._alpha: np.ndarray | None = None

    def surface(self, q: np.ndarray, dq: np.ndarray, ref: RefSample) -> Surface:
        """The front end at the measured q, dq (n, 4) and the reference sample."""
        q_ref, dq_ref = np.asarray(ref.q, dtype=float), np.asarray(ref.dq, dtype=float)
        z1 = q - q_ref
        dz1 = dq - dq_ref
        alpha = dq_ref - self._c1 * z1
        if self._alpha_f is None:
            self._alpha_f = alpha.copy()
        alpha_dot = (alpha - self._alpha_f) / self._tau
        s = self._lam * z1 + (dq - self._alpha_f)
        self._alpha = alpha
        return Surface(z1=z1, dz1=dz1, alpha=alpha, alpha_dot=alpha_dot, s=s)

    def sliding_acceleration(self, surf: Surface) -> np.ndarray:
        """c2 sw(s) + c3 s + lam z1_dot - alpha_2f_dot, (n, 4), rad/s^2: the feedback is -M times it.

        With u = -M (this) - K on the exact model, s_dot = -c2 sw(s) - c3 s (eq. 22, 28).
        """
        sw = switching(surf.s, self._kind, self._phi)
        return self._c2 * sw + self._c3 * surf.s + self._lam * surf.dz1 - surf.alpha_dot

    def advance(self) -> None:
        """Move alpha_2f one control period on, alpha held at its value of the last surface()."""
        if self._alpha is None or self._alpha_f is None:
            return
        self._alpha_f = self._alpha_f + self._decay * (self._alpha - self._alpha_f)


class DscController(ControllerBase):
    """Eq. 28: u = -M (c2 sw(s) + c3 s + lam z1_dot - alpha_2f_dot) - K, nominal M and K.

    K = tau_F(F_ref) - c - B dq: the model's part of K (the disturbance T_d is unknown).
    extras: {"s": (n, 4)}.
    """

    name: ClassVar[str] = "dsc"

    def _on_reset(self) -> None:
        self.settings.validate_timing(self.control_period)
        self._front = DscFrontEnd(self.settings, control_period=self.control_period)

    def compute(self, t: float, q: np.ndarray, dq: np.ndarray, ref: RefSample) -> np.ndarray:
        """The command u (n, 4), N m."""
        q, dq = self._state(q, dq)
        surf = self._front.surface(q, dq, ref)
        feedback = -mass_times(q, self._front.sliding_acceleration(surf), self.nominal)
        u = self.project_feedback(feedback, q, ref) - self.nominal_k(q, dq, ref)
        self._front.advance()
        self._extras = {"s": surf.s}
        return u
