"""The closed loop's per-step accounting, compiled: every metric that judges a controller is
accumulated at every control step, whatever the log's decimation (log_every) is.

At control step k the loop calls `tally_state` with the state q_k the law saw (the true one,
not the measured), the reference q_ref,k and the torque applied, before the physics; and, after
the first physics step of the period (the one the command u_k drove, from state k),
`tally_grasp` with that step's grasp force, which also writes the force into row k's log
columns when k opens a log interval and widens the interval's envelope. Layout:
dar_mujoco.core.layouts.TALLY; dar_mujoco.loop.metrics reads it.

The compiled segment (dar_mujoco.core.segment) and stepping from Python call the same code.
"""

from __future__ import annotations

import math

import numpy as np

from .. import formulas
from .arm import inline, jit
from .layouts import LOG, SETTLE_THRESHOLDS, TALLY, WINDOWS, DropCause
from .loop import joint_at

SETTLE_TIME = 0.5  # s: the "settled" window, errors after the start-up transient
# The contact grasp's payload has dropped (a physical event, not a reading of one step) once it
# hangs DROP_DEPTH below the grasp height, or once a pad has touched it for none of the last
# DROP_GAP seconds while grasped. A free fall covers DROP_DEPTH in 45 ms; a pad that bounces
# off the face for a few steps and touches again is no drop.
DROP_DEPTH = 0.01  # m
DROP_GAP = 0.05  # s
TORQUE_SETTLE = 0.05  # s: the torque peak and rms leave out the first instants
T, L, T_J = TALLY.at, LOG.at, TALLY.joint_at
SETTLED, FIRST_PHASE = WINDOWS.index("settled"), WINDOWS.index("reach")
FELL, LOST = float(DropCause.FELL), float(DropCause.LOST)
THRESHOLDS = np.array(SETTLE_THRESHOLDS)
_margin = inline(formulas.friction_margin)  # called where its divisor is not 0 (see _grasp_margin)
_holds = inline(formulas.cone_holds)


@inline
def _grasp_margin(normal, tangential, mu, vertical):
    """formulas.friction_margin of one grasp, 0 where it neither squeezes nor has anything to
    hold (no load at all: the formula's 0/0)."""
    if tangential == 0.0 and vertical == 0.0:
        return np.inf if normal > 0.0 else 0.0
    return _margin(normal, tangential, mu, vertical)


def fresh_tally(n: int, joints: int = TALLY.joints) -> np.ndarray:
    """Tally rows (n, TALLY.size at `joints` joints) before the first step: empty windows, no
    slip, no settle."""
    layout = TALLY.for_joints(joints)
    tally = layout.zeros(n)
    layout.fill(tally, settle=-1.0, reach_end=-1.0, first_slip=-1.0, drop_time=-1.0, contact_last=-1.0)
    layout.fill(tally, grasp_start=-1.0)
    layout.fill(tally, z_min=np.inf, contact_origin=np.nan)
    layout.fill(tally, squeeze_min=np.inf, squeeze_max=-np.inf, mu_required_max=-np.inf, margin_min=np.inf)
    return tally


@inline
def _window(tally, w, q, qref):
    tally[T.count + w] += 1.0
    n = q.shape[0]
    e_sq, e_max = joint_at(T_J.e_sq, n) + n * w, joint_at(T_J.e_max, n) + n * w
    for j in range(n):
        e = abs(q[j] - qref[j])
        tally[e_sq + j] += e * e
        if e > tally[e_max + j]:
            tally[e_max + j] = e


@jit
def tally_state(tally, t, phase, q, qref, ctrl):
    """Account control step k at time t (s) in reference phase `phase` (0 reach, 1 carry,
    2 hold): the tracking error q - qref (joints,) in its windows and, in the reach, the settle
    times; the applied torque ctrl (joints,) after TORQUE_SETTLE. tally: one simulation's row."""
    n = q.shape[0]
    _window(tally, 0, q, qref)
    tally[T.last_t] = t
    if t >= SETTLE_TIME:
        _window(tally, SETTLED, q, qref)
    p = int(phase)
    _window(tally, FIRST_PHASE + p, q, qref)
    if p == 0:
        tally[T.reach_end] = t
        settle = joint_at(T_J.settle, n)
        for m in range(THRESHOLDS.shape[0]):
            for j in range(n):
                if abs(q[j] - qref[j]) > THRESHOLDS[m]:
                    tally[settle + n * m + j] = t
    if t >= TORQUE_SETTLE:
        for j in range(n):
            u = abs(ctrl[j])
            tally[T.torque] += 1.0
            tally[T.torque + 1] += u * u
            if u > tally[T.torque + 2]:
                tally[T.torque + 2] = u


@jit
def tally_grasp(tally, row, opens, t, phase, grasped, force, mu, vertical):
    """Account the grasp force F = [F1, Fs1y, F2, Fs2y] (4,) (N) of control step k at time t,
    in reference phase `phase`: while grasped, in the phase's grasp statistics (the cone test:
    formulas.cone_holds of each grasp's friction margin, with mu that of the true robot and
    vertical (2,) each grasp's vertical load, N: m g / 2 assumed for the weld grasp, measured
    for the contact grasp). Into the log row (LOG.size,) of k's interval: the force itself
    when k opens it (opens), and the interval's squeeze and required-friction envelope."""
    both = True
    p = int(phase)
    for g in range(2):
        normal, tangential = force[2 * g], force[2 * g + 1]
        margin = _grasp_margin(normal, tangential, mu, vertical[g])
        required = mu / margin if margin > 0.0 else np.inf
        both = both and _holds(margin)
        lo, hi = L.squeeze_envelope + 2 * g, L.mu_required_envelope + 2 * g
        if opens:
            row[L.grasp_force + 2 * g], row[L.grasp_force + 2 * g + 1] = normal, tangential
            row[lo], row[lo + 1], row[hi], row[hi + 1] = normal, normal, required, required
        else:
            row[lo], row[lo + 1] = min(row[lo], normal), max(row[lo + 1], normal)
            row[hi], row[hi + 1] = min(row[hi], required), max(row[hi + 1], required)
        if grasped:
            tally[T.squeeze_min + p] = min(tally[T.squeeze_min + p], normal)
            tally[T.squeeze_max + p] = max(tally[T.squeeze_max + p], normal)
            tally[T.mu_required_max + p] = max(tally[T.mu_required_max + p], required)
            tally[T.margin_min + p] = min(tally[T.margin_min + p], margin)
    if grasped:
        tally[T.grasp_steps + p] += 1.0
        if both:
            tally[T.held + p] += 1.0
        elif tally[T.first_slip + p] < 0.0:
            tally[T.first_slip + p] = t


@jit
def tally_contact(tally, row, opens, t, grasped, height, force, vertical, points, found):
    """Account the contact grasp at control step k (time t; height (3,): the payload's z (m,
    from the grasp height), roll and pitch (rad) before the step): from the grasp on, its lowest
    height, the drop (DROP_DEPTH, DROP_GAP: its time and cause) and each pad's last touch; while
    held (from the grasp to the drop), its largest |roll| and |pitch| and each pad's contact
    point's largest displacement across the face since its first touch (points (2, 3), found
    (2,) of contacts.read_pads); into k's log row when k
    opens an interval, the height, the tilt and each pad's [normal, tangential, vertical] force
    (force (4,) as F, vertical (2,))."""
    z = height[0]
    if opens:
        row[L.payload_z], row[L.payload_tilt], row[L.payload_tilt + 1] = z, height[1], height[2]
        for g in range(2):
            row[L.pad_force + 3 * g] = force[2 * g]
            row[L.pad_force + 3 * g + 1] = force[2 * g + 1]
            row[L.pad_force + 3 * g + 2] = vertical[g]
    if not grasped:
        return
    if tally[T.grasp_start] < 0.0:
        tally[T.grasp_start] = t
    tally[T.z_min] = min(tally[T.z_min], z)
    held = tally[T.drop_time] < 0.0  # tilt and slip count while held: a dropped payload tumbles
    if held:
        for a in range(2):
            tally[T.tilt_max + a] = max(tally[T.tilt_max + a], abs(height[1 + a]))
    cause = FELL if z < -DROP_DEPTH else 0.0
    for g in range(2):
        if found[g] != 0.0:
            tally[T.contact_last + g] = t
        else:
            since = tally[T.contact_last + g] if tally[T.contact_last + g] >= 0.0 else tally[T.grasp_start]
            if cause == 0.0 and t - since > DROP_GAP:
                cause = LOST
    if cause != 0.0 and tally[T.drop_time] < 0.0:
        tally[T.drop_time], tally[T.drop_cause] = t, cause
    for g in range(2):
        if found[g] == 0.0 or not held:
            continue
        origin = T.contact_origin + 3 * g
        if math.isnan(tally[origin]):
            for a in range(3):
                tally[origin + a] = points[g, a]
        dy, dz = points[g, 1] - tally[origin + 1], points[g, 2] - tally[origin + 2]
        tally[T.slip_max] = max(tally[T.slip_max], math.sqrt(dy * dy + dz * dz))


@jit
def tally_violation(tally, residual):
    """Account a grasp residual (m) after a physics step."""
    if residual > tally[T.violation_max]:
        tally[T.violation_max] = residual
