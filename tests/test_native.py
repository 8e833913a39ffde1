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
    for name in native.DATA_POINTERS:
        if name in ("contact", "efc_force"):  # none here (no constraint active): see the next test
            continue
        assert words[native.DATA_OFFSETS[name] // 8] == getattr(data, name).ctypes.data, name
    ncon = np.ctypeslib.as_array(
        (native.ctypes.c_int32 * 1).from_address(native.pointer_of(data) + native.DATA_OFFSETS["ncon"])
    )
    assert ncon[0] == data.ncon
    data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number = 3
    warn = np.ctypeslib.as_array(
        (native.ctypes.c_int32 * (2 * native.NWARNING)).from_address(
            native.pointer_of(data) + native.DATA_OFFSETS["warning"]
        )
    )
    assert warn[2 * int(mujoco.mjtWarning.mjWARN_BADQACC) + 1] == 3


def test_the_layout_of_mjcontact_is_known_and_matches_live_contacts():
    model = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><geom type='plane' size='1 1 1'/><body pos='0.1 0 0.099'><freejoint/>"
        "<geom type='box' size='.1 .1 .1'/></body></worldbody></mujoco>"
    )
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert data.ncon >= 2

    def field(name):
        return native.ctypes.c_uint64.from_address(native.pointer_of(data) + native.DATA_OFFSETS[name]).value  # noqa: E731

    assert field("efc_force") == data.efc_force.ctypes.data
    base = field("contact")
    size = native.CONTACT_OFFSETS["size"]
    for i in range(data.ncon):
        at = base + i * size
        frame = np.ctypeslib.as_array(
            (native.ctypes.c_double * 9).from_address(at + native.CONTACT_OFFSETS["frame"])
        )
        geom = np.ctypeslib.as_array(
            (native.ctypes.c_int32 * 2).from_address(at + native.CONTACT_OFFSETS["geom"])
        )
        adr = native.ctypes.c_int32.from_address(at + native.CONTACT_OFFSETS["efc_address"]).value
        np.testing.assert_array_equal(frame, data.contact.frame[i])
        np.testing.assert_array_equal(geom, data.contact.geom[i])
        assert adr == data.contact.efc_address[i]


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
    offsets, contact, why = native._data_offsets()
    assert offsets is None and contact is None and "does not match this build" in why


def _header_prototypes() -> dict[str, tuple[str, list[str]]]:
    """mjb_* in the installed wheel's mjbatch.h: name -> (return type, parameter types)."""
    import re
    from pathlib import Path

    header = Path(mujoco.__file__).parent / "include" / "mujoco" / "mjbatch.h"
    text = " ".join(re.sub(r"//[^\n]*", "", header.read_text()).split())
    out = {}
    for ret, name, params in re.findall(r"MJAPI ([\w\s\*]+?)\s*\b(mjb_\w+)\(([^)]*)\);", text):
        types = []
        for param in filter(None, (p.strip() for p in params.split(","))):
            words = param.replace("*", " * ").split()
            types.append(" ".join(w for w in words[:-1] if w != "const"))  # drop the name and consts
        out[name] = (" ".join(w for w in ret.replace("*", " * ").split() if w != "const"), types)
    return out


def _kind(c_type: str) -> str:
    """What a C type is passed as: 'void', 'int', 'char*' or 'pointer'."""
    if c_type.endswith("*"):
        return "char*" if c_type.replace(" ", "") == "char*" else "pointer"
    if c_type in ("int", "void"):
        return c_type
    return "pointer" if c_type == "mjfBatchFunc" else c_type


def _ctypes_kind(t) -> str:
    import ctypes

    if t is None:
        return "void"
    if t is ctypes.c_int:
        return "int"
    if t is ctypes.c_char_p:
        return "char*"
    if t is ctypes.c_void_p or issubclass(t, ctypes._Pointer):
        return "pointer"
    return repr(t)


def test_the_mjbatch_signatures_match_the_header_the_wheel_ships():
    header = _header_prototypes()
    for name, (restype, argtypes) in native._SIGNATURES.items():
        assert name in header, f"{name} is not in mjbatch.h"
        ret, params = header[name]
        assert _ctypes_kind(restype) == _kind(ret), (name, "return", ret)
        assert [_ctypes_kind(a) for a in argtypes] == [_kind(p) for p in params], (name, params)
    # the config struct mjb_makeBatch reads
    assert [f for f, _ in native._Config._fields_] == ["nthread", "persistent"]


def test_the_signature_check_sees_a_wrong_declaration():
    import ctypes

    header = _header_prototypes()
    _, params = header["mjb_step"]
    wrong = [
        ctypes.c_void_p,
        ctypes.c_void_p,
        ctypes.c_int,
        ctypes.c_void_p,
        ctypes.c_int,
    ]  # nstep as a pointer
    assert [_ctypes_kind(a) for a in wrong] != [_kind(p) for p in params]
