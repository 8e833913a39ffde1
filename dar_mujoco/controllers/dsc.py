"""Dynamic surface control, eq. 16-28, on the nominal model (the paper's "certain" DSC).

The law is dar_mujoco.core.laws.dsc_law; its front end (errors, virtual control, filter,
sliding surface, eq. 16-23) is shared with RBFN-DSC inside the laws.
"""

from __future__ import annotations

from typing import ClassVar

from ..core.layouts import LawId
from .base import DSC_FRONT_END, ControllerBase


class DscController(ControllerBase):
    """Eq. 28: u = -M (c2 sw(s) + c3 s + lam z1_dot - alpha_2f_dot) - K, nominal M and K.

    K = tau_F(F_ref) - c - B dq: the model's part of K (the disturbance T_d is unknown).
    The filter tau alpha_2f_dot + alpha_2f = alpha starts at alpha_2f = alpha (first call) and
    is advanced over each control period by the exact update for alpha held constant.
    extras: {"s": (n, 4)}.
    """

    name: ClassVar[str] = "dsc"
    reads: ClassVar[tuple[str, ...]] = (*DSC_FRONT_END, "squeeze_projection", "grasp_margin")

    def _on_reset(self) -> None:
        self.settings.validate_timing(self.control_period)
        law = self._bind(LawId.DSC)
        self.alpha_f = law.alpha_f
        self._extras = {"s": law.s}
