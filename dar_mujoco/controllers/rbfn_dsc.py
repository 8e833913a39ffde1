"""RBFN-DSC, eq. 33-35: the DSC front end with a radial basis function network in place of K.

The network sees r = (q, dq) (8 inputs) and has 4 outputs. Its normalised Gaussian layer is eq.
33 with the numerator's minus sign restored (ERRATA); the weights adapt by eq. 34, Euler-
integrated over each control period. Two readings of eq. 35 (ERRATA, "Control law"):
"paper" (the network estimates K: u = ... - W^T h) and "delta" (it estimates M^-1 K:
u = -M (... + W^T h ...)); eq. 34 is the same for both.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np

from .base import ControllerBase, mass_times
from .dsc import DscFrontEnd
from .registry import ControllerError

if TYPE_CHECKING:
    from ..reference import RefSample

# Samples of the reference whose bounding box the "random" centres are drawn in.
RANDOM_CENTER_SAMPLES = 2001


def rbf_activations(x: np.ndarray, centers: np.ndarray, width: float) -> np.ndarray:
    """Normalised Gaussian activations h_i = exp(-D_i/b^2) / sum_j exp(-D_j/b^2), (..., N).

    x: (..., 8) network input (q, dq); centers: (N, 8); width b > 0, the same for every neuron.
    D_i = |x - rho_i|^2. Computed as a softmax with the largest logit subtracted, so h sums to
    1 however far x is from every centre (the nearest one wins); a row whose distances all
    overflow to inf gets the uniform h. A NaN input gives NaN, never a warning.
    """
    x = np.asarray(x, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):
        diff = x[..., None, :] - centers
        logits = -np.sum(diff * diff, axis=-1) / width**2
        top = np.max(logits, axis=-1, keepdims=True)
        shifted = np.where(np.isneginf(top), 0.0, logits - top)
        weights = np.exp(shifted)
        return weights / np.sum(weights, axis=-1, keepdims=True)


class RbfnDscController(ControllerBase):
    """Eq. 35 with eq. 34's adaptation; the nominal M, no model of K (unless asked for).

    variant "paper": u = -M (c2 sw(s) + c3 s + lam z1_dot - alpha_2f_dot) - W^T h
    variant "delta": u = -M (c2 sw(s) + c3 s + lam z1_dot + W^T h - alpha_2f_dot)
    rbfn_grasp_feedforward adds -tau_F(F_ref). W (n, N, 4) starts at 0 and follows
    W_dot = Gamma (h s^T - varsigma |s| W), Gamma = rbf_gamma I.
    extras: {"s": (n, 4), "w_norm": (n,) Frobenius norm of W, "network_output": W^T h (n, 4)},
    all at the instant of the command (W before that period's update).
    """

    name: ClassVar[str] = "rbfn-dsc"

    def _on_reset(self) -> None:
        self.settings.validate_timing(self.control_period)
        self._front = DscFrontEnd(self.settings, control_period=self.control_period)
        self.centers = self._place_centers()
        self.weights = np.zeros((self.n, self.settings.rbf_neurons, 4))

    def _place_centers(self) -> np.ndarray:
        """rho (N, 8): (q_ref, dq_ref) at N evenly spaced times, or uniform in their bounding box.

        The states stay near the reference, so centres along it cover what a grid in 8-D cannot.
        """
        count = self.settings.rbf_neurons
        if self.settings.rbf_centers == "reference":
            return self._reference_states(np.linspace(0.0, self.duration, count))
        samples = self._reference_states(np.linspace(0.0, self.duration, RANDOM_CENTER_SAMPLES))
        return self.rng.uniform(samples.min(axis=0), samples.max(axis=0), size=(count, 8))

    def _reference_states(self, times: np.ndarray) -> np.ndarray:
        ref = self.reference(times)
        q, dq = np.asarray(ref.q, dtype=float), np.asarray(ref.dq, dtype=float)
        if q.shape != (times.size, 4) or dq.shape != (times.size, 4):
            raise ControllerError(
                f"{self.name}: reference(t) for {times.size} times must give q, dq of shape "
                f"({times.size}, 4), got {q.shape} and {dq.shape}"
            )
        return np.concatenate([q, dq], axis=-1)

    def compute(self, t: float, q: np.ndarray, dq: np.ndarray, ref: RefSample) -> np.ndarray:
        """The command u (n, 4), N m; then W moves one control period on."""
        q, dq = self._state(q, dq)
        cfg = self.settings
        surf = self._front.surface(q, dq, ref)
        h = rbf_activations(np.concatenate([q, dq], axis=-1), self.centers, cfg.rbf_width)
        w = self.weights
        output = np.einsum("nij,ni->nj", w, h)
        feedback = -mass_times(q, self._front.sliding_acceleration(surf), self.nominal)
        u = self.project_feedback(feedback, q, ref)
        if cfg.rbfn_variant == "paper":
            u = u - output
        else:
            u = u - mass_times(q, output, self.nominal)
        if cfg.rbfn_grasp_feedforward:
            u = u - self.grasp_torque(q, ref)

        s_norm = np.sqrt(np.sum(surf.s * surf.s, axis=-1))
        w_dot = cfg.rbf_gamma * (
            h[:, :, None] * surf.s[:, None, :] - cfg.rbf_sigma * s_norm[:, None, None] * w
        )
        self.weights = w + self.control_period * w_dot
        self._front.advance()
        self._extras = {"s": surf.s, "w_norm": np.sqrt(np.sum(w * w, axis=(1, 2))), "network_output": output}
        return u
