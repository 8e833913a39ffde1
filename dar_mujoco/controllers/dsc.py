"""Dynamic surface control, eq. 16-28, on the nominal model (the paper's "certain" DSC).

The front end (errors, virtual control, filter, sliding surface, eq. 16-23) is `surface`,
which RBFN-DSC shares: its settings have DscSettings' fields and the filter's decay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..controller_settings import SWITCHING
from ..core.arm import inline, jit
from ..core.laws import mass_times, project_feedback, subtract_k, switch
from ..core.layouts import J
from .law import Law, choice, per_joint, settings_layout, settings_values


@dataclass(frozen=True)
class DscSettings:
    lam: tuple = per_joint()  # lambda of eq. 21, 1/s
    c1: tuple = per_joint()  # eq. 23, 1/s
    c2: tuple = per_joint()  # switching gain of eq. 27, rad/s^2
    c3: tuple = per_joint()  # eq. 27, 1/s
    filter_tau: float  # tau of the filter eq. 20, s
    switching: str = choice(SWITCHING)  # sw(s)
    boundary_layer: float  # phi of sat/tanh, rad/s
    squeeze_projection: bool


# the settings vector: DscSettings, then the filter's one-period decay 1 - exp(-T/tau)
SETTINGS = settings_layout(DscSettings, decay=())
# the state: the sliding surface s (logged), the filter state alpha_2f (rad/s), 1.0 once it
# started, and work (the surface's acceleration term, K)
LOG = {"s": "rad/s"}
STATE = {"s": (J,), "alpha_f": (J,), "started": (), "acc": (J,), "k": (J,)}


def dsc_settings_vector(law: Law, config, layout, **more) -> np.ndarray:
    """The settings vector of a DSC front end: the Settings, the filter's decay and `more`, in
    the layout."""
    decay = -math.expm1(-law.control_period / config.filter_tau)  # 1 - exp(-T/tau)
    layout = layout.for_joints(law.joints)
    return layout.fill(layout.zeros(), **settings_values(config), decay=decay, **more)


@inline
def surface(q, dq, ref, settings, decay, alpha_f, started, s, acc):
    """Eq. 16-23 for one simulation: s (sliding surface) and acc = c2 sw(s) + c3 s + lam z1_dot
    - alpha_2f_dot; then the filter alpha_2f advanced one control period (alpha held), taken as
    alpha at the first call (started False)."""
    for j in range(q.shape[0]):
        z1 = q[j] - ref.q[j]
        alpha = ref.dq[j] - settings.c1[j] * z1
        if not started:
            alpha_f[j] = alpha
        alpha_dot = (alpha - alpha_f[j]) / settings.filter_tau
        s[j] = settings.lam[j] * z1 + (dq[j] - alpha_f[j])
        sw = switch(s[j], settings.switching, settings.boundary_layer)
        lam_dz1 = settings.lam[j] * (dq[j] - ref.dq[j])
        acc[j] = settings.c2[j] * sw + settings.c3[j] * s[j] + lam_dz1 - alpha_dot
        alpha_f[j] += decay * (alpha - alpha_f[j])


@jit
def dsc_step(settings, state, ref, q, dq, model, out):
    """Eq. 28: out = -M (c2 sw(s) + c3 s + lam z1_dot - alpha_2f_dot) - K, nominal M and K."""
    surface(q, dq, ref, settings, settings.decay, state.alpha_f, state.started != 0.0, state.s, state.acc)
    state.started = 1.0
    mass_times(q, state.acc, model, out)
    for j in range(q.shape[0]):
        out[j] = -out[j]
    project_feedback(out, q, ref, settings.squeeze_projection, model)
    subtract_k(out, q, dq, ref, model, state.k)
    return 0


class DscController(Law):
    """Eq. 28: u = -M (c2 sw(s) + c3 s + lam z1_dot - alpha_2f_dot) - K, nominal M and K.

    K = tau_F(F_ref) - c - B dq: the model's part of K (the disturbance T_d is unknown).
    The filter tau alpha_2f_dot + alpha_2f = alpha starts at alpha_2f = alpha (first call) and
    is advanced over each control period by the exact update for alpha held constant.
    extras: {"s": (n, 4)}.
    """

    name = "dsc"
    Settings = DscSettings
    state = STATE
    log = LOG
    also_reads = ("grasp_margin",)
    reads_params = False
    step = dsc_step

    def on_reset(self) -> None:
        self.settings.validate_timing(self.control_period)

    def settings_layout(self, config):
        return SETTINGS

    def settings_vector(self, config):
        return dsc_settings_vector(self, config, SETTINGS)

    def initial_state(self, state) -> None:
        self.alpha_f = self.law.view("alpha_f")
