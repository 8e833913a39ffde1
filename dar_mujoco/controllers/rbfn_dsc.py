"""RBFN-DSC, eq. 33-35: the DSC front end with a radial basis function network in place of K.

The network sees r = (q, dq) (8 inputs) and has 4 outputs. Its normalised Gaussian layer is eq.
33 with the numerator's minus sign restored (ERRATA); the weights adapt by eq. 34, Euler-
integrated over each control period. Three readings of eq. 34/35 (docs/errata.md, "Eq.
34/35"): "printed" (both as printed: the network estimates K, u = ... - W^T h, no stability
argument), "minv" (reading A: the same u, the update driven by M^-1 s) and "delta" (reading
B: it estimates M^-1 K, u = -M (... + W^T h ...), eq. 34 unchanged).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from ..core.laws import rbf_layer
from ..core.layouts import LawId
from .base import DSC_FRONT_END, ControllerBase
from .registry import ControllerError

# Samples of the reference whose bounding box the "random" centres are drawn in.
RANDOM_CENTER_SAMPLES = 2001


def rbf_activations(
    x: np.ndarray, centers: np.ndarray, width: float, *, normalized: bool = True
) -> np.ndarray:
    """Normalised Gaussian activations h_i = exp(-D_i/b^2) / sum_j exp(-D_j/b^2), (..., N).

    x: (..., 8) network input (q, dq); centers: (N, 8); width b > 0, the same for every neuron.
    D_i = |x - rho_i|^2. Computed as a softmax with the largest logit subtracted, so h sums to
    1 however far x is from every centre (the nearest one wins); a row whose distances all
    overflow to inf gets the uniform h. A NaN input gives NaN, never a warning. With
    normalized=False (rbf_normalized = false), the plain Gaussians exp(-D_i/b^2).
    (dar_mujoco.core.laws.rbf_layer, the layer the law itself uses.)
    """
    x = np.asarray(x, dtype=float)
    flat = np.ascontiguousarray(x.reshape(-1, x.shape[-1]))
    centers = np.ascontiguousarray(centers, dtype=float)
    h = np.empty((flat.shape[0], centers.shape[0]))
    rbf_layer(flat, centers, float(width), h, bool(normalized))
    return h.reshape(x.shape[:-1] + (centers.shape[0],))


class RbfnDscController(ControllerBase):
    """Eq. 35 with eq. 34's adaptation; the nominal M, no model of K (unless asked for).

    variants "printed", "minv": u = -M (c2 sw(s) + c3 s + lam z1_dot - alpha_2f_dot) - W^T h
    variant "delta": u = -M (c2 sw(s) + c3 s + lam z1_dot + W^T h - alpha_2f_dot)
    rbfn_grasp_feedforward adds -tau_F(F_ref). W (n, N, 4) starts at 0 and follows
    W_dot = Gamma (h s^T - varsigma |s| W) (printed, delta) or Gamma (h s^T M^-1 - varsigma |s| W)
    (minv), Gamma = rbf_gamma I.
    extras: {"s": (n, 4), "w_norm": (n,) Frobenius norm of W, "network_output": W^T h (n, 4)},
    all at the instant of the command (W before that period's update).
    """

    name: ClassVar[str] = "rbfn-dsc"
    reads: ClassVar[tuple[str, ...]] = (
        *DSC_FRONT_END, "squeeze_projection", "rbf_neurons", "rbf_centers", "rbf_width", "rbf_normalized",
        "rbf_sigma", "rbf_gamma", "rbfn_variant", "rbfn_grasp_feedforward",
        "grasp_margin",  # with rbfn_grasp_feedforward
    )  # fmt: skip

    def _on_reset(self) -> None:
        self.settings.validate_timing(self.control_period)
        law = self._bind(LawId.RBFN_DSC, self._place_centers())
        self.centers, self.weights, self.alpha_f = law.centers, law.weights, law.alpha_f
        self._extras = {"s": law.s, "w_norm": law.w_norm, "network_output": law.output}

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
