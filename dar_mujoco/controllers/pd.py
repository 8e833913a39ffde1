"""Joint-space PD: the simplest baseline, no model at all."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np

from .base import ControllerBase

if TYPE_CHECKING:
    from ..reference import RefSample


class PdController(ControllerBase):
    """u = -kp (q - q_ref) - kd (dq - dq_ref), (n, 4), N m; no feed-forward, no grasp model."""

    name: ClassVar[str] = "pd"

    def compute(self, t: float, q: np.ndarray, dq: np.ndarray, ref: RefSample) -> np.ndarray:
        """The command u (n, 4), N m."""
        q, dq = self._state(q, dq)
        e = q - np.asarray(ref.q, dtype=float)
        de = dq - np.asarray(ref.dq, dtype=float)
        u = -np.asarray(self.settings.kp) * e - np.asarray(self.settings.kd) * de
        return self.project_feedback(u, q, ref)
