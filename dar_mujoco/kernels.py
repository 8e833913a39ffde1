"""Compiled (numba) kernels: the control laws and the per-step checks of the closed loop.

This is the one implementation of each built-in law. The controller classes in
dar_mujoco.controllers call these kernels for their numpy API (any n), the runner calls them
once per control step through the same classes, and the batch path steps thousands of
simulations through the same call. The arm formulas come from dar_mujoco.formulas, compiled
here and used on floats; nothing in this module imports mujoco.

Layouts (float64 arrays, so that one dispatch passes everything):

- geo (GEO_SIZE,): the nominal robot, see `geometry`.
- a reference row (REF_SIZE,): q_ref, dq_ref, ddq_ref (4 each), the reference grasp forces
  F_ref = [F1, Fs1y, F2, Fs2y] (zero before the grasp), the payload's reference yaw, and 1.0
  once grasped (0.0 before); see `reference_rows`.
- gains (GAINS_SIZE,): the controller settings, see `gains`.
- io (n, IO_SIZE): the closed loop's per-simulation slots, see `loop_io`: the previous
  command, the chattering sum and count, each simulation's actuator dead zone and saturation,
  and its status (OK until it fails, then the failure's code: a failed simulation is skipped,
  its command 0).

Every law has the signature law(gains, geo, *state, q, dq, rows, j, u, io, ctrl) -> int: it
reads reference row j of rows (k, REF_SIZE), writes the command into u (n, 4), passes it
through the actuator into ctrl (n, 4), the plant's actuator input, and returns
OK, or, when a simulation failed in this call, a failure code: BAD_STATE (its q or dq not
finite: nothing computed for it) or BAD_COMMAND (its command or the law's state for it is not
finite); io's status column says which. The others go on, so that one bad simulation of a
batch does not stop the rest. The fixed arguments come first so that a controller binds them
once (functools.partial) and the loop pays one dispatch per step.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import formulas
from .params import RobotParams

_jit = njit(cache=True)
_inline = njit(cache=True, inline="always")  # small helpers: no call, no reference counting
_mass = _inline(formulas.arm_mass_entries)
_coriolis = _inline(formulas.arm_coriolis_entries)
_tip = _inline(formulas.arm_tip)
_jacobian = _inline(formulas.arm_jacobian_entries)
_actuator = _inline(formulas.actuator_output)
_grasp_from_tips = _inline(formulas.grasp_from_tip_force_entries)

# geo: dynamic coefficients a1..a6, damping (4), link lengths (4), base x, y of arm 1 then 2,
# half the payload length.
GEO_COEF, GEO_DAMPING, GEO_LENGTH, GEO_BASE, GEO_HALF = 0, 6, 10, 14, 18
GEO_SIZE = 19
# reference row
REF_Q, REF_DQ, REF_DDQ, REF_FORCE, REF_YAW, REF_GRASPED = 0, 4, 8, 12, 16, 17
REF_SIZE = 18
# gains
G_LAM, G_C1, G_C2, G_C3, G_KP, G_KD = 0, 4, 8, 12, 16, 20
G_TAU, G_DECAY, G_SWITCH, G_PHI, G_PROJECT, G_VARIANT, G_FEEDFORWARD = 24, 25, 26, 27, 28, 29, 30
G_GAMMA, G_SIGMA, G_WIDTH, G_PERIOD = 31, 32, 33, 34
GAINS_SIZE = 35
# log row columns (LOG_SIZE,): t, q, dq, u_cmd, u_applied, disturbance, payload (x, y, yaw),
# grasp force [N1, T1, N2, T2], grasp violation, and the built-in laws' extras s, |W|, W^T h
LOG_COLUMNS = {
    "t": (0, ()), "q": (1, (4,)), "dq": (5, (4,)), "u_cmd": (9, (4,)), "u_applied": (13, (4,)),
    "disturbance": (17, (4,)), "payload": (21, (3,)), "grasp_force": (24, (2, 2)),
    "grasp_violation": (28, ()), "s": (29, (4,)), "w_norm": (33, ()), "network_output": (34, (4,)),
}  # fmt: skip
LOG_SIZE = 38
LOG_EXTRAS = ("s", "w_norm", "network_output")
# io columns
IO_PREV, IO_CHATTER, IO_COUNT, IO_DEADZONE, IO_SATURATION, IO_STATUS = 0, 4, 5, 6, 7, 8
IO_SIZE = 9
OK, BAD_STATE, BAD_COMMAND = 0, 1, 2
# what went wrong after a step's physics (dar_mujoco.fused.run_steps, the batch)
GRASP_TORN, MUJOCO_WARNING = 3, 4
SWITCH_CODES = {"sign": 0.0, "sat": 1.0, "tanh": 2.0}
VARIANT_CODES = {"paper": 0.0, "delta": 1.0}


def geometry(params: RobotParams) -> np.ndarray:
    """The geo vector (GEO_SIZE,) of a RobotParams."""
    return np.concatenate(
        [
            params.dynamic_coefficients,
            params.damping,
            params.link_length,
            params.base_positions.ravel(),
            [params.payload_length / 2],
        ]
    ).astype(float)


def gains(settings, control_period: float) -> np.ndarray:
    """The gains vector (GAINS_SIZE,) of a ControllerSettings at a control period (s)."""
    out = np.zeros(GAINS_SIZE)
    for start, name in ((G_LAM, "lam"), (G_C1, "c1"), (G_C2, "c2"), (G_C3, "c3"), (G_KP, "kp"), (G_KD, "kd")):
        out[start : start + 4] = getattr(settings, name)
    out[G_TAU] = settings.filter_tau
    out[G_DECAY] = -math.expm1(-control_period / settings.filter_tau)  # 1 - exp(-T/tau)
    out[G_SWITCH] = SWITCH_CODES[settings.switching]
    out[G_PHI] = settings.boundary_layer
    out[G_PROJECT] = float(settings.squeeze_projection)
    out[G_VARIANT] = VARIANT_CODES[settings.rbfn_variant]
    out[G_FEEDFORWARD] = float(settings.rbfn_grasp_feedforward)
    out[G_GAMMA], out[G_SIGMA], out[G_WIDTH] = settings.rbf_gamma, settings.rbf_sigma, settings.rbf_width
    out[G_PERIOD] = control_period
    return out


def loop_io(n: int, deadzone: float | np.ndarray = 0.0, saturation: float | np.ndarray = 0.0) -> np.ndarray:
    """Fresh io slots (n, IO_SIZE) with the actuator's dead zone and saturation (N m, 0 = off)."""
    io = np.zeros((n, IO_SIZE))
    io[:, IO_DEADZONE], io[:, IO_SATURATION] = deadzone, saturation
    return io


def reference_rows(ref, grasp_force: np.ndarray) -> np.ndarray:
    """Reference rows (..., REF_SIZE) from a RefSample and its grasp forces F_ref (..., 4) N."""
    q = np.asarray(ref.q, dtype=float)
    rows = np.empty(q.shape[:-1] + (REF_SIZE,))
    rows[..., REF_Q : REF_Q + 4] = q
    rows[..., REF_DQ : REF_DQ + 4] = ref.dq
    rows[..., REF_DDQ : REF_DDQ + 4] = ref.ddq
    rows[..., REF_FORCE : REF_FORCE + 4] = grasp_force
    rows[..., REF_YAW] = np.asarray(ref.payload, dtype=float)[..., 2]
    rows[..., REF_GRASPED] = np.asarray(ref.grasped, dtype=float)
    return rows


# -- pieces of the laws, one simulation at a time ---------------------------------------------


@_inline
def _switch(s, kind, phi):
    if kind == 0.0:
        return float(np.sign(s))
    if kind == 1.0:
        return min(max(s / phi, -1.0), 1.0)
    return math.tanh(s / phi)


@_jit
def _mass_times(q, acc, geo, out):
    """out = M(q) acc for one simulation, nominal geo."""
    for arm in range(2):
        a, b = 2 * arm, 2 * arm + 1
        c = 3 * arm + GEO_COEF
        m11, m12, m22 = _mass(math.cos(q[b]), geo[c], geo[c + 1], geo[c + 2])
        out[a] = m11 * acc[a] + m12 * acc[b]
        out[b] = m12 * acc[a] + m22 * acc[b]


@_jit
def _jacobian_rows(q, geo, jac):
    """jac (4, 4) = d(x1, y1, x2, y2)/dq for one simulation."""
    jac[:] = 0.0
    for arm in range(2):
        a, b = 2 * arm, 2 * arm + 1
        jx1, jx2, jy1, jy2 = _jacobian(geo[GEO_LENGTH + a], geo[GEO_LENGTH + b], q[a], q[a] + q[b])
        jac[a, a], jac[a, b], jac[b, a], jac[b, b] = jx1, jx2, jy1, jy2


@_jit
def _tips(q, geo, tips):
    """tips (4,) = x1, y1, x2, y2 for one simulation."""
    for arm in range(2):
        a, b = 2 * arm, 2 * arm + 1
        x, y = _tip(
            geo[GEO_BASE + a], geo[GEO_BASE + b], geo[GEO_LENGTH + a], geo[GEO_LENGTH + b], q[a], q[a] + q[b]
        )
        tips[a], tips[b] = x, y


@_jit
def _grasp_torque(q, ref, geo, jac, out):
    """out = tau_F = J^T f_tips of the reference grasp forces (zero before the grasp)."""
    f1, fs1, f2, fs2 = ref[REF_FORCE], ref[REF_FORCE + 1], ref[REF_FORCE + 2], ref[REF_FORCE + 3]
    if f1 == 0.0 and fs1 == 0.0 and f2 == 0.0 and fs2 == 0.0:  # before the grasp: J^T 0, without J
        out[:] = 0.0
        return
    c, s = math.cos(ref[REF_YAW]), math.sin(ref[REF_YAW])
    # tip 1 feels F1 along the payload axis (c, s) and -Fs1y along its normal (-s, c); tip 2 the mirror
    tip = (f1 * c + fs1 * s, f1 * s - fs1 * c, -f2 * c + fs2 * s, -f2 * s - fs2 * c)
    _jacobian_rows(q, geo, jac)
    for j in range(4):
        out[j] = jac[0, j] * tip[0] + jac[1, j] * tip[1] + jac[2, j] * tip[2] + jac[3, j] * tip[3]


@_jit
def _model_k(q, dq, ref, geo, jac, tau, out):
    """out = K = tau_F(F_ref) - c(q, dq) - B dq on the nominal model (eq. 15 without T_d)."""
    _grasp_torque(q, ref, geo, jac, tau)
    for arm in range(2):
        a, b = 2 * arm, 2 * arm + 1
        ca, cb = _coriolis(math.sin(q[b]), geo[GEO_COEF + 3 * arm + 2], dq[a], dq[b])
        out[a] = tau[a] - ca - geo[GEO_DAMPING + a] * dq[a]
        out[b] = tau[b] - cb - geo[GEO_DAMPING + b] * dq[b]


@_jit
def _squeeze_direction(q, geo, jac, tips, out):
    """out = g = d|p1 - p2|/dq (zero where the tips coincide)."""
    _tips(q, geo, tips)
    _jacobian_rows(q, geo, jac)
    dx, dy = tips[0] - tips[2], tips[1] - tips[3]
    dist = math.sqrt(dx * dx + dy * dy)
    for j in range(4):
        out[j] = 0.0 if dist == 0.0 else (dx * (jac[0, j] - jac[2, j]) + dy * (jac[1, j] - jac[3, j])) / dist


@_jit
def _project_out(u, g):
    """u <- u - (u.g)/(g.g) g, left alone where g = 0."""
    gg = g[0] * g[0] + g[1] * g[1] + g[2] * g[2] + g[3] * g[3]
    if gg > 0.0:
        coef = (u[0] * g[0] + u[1] * g[1] + u[2] * g[2] + u[3] * g[3]) / gg
        for j in range(4):
            u[j] -= coef * g[j]


@_jit
def _project_feedback(u, q, ref, gains, geo, jac, tips, g):
    """The feedback without its squeeze component, when squeeze_projection is on and grasped."""
    if gains[G_PROJECT] != 0.0 and ref[REF_GRASPED] != 0.0:
        _squeeze_direction(q, geo, jac, tips, g)
        _project_out(u, g)


@_jit
def _surface(q, dq, ref, gains, alpha_f, started, s, acc):
    """Eq. 16-23 for one simulation: s (sliding surface) and acc = c2 sw(s) + c3 s + lam z1_dot
    - alpha_2f_dot; then advance the filter alpha_2f one control period (alpha held)."""
    for j in range(4):
        z1 = q[j] - ref[REF_Q + j]
        alpha = ref[REF_DQ + j] - gains[G_C1 + j] * z1
        if not started:
            alpha_f[j] = alpha
        alpha_dot = (alpha - alpha_f[j]) / gains[G_TAU]
        s[j] = gains[G_LAM + j] * z1 + (dq[j] - alpha_f[j])
        sw = _switch(s[j], gains[G_SWITCH], gains[G_PHI])
        lam_dz1 = gains[G_LAM + j] * (dq[j] - ref[REF_DQ + j])
        acc[j] = gains[G_C2 + j] * sw + gains[G_C3 + j] * s[j] + lam_dz1 - alpha_dot
        alpha_f[j] += gains[G_DECAY] * (alpha - alpha_f[j])


@_inline
def _all_finite(x):
    """Whether every entry of a 1-D array is finite (an index loop: no copy, no view)."""
    for k in range(x.shape[0]):
        if not math.isfinite(x[k]):
            return False
    return True


@_inline
def _all_finite_rows(x):
    """Whether every entry of a 2-D array is finite."""
    for r in range(x.shape[0]):
        if not _all_finite(x[r]):
            return False
    return True


@_inline
def _scratch():
    """Work arrays of a law call from one allocation: jac (4, 4) and five (4,) vectors."""
    work = np.empty(36)
    return (work[0:16].reshape((4, 4)), work[16:20], work[20:24], work[24:28], work[28:32], work[32:36])


# -- the laws, n simulations ------------------------------------------------------------------


@_inline
def _skip(i, q, dq, u, io):
    """True when simulation i is not to be computed: it failed before, or its state is not
    finite now (marked BAD_STATE); its command is then 0."""
    if io[i, IO_STATUS] == OK and not (_all_finite(q[i]) and _all_finite(dq[i])):
        io[i, IO_STATUS] = BAD_STATE
    if io[i, IO_STATUS] != OK:
        u[i, :] = 0.0
        return True
    return False


@_jit
def pd_law(gains, geo, q, dq, rows, j_ref, u, io, ctrl):
    """u = -kp (q - q_ref) - kd (dq - dq_ref), squeeze-projected when asked; (n, 4) N m."""
    before = _failed(io)
    ref = rows[j_ref]
    jac, tips, g, _, _, _ = _scratch()
    for i in range(q.shape[0]):
        if _skip(i, q, dq, u, io):
            continue
        for j in range(4):
            u[i, j] = -gains[G_KP + j] * (q[i, j] - ref[REF_Q + j]) - gains[G_KD + j] * (
                dq[i, j] - ref[REF_DQ + j]
            )
        _project_feedback(u[i], q[i], ref, gains, geo, jac, tips, g)
    return _finish(u, io, ctrl, before)


@_jit
def computed_torque_law(gains, geo, q, dq, rows, j_ref, u, io, ctrl):
    """u = M (ddq_ref - kp e - kd e_dot) - K, nominal model; (n, 4) N m."""
    before = _failed(io)
    ref = rows[j_ref]
    jac, tips, g, acc, tau, k = _scratch()
    for i in range(q.shape[0]):
        if _skip(i, q, dq, u, io):
            continue
        for j in range(4):
            e, de = q[i, j] - ref[REF_Q + j], dq[i, j] - ref[REF_DQ + j]
            acc[j] = ref[REF_DDQ + j] - gains[G_KP + j] * e - gains[G_KD + j] * de
        _mass_times(q[i], acc, geo, u[i])
        _project_feedback(u[i], q[i], ref, gains, geo, jac, tips, g)
        _model_k(q[i], dq[i], ref, geo, jac, tau, k)
        for j in range(4):
            u[i, j] -= k[j]
    return _finish(u, io, ctrl, before)


@_jit
def dsc_law(gains, geo, alpha_f, flags, s, q, dq, rows, j_ref, u, io, ctrl):
    """Eq. 28: u = -M (c2 sw(s) + c3 s + lam z1_dot - alpha_2f_dot) - K, nominal M and K.

    alpha_f (n, 4) is the filter state, taken as alpha at the first call (flags[0] == 0, set
    to 1 after it) and advanced one period; s (n, 4) receives the sliding surface.
    """
    before = _failed(io)
    ref = rows[j_ref]
    started = flags[0] != 0.0
    jac, tips, g, acc, tau, k = _scratch()
    for i in range(q.shape[0]):
        if _skip(i, q, dq, u, io):
            continue
        _surface(q[i], dq[i], ref, gains, alpha_f[i], started, s[i], acc)
        _mass_times(q[i], acc, geo, u[i])
        for j in range(4):
            u[i, j] = -u[i, j]
        _project_feedback(u[i], q[i], ref, gains, geo, jac, tips, g)
        _model_k(q[i], dq[i], ref, geo, jac, tau, k)
        for j in range(4):
            u[i, j] -= k[j]
        if not (_all_finite(s[i]) and _all_finite(alpha_f[i])):
            io[i, IO_STATUS] = BAD_COMMAND
    flags[0] = 1.0
    return _finish(u, io, ctrl, before)


@_jit
def _rbf_row(x, centers, width, h):
    """h = normalised Gaussian activations of one input x (8,), as a stable softmax."""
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
    total = 0.0
    for c in range(centers.shape[0]):
        h[c] = 1.0 if top == -math.inf else math.exp(h[c] - top)
        total += h[c]
    for c in range(centers.shape[0]):
        h[c] /= total


@_jit
def rbf_layer(x, centers, width, h):
    """h (m, N) = normalised Gaussian activations of inputs x (m, 8) at centres (N, 8)."""
    for i in range(x.shape[0]):
        _rbf_row(x[i], centers, width, h[i])


@_jit
def rbfn_dsc_law(
    gains, geo, alpha_f, flags, centers, weights, s, output, w_norm, q, dq, rows, j_ref, u, io, ctrl
):
    """Eq. 35 with eq. 34's adaptation (Euler over one period); shapes: weights (n, N, 4),
    output (n, 4) = W^T h, w_norm (n,) = |W| (both before the update), s (n, 4).

    variant 0 ("paper"): u = -M acc - W^T h; 1 ("delta"): u = -M (acc + W^T h); feed-forward
    flag: u -= tau_F(F_ref). alpha_f and flags as in dsc_law.
    """
    before = _failed(io)
    ref = rows[j_ref]
    started = flags[0] != 0.0
    jac, tips, g, acc, extra, _ = _scratch()
    x, h = np.empty(8), np.empty(centers.shape[0])
    rate, sigma = gains[G_PERIOD] * gains[G_GAMMA], gains[G_SIGMA]
    for i in range(q.shape[0]):
        if _skip(i, q, dq, u, io):
            continue
        w = weights[i]
        _surface(q[i], dq[i], ref, gains, alpha_f[i], started, s[i], acc)
        x[:4], x[4:] = q[i], dq[i]
        _rbf_row(x, centers, gains[G_WIDTH], h)
        norm = 0.0
        for j in range(4):
            out = 0.0
            for c in range(h.shape[0]):
                out += w[c, j] * h[c]
                norm += w[c, j] * w[c, j]
            output[i, j] = out
        w_norm[i] = math.sqrt(norm)
        _mass_times(q[i], acc, geo, u[i])
        for j in range(4):
            u[i, j] = -u[i, j]
        _project_feedback(u[i], q[i], ref, gains, geo, jac, tips, g)
        if gains[G_VARIANT] == 1.0:
            _mass_times(q[i], output[i], geo, extra)
        else:
            extra[:] = output[i]
        for j in range(4):
            u[i, j] -= extra[j]
        if gains[G_FEEDFORWARD] != 0.0:
            _grasp_torque(q[i], ref, geo, jac, extra)
            for j in range(4):
                u[i, j] -= extra[j]
        s_norm = math.sqrt(s[i, 0] ** 2 + s[i, 1] ** 2 + s[i, 2] ** 2 + s[i, 3] ** 2)
        for c in range(h.shape[0]):
            for j in range(4):
                w[c, j] += rate * (h[c] * s[i, j] - sigma * s_norm * w[c, j])
        if not (_all_finite(s[i]) and _all_finite(alpha_f[i]) and _all_finite_rows(w)):
            io[i, IO_STATUS] = BAD_COMMAND
    flags[0] = 1.0
    return _finish(u, io, ctrl, before)


# -- helpers for the numpy API ------------------------------------------------------------------


@_jit
def squeeze_directions(q, geo, out):
    """out (n, 4) = g(q) row by row."""
    jac, tips = np.empty((4, 4)), np.empty(4)
    for i in range(q.shape[0]):
        _squeeze_direction(q[i], geo, jac, tips, out[i])


@_jit
def project_rows(u, g):
    """u (n, 4) <- u without its component along g (n, 4), row by row (rows with g = 0 kept)."""
    for i in range(u.shape[0]):
        _project_out(u[i], g[i])


@_jit
def switch_values(s, kind, phi, out):
    """out = sw(s) elementwise for flat arrays s, out."""
    for i in range(s.shape[0]):
        out[i] = _switch(s[i], kind, phi)


# -- the closed loop's per-step work ----------------------------------------------------------


@_inline
def _failed(io):
    """How many simulations had failed before this call (io's status column)."""
    count = 0
    for i in range(io.shape[0]):
        if io[i, IO_STATUS] != OK:
            count += 1
    return count


@_inline
def _finish(u, io, ctrl, before):
    """The loop's part of a step, simulation by simulation: a non-finite command fails it
    (BAD_COMMAND); for the others, the motors' output for u into ctrl (n, 4) (the plant's
    actuator input, e.g. MjData.ctrl), the chattering sum (mean |u - u_prev| over the
    joints, from the second step on), u_prev = u. A failed simulation gets ctrl 0. Returns OK,
    or a failed simulation's code when more than `before` (those failed earlier) have failed."""
    code = OK
    for i in range(u.shape[0]):
        if io[i, IO_STATUS] == OK and not _all_finite(u[i]):
            io[i, IO_STATUS] = BAD_COMMAND
        if io[i, IO_STATUS] != OK:
            ctrl[i, :] = 0.0
            continue
        total = 0.0
        for j in range(4):
            total += abs(u[i, j] - io[i, IO_PREV + j])
            ctrl[i, j] = _actuator(u[i, j], io[i, IO_DEADZONE], io[i, IO_SATURATION])
            io[i, IO_PREV + j] = u[i, j]
        if io[i, IO_COUNT] > 0:
            io[i, IO_CHATTER] += total / 4.0
        io[i, IO_COUNT] += 1.0
    if _failed(io) > before:
        for i in range(io.shape[0]):
            if io[i, IO_STATUS] != OK:
                code = int(io[i, IO_STATUS])
                break
    return code


@_jit
def actuate(u, io, ctrl):
    """The loop's part of a step for a command computed elsewhere (a plugin): see _finish."""
    return _finish(u, io, ctrl, _failed(io))


@_jit
def _weld_residual_sim(q, pose, geo, anchors, tips):
    """|tip - grasp point| (m) of the worse weld of one simulation (q (4,), pose (3,), anchors
    (2, 2) in the payload frame)."""
    _tips(q, geo, tips)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    worst = 0.0
    for k in range(2):
        ax, ay = anchors[k, 0], anchors[k, 1]
        dx = tips[2 * k] - (pose[0] + c * ax - s * ay)
        dy = tips[2 * k + 1] - (pose[1] + s * ax + c * ay)
        worst = max(worst, math.sqrt(dx * dx + dy * dy))
    return worst


@_jit
def weld_residual(q, pose, geo, anchors):
    """The largest |tip_i - grasp point i| (m) over the simulations: tips from q (n, 4) on the
    geometry geo, grasp points anchors (n, 2, 2) in the payload frame (x, y) moved to the world
    by pose (n, 3). What a weld's translational residual measures."""
    tips = np.empty(4)
    worst = 0.0
    for i in range(q.shape[0]):
        worst = max(worst, _weld_residual_sim(q[i], pose[i], geo, anchors[i], tips))
    return worst


@_jit
def weld_residuals(q, pose, geos, anchors, out):
    """out (n,) = each simulation's weld residual (m), simulation i on its own geometry geos[i]."""
    tips = np.empty(4)
    for i in range(q.shape[0]):
        out[i] = _weld_residual_sim(q[i], pose[i], geos[i], anchors[i], tips)


@_jit
def grasp_force_from_constraint(q, arm_force, yaw, geo, out):
    """out (4,) = F = [F1, Fs1y, F2, Fs2y] in the payload frame from the joint-space constraint
    force on the arms arm_force (4,) (MjData.qfrc_constraint at the arm joints): each arm's
    J^T f_tip = arm_force gives the force f_tip the payload exerts on its tip."""
    jac = np.empty((4, 4))
    _jacobian_rows(q, geo, jac)
    tip = np.empty(4)
    for arm in range(2):
        a, b = 2 * arm, 2 * arm + 1
        # [jxa jya; jxb jyb] f = [arm_force a, b]: the arm's transposed 2x2 block
        m11, m12, m21, m22 = jac[a, a], jac[b, a], jac[a, b], jac[b, b]
        det = m11 * m22 - m12 * m21
        tip[a] = (m22 * arm_force[a] - m12 * arm_force[b]) / det
        tip[b] = (m11 * arm_force[b] - m21 * arm_force[a]) / det
    c, s = math.cos(yaw), math.sin(yaw)
    out[0], out[1], out[2], out[3] = _grasp_from_tips(tip[0], tip[1], tip[2], tip[3], c, s)


@_jit
def _log_sim(row, i, t, q, dq, u, ctrl, dist, pose, force, violation, s, w_norm, output):
    """Write simulation i's log row (LOG_SIZE,); dist: its (4,) joint disturbance, or empty."""
    row[0] = t
    for k in range(4):
        row[1 + k], row[5 + k], row[9 + k], row[13 + k] = q[i, k], dq[i, k], u[i, k], ctrl[i, k]
        row[17 + k] = dist[k] if dist.shape[0] > 0 else 0.0
        row[24 + k], row[29 + k], row[34 + k] = force[k], s[i, k], output[i, k]
    row[21], row[22], row[23] = pose[i, 0], pose[i, 1], pose[i, 2]
    row[28], row[33] = violation, w_norm[i]


@_jit
def log_row(buf, r, t, q, dq, u, ctrl, dist, pose, force, violation, s, w_norm, output):
    """Write log row r of buf (rows, LOG_SIZE) for simulation 0; dist: (4,) or empty (none)."""
    _log_sim(buf[r], 0, t, q, dq, u, ctrl, dist, pose, force, violation, s, w_norm, output)


@_jit
def log_rows(buf, r, t, q, dq, u, ctrl, dist, pose, forces, violations, s, w_norm, output, active):
    """Write row r of each active simulation's log, buf (n, rows, LOG_SIZE); dist (n, 4) or
    (0, 4) (none), forces (n, 4), violations (n,): as log_row, simulation by simulation."""
    none = np.zeros(0)
    for i in range(q.shape[0]):
        if active[i]:
            d = dist[i] if dist.shape[0] > 0 else none
            _log_sim(buf[i, r], i, t, q, dq, u, ctrl, d, pose, forces[i], violations[i], s, w_norm, output)


@_jit
def grasp_forces_from_constraint(q, arm_force, pose, geos, out):
    """out (n, 4) = grasp_force_from_constraint for each simulation (its own geometry geos[i])."""
    for i in range(q.shape[0]):
        grasp_force_from_constraint(q[i], arm_force[i], pose[i, 2], geos[i], out[i])


@_jit
def grasp_residuals(q, pose, geo, out):
    """out (n,) = the larger |tip_i - payload end_i| (m) of each simulation."""
    tips = np.empty(4)
    for i in range(q.shape[0]):
        _tips(q[i], geo, tips)
        c, s = math.cos(pose[i, 2]), math.sin(pose[i, 2])
        half = geo[GEO_HALF]
        r1 = math.hypot(tips[0] - (pose[i, 0] + half * c), tips[1] - (pose[i, 1] + half * s))
        r2 = math.hypot(tips[2] - (pose[i, 0] - half * c), tips[3] - (pose[i, 1] - half * s))
        out[i] = max(r1, r2)
