"""Computed torque on the nominal model: the textbook model-based baseline."""

from __future__ import annotations

from typing import ClassVar

from ..core.layouts import LawId
from .base import ControllerBase


class ComputedTorqueController(ControllerBase):
    """u = M (ddq_ref - kp e - kd e_dot) + c + B dq - tau_F(F_ref), nominal model, (n, 4), N m.

    e = q - q_ref; -tau_F squeezes the payload with eq. 8/10's forces once grasped. The law is
    dar_mujoco.core.laws.computed_torque_law.
    """

    name: ClassVar[str] = "computed-torque"
    reads: ClassVar[tuple[str, ...]] = ("kp", "kd", "squeeze_projection", "grasp_margin")

    def _on_reset(self) -> None:
        self._bind(LawId.COMPUTED_TORQUE)
