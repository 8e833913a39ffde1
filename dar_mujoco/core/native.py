"""MuJoCo's C library for compiled code: libmujoco through ctypes, mjData's layout, mjBatch.

The compiled segment (dar_mujoco.core.segment) calls MuJoCo's C functions themselves, without Python in
between:

- `LIB` is the libmujoco the mujoco package loaded (the same library, so the same globals), and
  `MJ_STEP` the address of its mj_step, which numba code calls through `call2`.
- `DATA_OFFSETS` are the byte offsets of the mjData fields those loops read and write (qpos,
  ctrl, warning, ...), computed from the struct declarations mujoco ships
  (mujoco.introspect) and checked against a live MjData: each pointer field must hold the
  address of the array the Python binding shows. If that check fails (another build, another
  layout), the offsets are None and `problem()` says why.
- `MjBatch` drives mujoco 4's batch engine (mjbatch.h) through its C API: the same engine as
  mujoco.batch.Batch, plus mjb_apply, which runs a C function on each simulation on the batch's
  threads. The Python class does not expose mjb_apply; the closed loop needs it so that the
  control law runs beside each simulation's physics, in parallel, instead of serially between
  the batch's steps.
"""

from __future__ import annotations

import ctypes
import glob
import os
import weakref

import mujoco
import numpy as np

from ..errors import DarError
from .layouts import CONTACT_FIELDS, DATA_FIELDS, DATA_POINTERS

# for numba code: addresses as pointers, and calls of C functions by address
from .pointers import address, call2, f64_at, i32_at, i64_at, word_at  # noqa: F401

NWARNING = int(mujoco.mjtWarning.mjNWARNING)


class NativeError(DarError):
    """MuJoCo's C library cannot be used the way the compiled loops need, or a batch call failed."""


def _load_library() -> ctypes.CDLL | None:
    """The libmujoco the mujoco package loaded, or None."""
    folder = os.path.dirname(mujoco.__file__)
    for path in sorted(
        glob.glob(os.path.join(folder, "*mujoco*.so*"))
        + glob.glob(os.path.join(folder, "*mujoco*.dylib"))
        + glob.glob(os.path.join(folder, "mujoco*.dll"))
    ):
        if os.path.basename(path).startswith("_"):
            continue
        try:
            lib = ctypes.CDLL(path)
            lib.mj_step  # noqa: B018 (raises AttributeError when it is not MuJoCo)
        except (OSError, AttributeError):
            continue
        return lib
    return None


LIB = _load_library()
MJ_STEP: int | None = None if LIB is None else ctypes.cast(LIB.mj_step, ctypes.c_void_p).value

_SCALARS = {
    "int": ctypes.c_int, "unsigned int": ctypes.c_uint, "mjtNum": ctypes.c_double, "double": ctypes.c_double,
    "float": ctypes.c_float, "mjtSize": ctypes.c_int64, "size_t": ctypes.c_size_t,
    "uintptr_t": ctypes.c_size_t, "mjtBool": ctypes.c_bool, "mjtByte": ctypes.c_ubyte, "char": ctypes.c_char,
    "unsigned char": ctypes.c_ubyte, "int64_t": ctypes.c_int64, "uint64_t": ctypes.c_uint64,
}  # fmt: skip


def _struct(name: str, made: dict):
    """A ctypes Structure of MuJoCo's struct `name`, from mujoco.introspect's declarations."""
    from mujoco.introspect import structs
    from mujoco.introspect.ast_nodes import ArrayType, PointerType, ValueType

    def ctype(t):
        if isinstance(t, PointerType):
            return ctypes.c_void_p
        if isinstance(t, ArrayType):
            return ctype(t.inner_type) * int(np.prod(t.extents))
        if isinstance(t, ValueType):
            if t.name in _SCALARS:
                return _SCALARS[t.name]
            return _struct(t.name, made)
        raise TypeError(f"{name}: field type {t!r}")

    if name not in made:
        fields = [(f.name, ctype(f.type)) for f in structs.STRUCTS[name].fields]
        made[name] = type(name, (ctypes.Structure,), {"_fields_": fields})
    return made[name]


def pointer_of(obj) -> int:
    """The C address of an MjModel or MjData (the binding's private `_address`, read here only)."""
    return obj._address


def _data_offsets() -> tuple[dict[str, int] | None, dict[str, int] | None, str | None]:
    """(offsets of DATA_FIELDS in mjData, offsets of CONTACT_FIELDS in mjContact and its
    "size", None), or (None, None, why not)."""
    if LIB is None:
        return None, None, "MuJoCo's shared library was not found beside the mujoco package"
    try:
        made: dict = {}
        layout, contact = _struct("mjData", made), _struct("mjContact", made)
        model = mujoco.MjModel.from_xml_string(  # a motor, and a box resting on a plane: contacts
            "<mujoco><worldbody><geom type='plane' size='1 1 1'/>"
            "<body><joint name='j'/><geom size='0.01' contype='0' conaffinity='0'/></body>"
            "<body pos='0 0 0.099'><freejoint/><geom type='box' size='.1 .1 .1'/></body></worldbody>"
            "<actuator><motor joint='j'/></actuator></mujoco>"
        )
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        raw = ctypes.cast(pointer_of(data), ctypes.POINTER(layout)).contents
    except Exception as exc:  # noqa: BLE001 (any failure means: not this way)
        why = f"{type(exc).__name__}: {exc}"
        return None, None, f"mjData's layout could not be read from mujoco.introspect ({why})"
    for name in DATA_POINTERS:
        binding = data.contact.frame if name == "contact" else getattr(data, name)
        if getattr(raw, name) != (binding.ctypes.data - (contact.frame.offset if name == "contact" else 0)):
            return (
                None,
                None,
                f"mjData's layout from mujoco.introspect does not match this build (field {name})",
            )
    data.warning[1].number = 12345
    if raw.warning[1].number != 12345 or ctypes.sizeof(ctypes.c_double) != data.qpos.itemsize:
        return None, None, "mjData's layout from mujoco.introspect does not match this build (field warning)"
    if raw.ncon != data.ncon or data.ncon < 2:
        return None, None, "mjData's layout from mujoco.introspect does not match this build (field ncon)"
    first = ctypes.cast(raw.contact, ctypes.POINTER(contact))
    for i in range(data.ncon):
        c = first[i]
        if list(c.frame) != list(data.contact.frame[i]) or list(c.geom) != list(data.contact.geom[i]):
            return None, None, "mjContact's layout from mujoco.introspect does not match this build"
        if c.efc_address != data.contact.efc_address[i] or list(c.pos) != list(data.contact.pos[i]):
            return None, None, "mjContact's layout from mujoco.introspect does not match this build"
    offsets = {name: getattr(layout, name).offset for name in DATA_FIELDS}
    contact_offsets = {name: getattr(contact, name).offset for name in CONTACT_FIELDS}
    contact_offsets["size"] = ctypes.sizeof(contact)
    return offsets, contact_offsets, None


DATA_OFFSETS, CONTACT_OFFSETS, _WHY = _data_offsets()
# the same offsets in DATA_FIELDS order, as the compiled code takes them (None where unknown)
DATA_OFFSET_VECTOR = (
    None if DATA_OFFSETS is None else np.array([DATA_OFFSETS[f] for f in DATA_FIELDS], dtype=np.int64)
)


def problem() -> str | None:
    """Why the compiled segment cannot run on this mujoco build, or None when it can."""
    return _WHY


# -- mjBatch through its C API -------------------------------------------------------------------


class _Config(ctypes.Structure):
    _fields_ = [("nthread", ctypes.c_int), ("persistent", ctypes.c_bool)]


_VP, _INT = ctypes.c_void_p, ctypes.c_int
_SIGNATURES = {
    "mjb_makeBatch": (_VP, [_VP, _INT, ctypes.POINTER(_Config), ctypes.c_char_p, _INT]),
    "mjb_deleteBatch": (None, [_VP]),
    "mjb_nstate": (_INT, [_VP]),
    "mjb_state": (_VP, [_VP]),
    "mjb_stateComponent": (_VP, [_VP, _INT, ctypes.POINTER(_INT)]),
    "mjb_warning": (_VP, [_VP]),
    "mjb_step": (_INT, [_VP, _VP, _INT, _INT, _INT]),
    "mjb_forward": (_INT, [_VP, _VP, _INT, _INT]),
    "mjb_reset": (_INT, [_VP, _VP, _INT, _VP, _INT]),
    "mjb_status": (_VP, [_VP]),
    "mjb_error": (ctypes.c_char_p, [_VP, _INT]),
    "mjb_output": (_VP, [_VP, ctypes.c_char_p, ctypes.POINTER(_INT), ctypes.POINTER(_INT)]),
    "mjb_setModels": (None, [_VP, _VP]),
    "mjb_apply": (_INT, [_VP, _VP, _INT, _VP, _VP, _INT]),
    "mjb_getData": (None, [_VP, _INT, _VP]),
}


def _functions():
    for name, (restype, argtypes) in _SIGNATURES.items():
        fn = getattr(LIB, name)
        fn.restype, fn.argtypes = restype, argtypes
    return LIB


def _view(at: int, shape: tuple[int, ...], ctype) -> np.ndarray:
    return np.ctypeslib.as_array(ctypes.cast(at, ctypes.POINTER(ctype)), shape=shape)


class MjBatch:
    """nsim simulations of `model` on `nthread` threads (the caller's included), one MjData per
    thread, each simulation its mjSTATE_INTEGRATION row of `state`. See mjbatch.h."""

    def __init__(self, model: mujoco.MjModel, nsim: int, nthread: int):
        if problem() is not None:
            raise NativeError(f"a compiled batch cannot run here: {problem()}")
        lib = self._lib = _functions()
        error = ctypes.create_string_buffer(1000)
        ptr = lib.mjb_makeBatch(pointer_of(model), nsim, ctypes.byref(_Config(nthread, False)), error, 1000)
        if not ptr:
            raise NativeError(f"mjb_makeBatch: {error.value.decode(errors='replace')}")
        self._ptr, self.nsim, self._model = ptr, nsim, model
        self._finalizer = weakref.finalize(self, lib.mjb_deleteBatch, ptr)
        self.state = _view(lib.mjb_state(ptr), (nsim, lib.mjb_nstate(ptr)), ctypes.c_double)
        self.warning = _view(lib.mjb_warning(ptr), (nsim, NWARNING, 2), ctypes.c_int32)
        self._status = _view(lib.mjb_status(ptr), (nsim,), ctypes.c_int)
        self._models = None

    def close(self) -> None:
        self._finalizer()

    def component(self, bit: mujoco.mjtState) -> np.ndarray:
        """The (nsim, size) view of one state component (an mjtState bit) of the rows."""
        size = _INT()
        start = self._lib.mjb_stateComponent(self._ptr, int(bit), ctypes.byref(size))
        offset = (start - self.state.ctypes.data) // self.state.itemsize
        return self.state[:, offset : offset + size.value]

    def output(self, name: str) -> np.ndarray:
        """The (nsim, size) float64 copy of an mjData field, refreshed after every call."""
        size, elem = _INT(), _INT()
        ptr = self._lib.mjb_output(self._ptr, name.encode(), ctypes.byref(size), ctypes.byref(elem))
        if not ptr or elem.value != 8:
            raise NativeError(f"mjb_output: {name} cannot be a float64 output")
        return _view(ptr, (self.nsim, size.value), ctypes.c_double)

    def set_models(self, models: list[mujoco.MjModel]) -> None:
        """Simulation i on models[i] (kept alive here)."""
        self._models = list(models)
        self._model_ptrs = (ctypes.c_void_p * self.nsim)(*[pointer_of(m) for m in self._models])
        self._lib.mjb_setModels(self._ptr, self._model_ptrs)

    def _ids(self, ids: np.ndarray | None):
        if ids is None:
            return None, 0, None
        ids = np.ascontiguousarray(ids, dtype=np.int32)
        return ids.ctypes.data, ids.size, ids

    def _check(self, nfail: int, ids: np.ndarray | None) -> None:
        if nfail:
            sims = np.arange(self.nsim) if ids is None else ids
            bad = sims[self._status[sims] != 0]
            sim = int(bad[0]) if bad.size else -1
            text = self._lib.mjb_error(self._ptr, sim).decode(errors="replace") if sim >= 0 else ""
            raise NativeError(f"MuJoCo raised in {nfail} simulations (simulation {sim}: {text})")

    def reset(self, stage: int = 0) -> None:
        self._check(self._lib.mjb_reset(self._ptr, None, 0, None, stage), None)

    def forward(self, stage: int = int(mujoco.mjtStage.mjSTAGE_ACC)) -> None:
        self._check(self._lib.mjb_forward(self._ptr, None, 0, stage), None)

    def step(self, ids: np.ndarray | None = None, nstep: int = 1) -> None:
        ptr, count, keep = self._ids(ids)
        self._check(self._lib.mjb_step(self._ptr, ptr, count, nstep, 0), keep)

    def get_data(self, sim: int, data: mujoco.MjData) -> None:
        """Simulation sim's state into data (of the batch's sizes)."""
        self._lib.mjb_getData(self._ptr, sim, pointer_of(data))

    def apply(self, ids: np.ndarray | None, function: int, arg: int) -> dict[int, str]:
        """Run the C function void f(const mjModel*, mjData*, int sim, void* arg) at address
        `function` on the simulations ids (None: all) on the batch's threads, and save their
        state. Returns {simulation: MuJoCo's error} for those in which MuJoCo raised."""
        ptr, count, keep = self._ids(ids)
        if not self._lib.mjb_apply(self._ptr, ptr, count, function, arg, 1):
            return {}
        sims = np.arange(self.nsim) if keep is None else keep
        return {
            int(i): self._lib.mjb_error(self._ptr, int(i)).decode(errors="replace")
            for i in sims[self._status[sims] != 0]
        }
