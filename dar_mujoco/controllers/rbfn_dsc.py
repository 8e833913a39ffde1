"""RBFN-DSC, eq. 33-35: the DSC front end with a radial basis function network in place of K.

The network sees r = (q, dq) (8 inputs) and has 4 outputs. Its normalised Gaussian layer is eq.
33 with the numerator's minus sign restored (ERRATA); the weights adapt by eq. 34, Euler-
integrated over each control period. Three readings of eq. 34/35 (docs/errata.md, "Eq.
34/35"): "printed" (both as printed: the network estimates K, u = ... - W^T h, no stability
argument), "minv" (reading A: the same u, the update driven by M^-1 s) and "delta" (reading
B: it estimates M^-1 K, u = -M (... + W^T h ...), eq. 34 unchanged).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..controller_settings import RBF_CENTERS, RBFN_VARIANTS, RbfnVariant
from ..core.arm import jit
from ..core.laws import mass_solve, mass_times, project_feedback, rbf_layer, rbf_row, reference_grasp_torque
from ..core.layouts import J
from .dsc import DscSettings, dsc_settings_vector, surface
from .law import Law, choice, settings_layout, state_layout
from .registry import ControllerError

# Samples of the reference whose bounding box the "random" centres are drawn in.
RANDOM_CENTER_SAMPLES = 2001
INPUTS = 2 * J  # the network's input (q, dq)


@dataclass(frozen=True)
class RbfnSettings(DscSettings):
    rbf_neurons: int
    rbf_centers: str = choice(RBF_CENTERS)
    rbf_width: float  # b_i of eq. 33
    rbf_normalized: bool
    rbf_sigma: float  # varsigma of eq. 34
    rbf_gamma: float  # Gamma = gamma I of eq. 34
    rbfn_variant: str = choice(RBFN_VARIANTS)
    rbfn_grasp_feedforward: bool


def rbfn_settings_layout(neurons: int):
    """The settings record: RbfnSettings, the filter's decay, the control period T (s), then
    the centres (N, INPUTS), as many as rbf_neurons."""
    return settings_layout(RbfnSettings, decay=(), period=(), centers=(neurons, INPUTS))


# the state: the logged s, |W| and W^T h (both before the period's update), the front end's
# filter, work (the surface's acceleration term, a joint vector, the network's input), then
# the weights W (N, 4) and activations h (N,) of the last call
LOG = {"s": "rad/s", "w_norm": "1", "network_output": "N m (rbfn_variant delta: rad/s^2)"}
FIXED = {"s": (J,), "w_norm": (), "network_output": (J,), "alpha_f": (J,), "started": ()}
FIXED |= {"acc": (J,), "extra": (J,), "x": (INPUTS,)}
DELTA, MINV = int(RbfnVariant.DELTA), int(RbfnVariant.MINV)


@jit
def rbfn_dsc_step(settings, state, ref, q, dq, model, out):
    """Eq. 35 with eq. 34's adaptation (Euler over one period).

    variant PRINTED: u = -M acc - W^T h, W_dot = Gamma (h s^T - varsigma |s| W) (eq. 34);
    MINV: the same u, W_dot = Gamma (h (M^-1 s)^T - varsigma |s| W) (reading A; M symmetric);
    DELTA: u = -M (acc + W^T h), eq. 34. M: the nominal mass matrix at the measured q.
    Feed-forward flag: u -= tau_F(F_ref).
    """
    n, w, h = q.shape[0], state.weights, state.h
    s, output, acc, extra, x = state.s, state.network_output, state.acc, state.extra, state.x
    neurons = h.shape[0]
    rate, sigma = settings.period * settings.rbf_gamma, settings.rbf_sigma
    surface(q, dq, ref, settings, settings.decay, state.alpha_f, state.started != 0.0, s, acc)
    state.started = 1.0
    x[:n], x[n:] = q, dq
    rbf_row(x, settings.centers, settings.rbf_width, h, settings.rbf_normalized != 0.0)
    norm = 0.0
    for j in range(n):
        total = 0.0
        for c in range(neurons):
            total += w[c, j] * h[c]
            norm += w[c, j] * w[c, j]
        output[j] = total
    state.w_norm = math.sqrt(norm)
    mass_times(q, acc, model, out)
    for j in range(n):
        out[j] = -out[j]
    project_feedback(out, q, ref, settings.squeeze_projection, model)
    if settings.rbfn_variant == DELTA:
        mass_times(q, output, model, extra)
    else:
        extra[:] = output
    for j in range(n):
        out[j] -= extra[j]
    if settings.rbfn_grasp_feedforward != 0.0:
        reference_grasp_torque(q, ref, model, extra)
        for j in range(n):
            out[j] -= extra[j]
    s_sq = s[0] ** 2
    for j in range(1, n):
        s_sq += s[j] ** 2
    s_norm = math.sqrt(s_sq)
    if settings.rbfn_variant == MINV:
        mass_solve(q, s, model, extra)  # M^-1 s: the update's s^T M^-1, transposed
    else:
        extra[:] = s
    for c in range(neurons):
        for j in range(n):
            w[c, j] += rate * (h[c] * extra[j] - sigma * s_norm * w[c, j])
    return 0


def rbf_activations(
    x: np.ndarray, centers: np.ndarray, width: float, *, normalized: bool = True
) -> np.ndarray:
    """Normalised Gaussian activations h_i = exp(-D_i/b^2) / sum_j exp(-D_j/b^2), (..., N).

    x: (..., 8) network input (q, dq); centers: (N, 8); width b > 0, the same for every neuron.
    D_i = |x - rho_i|^2. Computed as a softmax with the largest logit subtracted, so h sums to
    1 however far x is from every centre (the nearest one wins); a row whose distances all
    overflow to inf gets the uniform h. A NaN input gives NaN, never a warning. With
    normalized=False (rbf_normalized = false), the plain Gaussians exp(-D_i/b^2).
    (dar_mujoco.core.laws.rbf_row, the layer the law itself uses.)
    """
    x = np.asarray(x, dtype=float)
    flat = np.ascontiguousarray(x.reshape(-1, x.shape[-1]))
    centers = np.ascontiguousarray(centers, dtype=float)
    h = np.empty((flat.shape[0], centers.shape[0]))
    rbf_layer(flat, centers, float(width), h, bool(normalized))
    return h.reshape(x.shape[:-1] + (centers.shape[0],))


class RbfnDscController(Law):
    """Eq. 35 with eq. 34's adaptation; the nominal M, no model of K (unless asked for).

    variants "printed", "minv": u = -M (c2 sw(s) + c3 s + lam z1_dot - alpha_2f_dot) - W^T h
    variant "delta": u = -M (c2 sw(s) + c3 s + lam z1_dot + W^T h - alpha_2f_dot)
    rbfn_grasp_feedforward adds -tau_F(F_ref). W (n, N, 4) starts at 0 and follows
    W_dot = Gamma (h s^T - varsigma |s| W) (printed, delta) or Gamma (h s^T M^-1 - varsigma |s| W)
    (minv), Gamma = rbf_gamma I.
    extras: {"s": (n, 4), "w_norm": (n,) Frobenius norm of W, "network_output": W^T h (n, 4)},
    all at the instant of the command (W before that period's update).
    """

    name = "rbfn-dsc"
    Settings = RbfnSettings
    state = FIXED
    log = LOG
    finals = {"w_norm_final": "w_norm"}
    also_reads = ("grasp_margin",)  # with rbfn_grasp_feedforward
    reads_params = False
    step = rbfn_dsc_step

    def on_reset(self) -> None:
        self.settings.validate_timing(self.control_period)

    def settings_layout(self, config):
        return rbfn_settings_layout(config.rbf_neurons)

    def settings_vector(self, config):
        centers = self._place_centers(config)
        return dsc_settings_vector(
            self, config, self.settings_layout(config), period=self.control_period, centers=centers
        )

    def state_layout(self, config):
        neurons = config.rbf_neurons
        return state_layout({**FIXED, "weights": (neurons, J), "h": (neurons,)}, LOG)

    def initial_state(self, state) -> None:
        law = self.law
        self.centers = law.settings_layout.view(law.settings, "centers")  # the step's own, a view
        self.weights, self.alpha_f = law.view("weights"), law.view("alpha_f")

    def _place_centers(self, config) -> np.ndarray:
        """rho (N, 8): (q_ref, dq_ref) at N evenly spaced times, or uniform in their bounding box.

        The states stay near the reference, so centres along it cover what a grid in 8-D cannot.
        """
        count = config.rbf_neurons
        if config.rbf_centers == "reference":
            return self._reference_states(np.linspace(0.0, self.duration, count))
        samples = self._reference_states(np.linspace(0.0, self.duration, RANDOM_CENTER_SAMPLES))
        return self.rng.uniform(samples.min(axis=0), samples.max(axis=0), size=(count, 2 * self.joints))

    def _reference_states(self, times: np.ndarray) -> np.ndarray:
        ref = self.reference(times)
        q, dq = np.asarray(ref.q, dtype=float), np.asarray(ref.dq, dtype=float)
        if q.shape != (times.size, self.joints) or dq.shape != (times.size, self.joints):
            raise ControllerError(
                f"{self.name}: reference(t) for {times.size} times must give q, dq of shape "
                f"({times.size}, {self.joints}), got {q.shape} and {dq.shape}"
            )
        return np.concatenate([q, dq], axis=-1)
