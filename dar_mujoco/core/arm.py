"""The arm formulas of dar_mujoco.formulas compiled by numba, on one simulation at a time.

The kernels' view of a robot is the GEO vector (dar_mujoco.core.layouts): `geometry` makes it
from a RobotParams. `jit` and `inline` are the two ways the core compiles (cached; the small
helpers inlined: no call, no reference counting).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import formulas
from ..params import RobotParams
from .layouts import GEO

jit = njit(cache=True)
inline = njit(cache=True, inline="always")
mass_entries = inline(formulas.arm_mass_entries)
coriolis_entries = inline(formulas.arm_coriolis_entries)
tip = inline(formulas.arm_tip)
jacobian_entries = inline(formulas.arm_jacobian_entries)
tip_bias = jit(formulas.arm_tip_bias)
G = GEO.at


def geometry(params: RobotParams) -> np.ndarray:
    """The GEO vector (GEO.size,) of a RobotParams."""
    return GEO.fill(
        GEO.zeros(),
        coef=params.dynamic_coefficients,
        damping=params.damping,
        length=params.link_length,
        base=params.base_positions.ravel(),
        half=params.payload_length / 2,
    )


@inline
def _arm_block(q, geo, arm):
    """One arm's joint indices a, b and its inertia block (m11, m12, m22) at q."""
    a, b = 2 * arm, 2 * arm + 1
    c = 3 * arm + G.coef
    m11, m12, m22 = mass_entries(math.cos(q[b]), geo[c], geo[c + 1], geo[c + 2])
    return a, b, m11, m12, m22


@jit
def mass_times(q, acc, geo, out):
    """out = M(q) acc for one simulation, geometry geo."""
    for arm in range(2):
        a, b, m11, m12, m22 = _arm_block(q, geo, arm)
        out[a] = m11 * acc[a] + m12 * acc[b]
        out[b] = m12 * acc[a] + m22 * acc[b]


@jit
def mass_solve(q, rhs, geo, out):
    """out = M(q)^-1 rhs for one simulation, geometry geo (each arm's 2x2 block solved)."""
    for arm in range(2):
        a, b, m11, m12, m22 = _arm_block(q, geo, arm)
        det = m11 * m22 - m12 * m12
        out[a] = (m22 * rhs[a] - m12 * rhs[b]) / det
        out[b] = (m11 * rhs[b] - m12 * rhs[a]) / det


@jit
def jacobian_rows(q, geo, jac):
    """jac (4, 4) = d(x1, y1, x2, y2)/dq for one simulation."""
    jac[:] = 0.0
    for arm in range(2):
        a, b = 2 * arm, 2 * arm + 1
        jx1, jx2, jy1, jy2 = jacobian_entries(geo[G.length + a], geo[G.length + b], q[a], q[a] + q[b])
        jac[a, a], jac[a, b], jac[b, a], jac[b, b] = jx1, jx2, jy1, jy2


@jit
def tips(q, geo, out):
    """out (4,) = x1, y1, x2, y2 for one simulation."""
    for arm in range(2):
        a, b = 2 * arm, 2 * arm + 1
        x, y = tip(geo[G.base + a], geo[G.base + b], geo[G.length + a], geo[G.length + b], q[a], q[a] + q[b])
        out[a], out[b] = x, y


@jit
def cholesky_solve(a, b, x):
    """x = a^-1 b for a symmetric positive definite a (n, n), whose lower triangle is
    overwritten by its Cholesky factor (NaN where a is not positive definite)."""
    n = a.shape[0]
    for j in range(n):
        d = a[j, j]
        for k in range(j):
            d -= a[j, k] * a[j, k]
        d = math.sqrt(d) if d > 0.0 else math.nan
        a[j, j] = d
        for i in range(j + 1, n):
            v = a[i, j]
            for k in range(j):
                v -= a[i, k] * a[j, k]
            a[i, j] = v / d
    for i in range(n):
        v = b[i]
        for k in range(i):
            v -= a[i, k] * x[k]
        x[i] = v / a[i, i]
    for i in range(n - 1, -1, -1):
        v = x[i]
        for k in range(i + 1, n):
            v -= a[k, i] * x[k]
        x[i] = v / a[i, i]
