"""The closed loop's per-step bookkeeping, compiled: finite checks, the actuator model, the
chattering sum, the per-simulation status, the log row.

Every law ends with `finish` (dar_mujoco.core.laws); a command computed elsewhere (a plugin)
goes through `actuate`, the same code. Layouts: IO and LOG of dar_mujoco.core.layouts.
"""

from __future__ import annotations

import math

import numpy as np

from .. import formulas
from .arm import inline, jit
from .layouts import IO, LOG, Stop

# the fields of no joint dimension sit at the same offsets at every joint count (IO_AT, L); the
# per-joint ones at a + b n (joint_at with IO_J, L_J); a log row's law state starts at LOG's size
IO_AT, L, IO_J, L_J = IO.at, LOG.at, IO.joint_at, LOG.joint_at
OK, BAD_STATE, BAD_COMMAND = int(Stop.OK), int(Stop.BAD_STATE), int(Stop.BAD_COMMAND)
_actuator = inline(formulas.actuator_output)


def loop_io(
    n: int,
    deadzone: float | np.ndarray = 0.0,
    saturation: float | np.ndarray = 0.0,
    lag: tuple | np.ndarray = (1.0, 1.0),
    joints: int = IO.joints,
) -> np.ndarray:
    """Fresh io rows (n, IO.size at `joints` joints) with the actuator's dead zone and
    saturation (N m, 0 = off) and lag (lag_factors, one pair or (n, 2); (1, 1) = ideal); the
    motors start at zero torque."""
    io = IO.for_joints(joints).zeros(n)
    io[:, IO_AT.deadzone], io[:, IO_AT.saturation] = deadzone, saturation
    lag = np.broadcast_to(np.asarray(lag, dtype=float), (n, 2))
    io[:, IO_AT.lag], io[:, IO_AT.lag_mean] = lag[:, 0], lag[:, 1]
    return io


def lag_factors(bandwidth_hz: float, timestep: float) -> tuple[float, float]:
    """A first-order lag of bandwidth f (Hz; time constant 1 / (2 pi f)) over one physics step
    dt (s) under a held command u, from torque tau: the share of u - tau it closes by the step's
    end, 1 - exp(-a), and the share its mean over the step closes, 1 - (1 - exp(-a)) / a, with
    a = 2 pi f dt (the integral of tau + (u - tau)(1 - exp(-s/T)) over the step, over dt);
    (1.0, 1.0) for f = 0, the ideal actuator. The mean is what MuJoCo applies over the step."""
    if bandwidth_hz == 0:
        return 1.0, 1.0
    a = 2.0 * math.pi * bandwidth_hz * timestep
    closed = -math.expm1(-a)
    return closed, 1.0 - closed / a


def chattering_index(io_row: np.ndarray) -> float:
    """Mean |u_k - u_{k-1}| over the joints and the steps from the second on, N m (one io row)."""
    return float(io_row[IO_AT.chatter]) / max(io_row[IO_AT.count] - 1, 1)


@inline
def joint_at(pair, n):
    """A per-joint field's first index at n joints from its (a, b) pair of Layout.joint_at."""
    return pair[0] + pair[1] * n


@inline
def all_finite(x):
    """Whether every entry of a 1-D array is finite (an index loop: no copy, no view)."""
    for k in range(x.shape[0]):
        if not math.isfinite(x[k]):
            return False
    return True


@inline
def all_finite_rows(x):
    """Whether every entry of a 2-D array is finite."""
    for r in range(x.shape[0]):
        if not all_finite(x[r]):
            return False
    return True


@inline
def failed(io):
    """How many simulations had failed before this call (io's status column)."""
    count = 0
    for i in range(io.shape[0]):
        if io[i, IO_AT.status] != OK:
            count += 1
    return count


@inline
def skip(i, q, dq, u, io):
    """True when simulation i is not to be computed: it failed before, or its state is not
    finite now (marked BAD_STATE); its command is then 0."""
    if io[i, IO_AT.status] == OK and not (all_finite(q[i]) and all_finite(dq[i])):
        io[i, IO_AT.status] = BAD_STATE
    if io[i, IO_AT.status] != OK:
        u[i, :] = 0.0
        return True
    return False


@inline
def _lagged(io, i, j, n, command):
    """The torque joint j applies over the next physics step under the held command (N m):
    the mean of the first-order lag over the step (lag_factors), its state moved to the step's
    end; the command itself when ideal."""
    lag = io[i, IO_AT.lag]
    if lag >= 1.0:
        return command
    at = joint_at(IO_J.torque, n) + j
    torque = io[i, at]
    gap = command - torque
    io[i, at] = torque + lag * gap
    return torque + io[i, IO_AT.lag_mean] * gap


@inline
def finish(u, io, ctrl, before):
    """The loop's part of a step, simulation by simulation: the external residual torque (io's
    residual, N m; zero but in the Gymnasium environment) is added to the command u, and a
    non-finite command fails it (BAD_COMMAND); for the others, the motors' output for u over the
    period's first physics step into ctrl (n, joints) (the plant's actuator input, e.g. MjData.ctrl):
    the first-order lag's mean torque over the step (_lagged; u when ideal), through the dead
    zone and saturation (lag_substep gives the period's later physics steps theirs); the
    chattering sum (mean |u - u_prev| of the command over the joints, from the second step on),
    u_prev = u. A failed simulation gets ctrl 0. Returns OK, or a failed simulation's code when
    more than `before` (those failed earlier) have failed."""
    code = OK
    n = u.shape[1]
    residual, prev = joint_at(IO_J.residual, n), joint_at(IO_J.prev, n)
    for i in range(u.shape[0]):
        if io[i, IO_AT.status] == OK:
            for j in range(n):
                extra = io[i, residual + j]
                if extra != 0.0:  # the external residual torque; zero leaves u bit for bit (even -0.0)
                    u[i, j] += extra
            if not all_finite(u[i]):
                io[i, IO_AT.status] = BAD_COMMAND
        if io[i, IO_AT.status] != OK:
            ctrl[i, :] = 0.0
            continue
        total = 0.0
        for j in range(n):
            total += abs(u[i, j] - io[i, prev + j])
            torque = _lagged(io, i, j, n, u[i, j])
            ctrl[i, j] = _actuator(torque, io[i, IO_AT.deadzone], io[i, IO_AT.saturation])
            io[i, prev + j] = u[i, j]
        if io[i, IO_AT.count] > 0:
            io[i, IO_AT.chatter] += total / n
        io[i, IO_AT.count] += 1.0
    if failed(io) > before:
        for i in range(io.shape[0]):
            if io[i, IO_AT.status] != OK:
                code = int(io[i, IO_AT.status])
                break
    return code


@inline
def lagging(io):
    """Whether any simulation's actuator lags (its torque then changes within a control period)."""
    for i in range(io.shape[0]):
        if io[i, IO_AT.lag] < 1.0:
            return True
    return False


@jit
def lag_substep(u, io, ctrl):
    """Before each physics step of a control period after its first: the lagging actuators'
    mean torque over that step for the held command u (n, joints) into ctrl, as finish does for the
    first (the simulations that failed, and the ideal actuators, are left alone)."""
    for i in range(u.shape[0]):
        if io[i, IO_AT.status] != OK or io[i, IO_AT.lag] >= 1.0:
            continue
        for j in range(u.shape[1]):
            torque = _lagged(io, i, j, u.shape[1], u[i, j])
            ctrl[i, j] = _actuator(torque, io[i, IO_AT.deadzone], io[i, IO_AT.saturation])


@jit
def actuate(u, io, ctrl):
    """The loop's part of a step for a command computed elsewhere (a plugin): see finish."""
    return finish(u, io, ctrl, failed(io))


@jit
def log_row(row, i, t, state, command, dist, grasp):
    """Write simulation i's log row (LOG.size, then the law's logged state) at time t (s). Rows
    i of (n, ...) arrays: state = (q, dq, pose), command = (u, ctrl) (as commanded, as applied);
    dist: its (joints,) joint disturbance, or empty (none); grasp = (force (4,), violation m) of its
    grasp. The law's logged state is written beside it (log_state)."""
    q, dq, pose = state
    u, ctrl = command
    force, violation = grasp
    n = q.shape[1]
    at_q, at_dq, at_u = joint_at(L_J.q, n), joint_at(L_J.dq, n), joint_at(L_J.u_cmd, n)
    at_applied, at_dist = joint_at(L_J.u_applied, n), joint_at(L_J.disturbance, n)
    row[L.t] = t
    for k in range(n):
        row[at_q + k], row[at_dq + k] = q[i, k], dq[i, k]
        row[at_u + k], row[at_applied + k] = u[i, k], ctrl[i, k]
        row[at_dist + k] = dist[k] if dist.shape[0] > 0 else 0.0
    for k in range(4):
        row[L.grasp_force + k] = force[k]
    for k in range(3):
        row[L.payload + k] = pose[i, k]
    row[L.grasp_violation] = violation


@jit
def log_state(row, state, logged):
    """The law's logged state (the first `logged` floats of its state row) at the end of the row
    (after LOG's columns at the robot's joint count)."""
    start = row.shape[0] - logged
    for k in range(logged):
        row[start + k] = state[k]
