"""Joint-space PD: the simplest baseline, no model at all."""

from __future__ import annotations

from dataclasses import dataclass

from ..core.arm import jit
from ..core.laws import project_feedback
from .law import Law, per_joint


@dataclass(frozen=True)
class PdSettings:
    kp: tuple = per_joint()  # N m/rad
    kd: tuple = per_joint()  # N m s/rad
    squeeze_projection: bool


@jit
def pd_step(settings, state, ref, q, dq, model, out):
    """out = -kp (q - q_ref) - kd (dq - dq_ref), squeeze-projected when asked."""
    for j in range(q.shape[0]):
        out[j] = -settings.kp[j] * (q[j] - ref.q[j]) - settings.kd[j] * (dq[j] - ref.dq[j])
    project_feedback(out, q, ref, settings.squeeze_projection, model)
    return 0


class PdController(Law):
    """u = -kp (q - q_ref) - kd (dq - dq_ref), (n, 4), N m; no feed-forward, no grasp model."""

    name = "pd"
    Settings = PdSettings
    reads_params = False
    step = pd_step
