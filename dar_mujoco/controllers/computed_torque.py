"""Computed torque on the nominal model: the textbook model-based baseline."""

from __future__ import annotations

from ..core.arm import jit
from ..core.laws import mass_times, project_feedback, subtract_k
from ..core.layouts import J
from .law import Law
from .pd import PdSettings

STATE = {"acc": (J,), "k": (J,)}  # work: the commanded acceleration, K


@jit
def computed_torque_step(settings, state, ref, q, dq, model, out):
    """out = M (ddq_ref - kp e - kd e_dot) - K, nominal M and K."""
    acc = state.acc
    for j in range(q.shape[0]):
        e, de = q[j] - ref.q[j], dq[j] - ref.dq[j]
        acc[j] = ref.ddq[j] - settings.kp[j] * e - settings.kd[j] * de
    mass_times(q, acc, model, out)
    project_feedback(out, q, ref, settings.squeeze_projection, model)
    subtract_k(out, q, dq, ref, model, state.k)
    return 0


class ComputedTorqueController(Law):
    """u = M (ddq_ref - kp e - kd e_dot) + c + B dq - tau_F(F_ref), nominal model, (n, 4), N m.

    e = q - q_ref; -tau_F squeezes the payload with eq. 8/10's forces once grasped.
    """

    name = "computed-torque"
    Settings = PdSettings
    state = STATE
    also_reads = ("grasp_margin",)
    reads_params = False
    step = computed_torque_step
