"""The built-in control laws, compiled (numba): the one implementation of each.

The controller classes (dar_mujoco.controllers) build a `CompiledLaw` (dar_mujoco.core.compiled)
whose arrays these kernels read and write; its numpy API (any n), the single run and the batch
all call the same kernel. The arm formulas come from dar_mujoco.core.arm; nothing here imports
mujoco. Layouts (GEO, REF, GAINS, IO) are those of dar_mujoco.core.layouts.

Every law has the signature
law(gains, geo, <its state>, q, dq, rows, j, u, io, ctrl, work, jac) -> int: it reads reference
row j of rows (k, REF.size), writes the command into u (n, 4), passes it through the actuator
into ctrl (n, 4), the plant's actuator input, and returns Stop.OK, or, when a simulation failed
in this call, Stop.BAD_STATE (its q or dq not finite: nothing computed for it) or
Stop.BAD_COMMAND (its command or the law's state for it is not finite); io's status column says
which. The others go on, so that one bad simulation of a batch does not stop the rest. work
(WORK.size,) and jac (4, 4) are the caller's work arrays (layouts.WORK), so that a law allocates
nothing at its step. `law_step` calls any of them by its LawId with every state array, those a
law lacks as placeholders; it is inlined into its compiled callers, so that the compiled segment
calls the law itself (called from Python, it is compiled on its own).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from ..controller_settings import RbfnVariant, Switching
from .arm import coriolis_entries, inline, jacobian_rows, jit, mass_solve, mass_times, tips
from .layouts import GAINS, GEO, IO, REF, WORK, LawId
from .loop import BAD_COMMAND, all_finite, all_finite_rows, failed, finish, skip

R, K, G, W = REF.at, GAINS.at, GEO.at, WORK.at
I_STATUS = IO.at.status
SIGN, SAT = int(Switching.SIGN), int(Switching.SAT)
DELTA, MINV = int(RbfnVariant.DELTA), int(RbfnVariant.MINV)
PD, COMPUTED_TORQUE, DSC = int(LawId.PD), int(LawId.COMPUTED_TORQUE), int(LawId.DSC)


def gains(settings, control_period: float) -> np.ndarray:
    """The GAINS vector of a ControllerSettings at a control period (s)."""
    return GAINS.fill(
        GAINS.zeros(),
        lam=settings.lam, c1=settings.c1, c2=settings.c2, c3=settings.c3, kp=settings.kp, kd=settings.kd,
        tau=settings.filter_tau,
        decay=-math.expm1(-control_period / settings.filter_tau),  # 1 - exp(-T/tau)
        switch=int(Switching[settings.switching.upper()]),
        phi=settings.boundary_layer,
        project=float(settings.squeeze_projection),
        variant=int(RbfnVariant[settings.rbfn_variant.upper()]),
        feedforward=float(settings.rbfn_grasp_feedforward),
        gamma=settings.rbf_gamma, sigma=settings.rbf_sigma, width=settings.rbf_width,
        normalized=float(settings.rbf_normalized),
        period=control_period,
    )  # fmt: skip


def reference_rows(ref, grasp_force: np.ndarray) -> np.ndarray:
    """Reference rows (..., REF.size) from a RefSample and its grasp forces F_ref (..., 4) N."""
    q = np.asarray(ref.q, dtype=float)
    return REF.fill(
        np.empty(q.shape[:-1] + (REF.size,)),
        q=q, dq=ref.dq, ddq=ref.ddq, force=grasp_force,
        yaw=np.asarray(ref.payload, dtype=float)[..., 2], grasped=np.asarray(ref.grasped, dtype=float),
    )  # fmt: skip


# -- pieces of the laws, one simulation at a time ---------------------------------------------


@inline
def _switch(s, kind, phi):
    if kind == SIGN:
        return float(np.sign(s))
    if kind == SAT:
        return min(max(s / phi, -1.0), 1.0)
    return math.tanh(s / phi)


@jit
def grasp_torque(q, f1, fs1, f2, fs2, yaw, geo, jac, out):
    """out = tau_F = J^T f_tips of grasp forces [F1, Fs1y, F2, Fs2y] (N) on a payload at yaw
    (rad): tip 1 feels F1 along the payload axis and -Fs1y along its normal, tip 2 the mirror."""
    if f1 == 0.0 and fs1 == 0.0 and f2 == 0.0 and fs2 == 0.0:  # before the grasp: J^T 0, without J
        out[:] = 0.0
        return
    c, s = math.cos(yaw), math.sin(yaw)
    tip = (f1 * c + fs1 * s, f1 * s - fs1 * c, -f2 * c + fs2 * s, -f2 * s - fs2 * c)
    jacobian_rows(q, geo, jac)
    for j in range(4):
        out[j] = jac[0, j] * tip[0] + jac[1, j] * tip[1] + jac[2, j] * tip[2] + jac[3, j] * tip[3]


@inline
def _reference_grasp_torque(q, ref, geo, jac, out):
    """tau_F of the reference row's grasp forces (zero before the grasp)."""
    f = R.force
    grasp_torque(q, ref[f], ref[f + 1], ref[f + 2], ref[f + 3], ref[R.yaw], geo, jac, out)


@jit
def _model_k(q, dq, ref, geo, jac, work, out):
    """out = K = tau_F(F_ref) - c(q, dq) - B dq on the nominal model (eq. 15 without T_d)."""
    tau = work[W.tau : W.tau + 4]
    _reference_grasp_torque(q, ref, geo, jac, tau)
    for arm in range(2):
        a, b = 2 * arm, 2 * arm + 1
        ca, cb = coriolis_entries(math.sin(q[b]), geo[G.coef + 3 * arm + 2], dq[a], dq[b])
        out[a] = tau[a] - ca - geo[G.damping + a] * dq[a]
        out[b] = tau[b] - cb - geo[G.damping + b] * dq[b]


@jit
def _squeeze_direction(q, geo, jac, tip, out):
    """out = g = d|p1 - p2|/dq (zero where the tips coincide)."""
    tips(q, geo, tip)
    jacobian_rows(q, geo, jac)
    dx, dy = tip[0] - tip[2], tip[1] - tip[3]
    dist = math.sqrt(dx * dx + dy * dy)
    for j in range(4):
        out[j] = 0.0 if dist == 0.0 else (dx * (jac[0, j] - jac[2, j]) + dy * (jac[1, j] - jac[3, j])) / dist


@jit
def _project_out(u, g):
    """u <- u - (u.g)/(g.g) g, left alone where g = 0."""
    gg = g[0] * g[0] + g[1] * g[1] + g[2] * g[2] + g[3] * g[3]
    if gg > 0.0:
        coef = (u[0] * g[0] + u[1] * g[1] + u[2] * g[2] + u[3] * g[3]) / gg
        for j in range(4):
            u[j] -= coef * g[j]


@inline
def _project_feedback(u, q, ref, gains, geo, jac, work):
    """The feedback without its squeeze component, when squeeze_projection is on and grasped
    (inlined: the test costs no call when it is off)."""
    if gains[K.project] != 0.0 and ref[R.grasped] != 0.0:
        g = work[W.g : W.g + 4]
        _squeeze_direction(q, geo, jac, work[W.tip : W.tip + 4], g)
        _project_out(u, g)


@jit
def _surface(q, dq, ref, gains, alpha_f, started, s, acc):
    """Eq. 16-23 for one simulation: s (sliding surface) and acc = c2 sw(s) + c3 s + lam z1_dot
    - alpha_2f_dot; then advance the filter alpha_2f one control period (alpha held)."""
    for j in range(4):
        z1 = q[j] - ref[R.q + j]
        alpha = ref[R.dq + j] - gains[K.c1 + j] * z1
        if not started:
            alpha_f[j] = alpha
        alpha_dot = (alpha - alpha_f[j]) / gains[K.tau]
        s[j] = gains[K.lam + j] * z1 + (dq[j] - alpha_f[j])
        sw = _switch(s[j], gains[K.switch], gains[K.phi])
        lam_dz1 = gains[K.lam + j] * (dq[j] - ref[R.dq + j])
        acc[j] = gains[K.c2 + j] * sw + gains[K.c3 + j] * s[j] + lam_dz1 - alpha_dot
        alpha_f[j] += gains[K.decay] * (alpha - alpha_f[j])


# -- the laws, n simulations ------------------------------------------------------------------


@jit
def pd_law(gains, geo, q, dq, rows, j_ref, u, io, ctrl, work, jac):
    """u = -kp (q - q_ref) - kd (dq - dq_ref), squeeze-projected when asked; (n, 4) N m."""
    before = failed(io)
    ref = rows[j_ref]
    for i in range(q.shape[0]):
        if skip(i, q, dq, u, io):
            continue
        for j in range(4):
            u[i, j] = -gains[K.kp + j] * (q[i, j] - ref[R.q + j]) - gains[K.kd + j] * (
                dq[i, j] - ref[R.dq + j]
            )
        _project_feedback(u[i], q[i], ref, gains, geo, jac, work)
    return finish(u, io, ctrl, before)


@jit
def computed_torque_law(gains, geo, q, dq, rows, j_ref, u, io, ctrl, work, jac):
    """u = M (ddq_ref - kp e - kd e_dot) - K, nominal model; (n, 4) N m."""
    before = failed(io)
    ref = rows[j_ref]
    acc, k = work[W.acc : W.acc + 4], work[W.k : W.k + 4]
    for i in range(q.shape[0]):
        if skip(i, q, dq, u, io):
            continue
        for j in range(4):
            e, de = q[i, j] - ref[R.q + j], dq[i, j] - ref[R.dq + j]
            acc[j] = ref[R.ddq + j] - gains[K.kp + j] * e - gains[K.kd + j] * de
        mass_times(q[i], acc, geo, u[i])
        _project_feedback(u[i], q[i], ref, gains, geo, jac, work)
        _model_k(q[i], dq[i], ref, geo, jac, work, k)
        for j in range(4):
            u[i, j] -= k[j]
    return finish(u, io, ctrl, before)


@jit
def dsc_law(gains, geo, alpha_f, started, s, q, dq, rows, j_ref, u, io, ctrl, work, jac):
    """Eq. 28: u = -M (c2 sw(s) + c3 s + lam z1_dot - alpha_2f_dot) - K, nominal M and K.

    alpha_f (n, 4) is the filter state, taken as alpha at each simulation's first call
    (started[i] == 0, set to 1 after it) and advanced one period; s (n, 4) receives the
    sliding surface.
    """
    before = failed(io)
    ref = rows[j_ref]
    acc, k = work[W.acc : W.acc + 4], work[W.k : W.k + 4]
    for i in range(q.shape[0]):
        if skip(i, q, dq, u, io):
            continue
        _surface(q[i], dq[i], ref, gains, alpha_f[i], started[i] != 0.0, s[i], acc)
        started[i] = 1.0
        mass_times(q[i], acc, geo, u[i])
        for j in range(4):
            u[i, j] = -u[i, j]
        _project_feedback(u[i], q[i], ref, gains, geo, jac, work)
        _model_k(q[i], dq[i], ref, geo, jac, work, k)
        for j in range(4):
            u[i, j] -= k[j]
        if not (all_finite(s[i]) and all_finite(alpha_f[i])):
            io[i, I_STATUS] = BAD_COMMAND
    return finish(u, io, ctrl, before)


@jit
def _rbf_row(x, centers, width, h, normalized):
    """h = Gaussian activations exp(-|x - rho_c|^2 / b^2) of one input x (8,): normalised (eq.
    33, computed as a stable softmax) or plain."""
    top = -math.inf
    for c in range(centers.shape[0]):
        d = 0.0
        for j in range(x.shape[0]):
            diff = x[j] - centers[c, j]
            d += diff * diff
        h[c] = -d / (width * width)
        if h[c] > top or math.isnan(h[c]):
            top = h[c]
    if math.isnan(top):
        h[:] = math.nan
        return
    if not normalized:
        for c in range(centers.shape[0]):
            h[c] = math.exp(h[c])
        return
    total = 0.0
    for c in range(centers.shape[0]):
        h[c] = 1.0 if top == -math.inf else math.exp(h[c] - top)
        total += h[c]
    for c in range(centers.shape[0]):
        h[c] /= total


@jit
def rbf_layer(x, centers, width, h, normalized=True):
    """h (m, N) = Gaussian activations of inputs x (m, 8) at centres (N, 8), normalised or plain."""
    for i in range(x.shape[0]):
        _rbf_row(x[i], centers, width, h[i], normalized)


@jit
def rbfn_dsc_law(
    gains, geo, alpha_f, started, centers, weights, h, s, output, w_norm, q, dq, rows, j_ref, u, io, ctrl,
    work, jac,
):  # fmt: skip
    """Eq. 35 with eq. 34's adaptation (Euler over one period); shapes: weights (n, N, 4),
    h (n, N) the activations, output (n, 4) = W^T h, w_norm (n,) = |W| (both before the
    update), s (n, 4).

    variant PRINTED: u = -M acc - W^T h, W_dot = Gamma (h s^T - varsigma |s| W) (eq. 34);
    MINV: the same u, W_dot = Gamma (h (M^-1 s)^T - varsigma |s| W) (reading A; M symmetric);
    DELTA: u = -M (acc + W^T h), eq. 34. M: the nominal mass matrix at the measured q.
    Feed-forward flag: u -= tau_F(F_ref). alpha_f and started as in dsc_law.
    """
    before = failed(io)
    ref = rows[j_ref]
    acc, extra = work[W.acc : W.acc + 4], work[W.tau : W.tau + 4]
    x = work[W.x : W.x + 8]
    rate, sigma = gains[K.period] * gains[K.gamma], gains[K.sigma]
    for i in range(q.shape[0]):
        if skip(i, q, dq, u, io):
            continue
        w, hi = weights[i], h[i]
        _surface(q[i], dq[i], ref, gains, alpha_f[i], started[i] != 0.0, s[i], acc)
        started[i] = 1.0
        x[:4], x[4:] = q[i], dq[i]
        _rbf_row(x, centers, gains[K.width], hi, gains[K.normalized] != 0.0)
        norm = 0.0
        for j in range(4):
            out = 0.0
            for c in range(hi.shape[0]):
                out += w[c, j] * hi[c]
                norm += w[c, j] * w[c, j]
            output[i, j] = out
        w_norm[i] = math.sqrt(norm)
        mass_times(q[i], acc, geo, u[i])
        for j in range(4):
            u[i, j] = -u[i, j]
        _project_feedback(u[i], q[i], ref, gains, geo, jac, work)
        if gains[K.variant] == DELTA:
            mass_times(q[i], output[i], geo, extra)
        else:
            extra[:] = output[i]
        for j in range(4):
            u[i, j] -= extra[j]
        if gains[K.feedforward] != 0.0:
            _reference_grasp_torque(q[i], ref, geo, jac, extra)
            for j in range(4):
                u[i, j] -= extra[j]
        s_norm = math.sqrt(s[i, 0] ** 2 + s[i, 1] ** 2 + s[i, 2] ** 2 + s[i, 3] ** 2)
        if gains[K.variant] == MINV:
            mass_solve(q[i], s[i], geo, extra)  # M^-1 s: the update's s^T M^-1, transposed
        else:
            extra[:] = s[i]
        for c in range(hi.shape[0]):
            for j in range(4):
                w[c, j] += rate * (hi[c] * extra[j] - sigma * s_norm * w[c, j])
        if not (all_finite(s[i]) and all_finite(alpha_f[i]) and all_finite_rows(w)):
            io[i, I_STATUS] = BAD_COMMAND
    return finish(u, io, ctrl, before)


@inline
def law_step(
    law, gains, geo, alpha_f, started, centers, weights, h, s, output, w_norm, q, dq, rows, j, u, io, ctrl,
    work, jac,
):  # fmt: skip
    """The law with id `law` (LawId) on its arrays (see CompiledLaw); returns its Stop code."""
    if law == PD:
        return pd_law(gains, geo, q, dq, rows, j, u, io, ctrl, work, jac)
    if law == COMPUTED_TORQUE:
        return computed_torque_law(gains, geo, q, dq, rows, j, u, io, ctrl, work, jac)
    if law == DSC:
        return dsc_law(gains, geo, alpha_f, started, s, q, dq, rows, j, u, io, ctrl, work, jac)
    return rbfn_dsc_law(
        gains, geo, alpha_f, started, centers, weights, h, s, output, w_norm, q, dq, rows, j, u, io, ctrl,
        work, jac,
    )  # fmt: skip


# -- helpers for the numpy API ------------------------------------------------------------------


@jit
def squeeze_directions(q, geo, out):
    """out (n, 4) = g(q) row by row."""
    jac, tip = np.empty((4, 4)), np.empty(4)
    for i in range(q.shape[0]):
        _squeeze_direction(q[i], geo, jac, tip, out[i])


@jit
def project_rows(u, g):
    """u (n, 4) <- u without its component along g (n, 4), row by row (rows with g = 0 kept)."""
    for i in range(u.shape[0]):
        _project_out(u[i], g[i])


@jit
def switch_values(s, kind, phi, out):
    """out = sw(s) elementwise for flat arrays s, out."""
    for i in range(s.shape[0]):
        out[i] = _switch(s[i], kind, phi)


# -- a law bound to its run ----------------------------------------------------------------------


@dataclass
class CompiledLaw:
    """A built-in law bound to one run of n simulations: which law (LawId), its GAINS and the
    nominal GEO vectors, and its state arrays by name (zero-size placeholders where the law has
    none). The controllers build it at reset; the plants and the compiled segment consume it,
    simulation i on row i of each per-simulation array."""

    law: LawId
    gains: np.ndarray  # (GAINS.size,)
    geo: np.ndarray  # (GEO.size,), the nominal robot
    alpha_f: np.ndarray  # (n, 4) the DSC filter's state alpha_2f, rad/s
    started: np.ndarray  # (n,) 1.0 once the filter has started
    centers: np.ndarray  # (N, 8) the RBF centres
    weights: np.ndarray  # (n, N, 4) the network's weights W
    h: np.ndarray  # (n, N) the network's activations of the last call
    s: np.ndarray  # (n, 4) the sliding surface of the last call
    output: np.ndarray  # (n, 4) W^T h of the last call
    w_norm: np.ndarray  # (n,) |W| of the last call

    @classmethod
    def make(cls, law: LawId, gains: np.ndarray, geo: np.ndarray, n: int, centers: np.ndarray | None = None):
        """Fresh state for n simulations; centers (N, 8) for RBFN-DSC."""
        centers = np.zeros((1, 8)) if centers is None else np.ascontiguousarray(centers, dtype=float)
        return cls(
            LawId(law), np.ascontiguousarray(gains), np.ascontiguousarray(geo), np.zeros((n, 4)), np.zeros(n),
            centers, np.zeros((n, centers.shape[0], 4)), np.zeros((n, centers.shape[0])), np.zeros((n, 4)),
            np.zeros((n, 4)), np.zeros(n),
        )  # fmt: skip

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays by name (the compiled segment's context takes them so)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "law"}

    def load(self) -> None:
        """Load (or compile) law_step for these arrays' types, on no simulation: no effect."""
        none = np.zeros((0, 4))
        law_step(
            int(self.law), self.gains, self.geo, none, np.zeros(0), self.centers, np.zeros((0, 1, 4)),
            np.zeros((0, 1)), none, none, np.zeros(0), none, none, np.zeros((1, REF.size)), 0, none,
            np.zeros((0, IO.size)), none, np.empty(WORK.size), np.empty((4, 4)),
        )  # fmt: skip

    def step(self, q, dq, rows, j, u, io, ctrl) -> int:
        """One call of the law for measured q, dq (n, 4) at reference row j of rows: the command
        into u, the actuator's output into ctrl (n, 4); returns a Stop code (see the module)."""
        return law_step(
            int(self.law), self.gains, self.geo, self.alpha_f, self.started, self.centers, self.weights,
            self.h, self.s, self.output, self.w_norm, q, dq, rows, j, u, io, ctrl, np.empty(WORK.size),
            np.empty((4, 4)),
        )  # fmt: skip
