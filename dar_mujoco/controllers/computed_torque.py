"""Computed torque on the nominal model: the textbook model-based baseline."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np

from .base import ControllerBase, mass_times

if TYPE_CHECKING:
    from ..reference import RefSample


class ComputedTorqueController(ControllerBase):
    """u = M (ddq_ref - kp e - kd e_dot) + c + B dq - tau_F(F_ref), nominal model, (n, 4), N m.

    e = q - q_ref; -tau_F squeezes the payload with eq. 8/10's forces once grasped.
    """

    name: ClassVar[str] = "computed-torque"

    def compute(self, t: float, q: np.ndarray, dq: np.ndarray, ref: RefSample) -> np.ndarray:
        """The command u (n, 4), N m."""
        q, dq = self._state(q, dq)
        e = q - np.asarray(ref.q, dtype=float)
        de = dq - np.asarray(ref.dq, dtype=float)
        acc = (
            np.asarray(ref.ddq, dtype=float)
            - np.asarray(self.settings.kp) * e
            - np.asarray(self.settings.kd) * de
        )
        feedback = mass_times(q, acc, self.nominal)
        return self.project_feedback(feedback, q, ref) - self.nominal_k(q, dq, ref)
