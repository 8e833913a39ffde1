"""The contact grasp's read-out, compiled: each pad's force on the payload and where it touches,
read from an mjData by its address (the compiled segment and stepping from Python alike).

After mj_step, mjData's contacts and efc_force are those of the step's start state under its
command (as qfrc_constraint is). With an elliptic cone, a contact's efc_force rows are its
force in the contact frame (normal, then the two tangents), the force geom1 exerts on geom2,
frame rows 0..2 the normal (from geom1 to geom2), 3..5 and 6..8 the tangents.
"""

from __future__ import annotations

import math

import numpy as np
from numba import carray

from .. import formulas
from . import native
from .arm import inline, jit
from .layouts import CONTACT_FIELDS, DATA_FIELDS

_grasp_from_tips = inline(formulas.grasp_from_tip_force_entries)
_D = {name: k for k, name in enumerate(DATA_FIELDS)}
CONTACT, EFC_FORCE, NCON = _D["contact"], _D["efc_force"], _D["ncon"]
_P = {name: k for k, name in enumerate(CONTACT_FIELDS)}
POS, FRAME, GEOM, EFC_ADDRESS, SIZE = (
    _P["pos"],
    _P["frame"],
    _P["geom"],
    _P["efc_address"],
    len(CONTACT_FIELDS),
)


def contact_layout() -> np.ndarray:
    """The mjContact offsets and size (layouts.CONTEXT's contact_layout) of this build, or
    zeros where native cannot read mjData (the compiled segment does not run there)."""
    offsets = native.CONTACT_OFFSETS
    if offsets is None:
        return np.zeros(len(CONTACT_FIELDS) + 1, dtype=np.int64)
    return np.array([offsets[name] for name in CONTACT_FIELDS] + [offsets["size"]], dtype=np.int64)


@jit
def read_pads(data, data_offsets, layout, pads, payload_geom, pose, height, force, vertical, points, found):
    """From the mjData at address `data` (field offsets data_offsets, mjContact's layout):
    force (4,) <- F = [F1, Fs1y, F2, Fs2y], what the payload exerts on pad 1 and 2 in the
    payload's yaw frame (as the weld grasp's grasp_force: F > 0 squeezes); vertical (2,) <- each
    pad's vertical force on the payload (N, > 0 holds it up); points (2, 3) <- each pad's
    contact point in the payload's own frame (m, along its axis, across it, up; tilt included);
    found (2,) <- 1.0 where the pad touches the payload, else 0.0 (its force and vertical then
    0). pads: the pad geom ids; pose (3,): the payload's x, y, yaw; height (3,): its z (m, from
    the grasp height), roll and pitch (rad; the body's rotation is Rz(yaw) Rx(roll) Ry(pitch))."""
    ncon = carray(native.i32_at(data + data_offsets[NCON]), (1,))[0]
    base = native.word_at(data + data_offsets[CONTACT])
    efc = native.word_at(data + data_offsets[EFC_FORCE])
    tip = np.zeros(4)
    vertical[:] = 0.0
    found[:] = 0.0
    c, s = math.cos(pose[2]), math.sin(pose[2])
    cr, sr, cp, sp = math.cos(height[1]), math.sin(height[1]), math.cos(height[2]), math.sin(height[2])
    for i in range(ncon):
        at = base + i * layout[SIZE]
        geom = carray(native.i32_at(at + layout[GEOM]), (2,))
        if geom[0] == payload_geom:
            pad, sign = geom[1], -1.0  # the frame's force is the payload's on the pad
        elif geom[1] == payload_geom:
            pad, sign = geom[0], 1.0
        else:
            continue
        k = 0 if pad == pads[0] else (1 if pad == pads[1] else -1)
        if k < 0:
            continue
        frame = carray(native.f64_at(at + layout[FRAME]), (9,))
        adr = carray(native.i32_at(at + layout[EFC_ADDRESS]), (1,))[0]
        local = carray(native.f64_at(efc + 8 * adr), (3,))
        for axis in range(3):  # the pad's force on the payload, world frame
            w = sign * (local[0] * frame[axis] + local[1] * frame[3 + axis] + local[2] * frame[6 + axis])
            if axis < 2:
                tip[2 * k + axis] -= w  # the payload's force on the pad
            else:
                vertical[k] += w
        pos = carray(native.f64_at(at + layout[POS]), (3,))
        # into the payload's frame: Rz(yaw)^T, then Rx(roll)^T, then Ry(pitch)^T
        dx, dy, dz = pos[0] - pose[0], pos[1] - pose[1], pos[2] - height[0]
        ax, ay = c * dx + s * dy, -s * dx + c * dy
        by, bz = cr * ay + sr * dz, -sr * ay + cr * dz
        points[k, 0], points[k, 1], points[k, 2] = cp * ax - sp * bz, by, sp * ax + cp * bz
        found[k] = 1.0
    force[0], force[1], force[2], force[3] = _grasp_from_tips(tip[0], tip[1], tip[2], tip[3], c, s)
