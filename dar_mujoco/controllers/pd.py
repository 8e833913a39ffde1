"""Joint-space PD: the simplest baseline, no model at all."""

from __future__ import annotations

from typing import ClassVar

from ..core.layouts import LawId
from .base import ControllerBase


class PdController(ControllerBase):
    """u = -kp (q - q_ref) - kd (dq - dq_ref), (n, 4), N m; no feed-forward, no grasp model.

    The law is dar_mujoco.core.laws.pd_law.
    """

    name: ClassVar[str] = "pd"
    reads: ClassVar[tuple[str, ...]] = ("kp", "kd", "squeeze_projection")

    def _on_reset(self) -> None:
        self._bind(LawId.PD)
