"""MuJoCo's C library as the compiled loops use it: mjData's layout and the mjBatch C API."""

import mujoco
import numpy as np
import pytest

from dar_mujoco.core import native
from dar_mujoco.robot.model import load_model


def test_the_layout_of_mjdata_is_known_and_matches_a_live_mjdata():
    assert native.problem() is None and native.MJ_STEP
    model = load_model()
    data = mujoco.MjData(model)
    words = np.ctypeslib.as_array(
        (native.ctypes.c_uint64 * (max(native.DATA_OFFSETS.values()) // 8 + 1)).from_address(
            native.pointer_of(data)
        )
    )
    for name in native.DATA_FIELDS[:-1]:
        assert words[native.DATA_OFFSETS[name] // 8] == getattr(data, name).ctypes.data, name
    data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number = 3
    warn = np.ctypeslib.as_array(
        (native.ctypes.c_int32 * (2 * native.NWARNING)).from_address(
            native.pointer_of(data) + native.DATA_OFFSETS["warning"]
        )
    )
    assert warn[2 * int(mujoco.mjtWarning.mjWARN_BADQACC) + 1] == 3


def test_an_mjbatch_steps_as_mujoco_batch_does():
    from mujoco.batch import Batch

    model = load_model()
    ours, theirs = native.MjBatch(model, 3, 2), Batch(model, 3, nthread=2)
    ours.reset(), theirs.reset()
    qvel = ours.component(mujoco.mjtState.mjSTATE_QVEL)
    qvel[:, 0] = [0.1, 0.2, 0.3]
    theirs.qvel[:, 0] = [0.1, 0.2, 0.3]
    ours.step(nstep=20)
    theirs.step(nstep=20)
    np.testing.assert_array_equal(ours.state, theirs.state)
    assert ours.warning.shape == (3, native.NWARNING, 2)
    ours.close()


def test_an_mjbatch_reports_what_mujoco_says():
    with pytest.raises(native.NativeError, match="mjb_output"):
        native.MjBatch(load_model(), 2, 1).output("no_such_field")


def test_a_layout_that_does_not_match_this_build_is_refused(monkeypatch):
    """Offsets off by one field (the first dropped, so every read stays inside the struct)."""
    import ctypes

    real = native._struct

    def shifted(name, made):
        cls = real(name, made)
        if name != "mjData":
            return cls
        return type("Shifted", (ctypes.Structure,), {"_fields_": list(cls._fields_)[1:]})

    monkeypatch.setattr(native, "_struct", shifted)
    offsets, why = native._data_offsets()
    assert offsets is None and "does not match this build" in why
