"""The sliding surface's Lyapunov function along a run, measured step by step.

With the surface weighted by the mass matrix, V = V1 + 1/2 s^T M s + 1/2 tr(W~^T Gamma^-1 W~)
(W~ = W* - W, W* the ideal weights of K = W*^T h + eps), the printed pair eq. 34/35 gives

    d/dt (1/2 s^T M s) = -s^T M (C2 sw(s) + C3 s) + 1/2 s^T Mdot s + s^T (K - W^T h),

since M s_dot = -M (C2 sw(s) + C3 s) + K - W^T h under eq. 35 (the lambda z1_dot and
alpha_2f_dot of the surface cancel against the law's), and the printed update W_dot =
Gamma (h s^T - varsigma |s| W) contributes -s^T W~^T h + varsigma |s| tr(W~^T W): the cross term
s^T W~^T h cancels exactly. What is left besides the network's own error s^T eps and the
leakage is `surface_rate`: it is <= 0 wherever the `dominance` margin lambda_min(sym(M C3) -
Mdot / 2) is positive and s^T M C2 sw(s) >= 0. For DSC (K modelled, no network) the same
rate is d/dt (1/2 s^T M s) itself, up to the nominal model's error.

M is the controller's nominal mass matrix at the logged (true) state; C2, C3 the scenario's
per-joint gains; s the law's logged surface (a run of dsc or rbfn-dsc logged at every step).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..controllers.base import switching
from ..robot import analytic
from .results import RunResult


def dominance(theta: np.ndarray, dtheta: np.ndarray, params, c3: np.ndarray) -> np.ndarray:
    """lambda_min(sym(M C3) - Mdot / 2) at joint angles theta and rates dtheta (..., 4), (...,)
    in kg m^2/s: positive where -s^T M C3 s + s^T Mdot s / 2 < 0 for every s != 0."""
    m = analytic.mass_matrix(theta, params)
    mc3 = m * np.asarray(c3, dtype=float)[None, :]
    p = 0.5 * (mc3 + np.swapaxes(mc3, -1, -2)) - 0.5 * analytic.mass_matrix_rate(theta, dtheta, params)
    return np.linalg.eigvalsh(p)[..., 0]


def surface_rates(result: RunResult) -> dict[str, Any]:
    """Per logged row of a dsc or rbfn-dsc run: `energy` 1/2 s^T M s (J), `rate` (W, the
    module docstring's -s^T M (C2 sw(s) + C3 s) + 1/2 s^T Mdot s), `switching` s^T M C2 sw(s)
    (W), `dominance` (kg m^2/s), each (rows,)."""
    log, scenario = result.log, result.scenario
    if "s" not in log:
        raise ValueError(f"{result.controller}: the run logs no sliding surface s (dsc and rbfn-dsc do)")
    ctl, params = scenario.controller, scenario.nominal
    q, dq, s = (np.asarray(log[k], dtype=float) for k in ("q", "dq", "s"))
    c2, c3 = np.asarray(ctl.c2, dtype=float), np.asarray(ctl.c3, dtype=float)
    m, mdot = analytic.mass_matrix(q, params), analytic.mass_matrix_rate(q, dq, params)
    ms = np.einsum("nij,nj->ni", m, s)
    sw = switching(s, ctl.switching, ctl.boundary_layer)
    push = np.einsum("ni,ni->n", ms, c2 * sw)
    rate = -push - np.einsum("ni,ni->n", ms, c3 * s) + 0.5 * np.einsum("ni,nij,nj->n", s, mdot, s)
    return {
        "energy": 0.5 * np.einsum("ni,ni->n", s, ms),
        "rate": rate,
        "switching": push,
        "dominance": dominance(q, dq, params, c3),
    }
