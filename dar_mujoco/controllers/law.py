"""The compiled law API: a control law as one class, run compiled everywhere a built-in runs.

The public face is dar_mujoco.law (documented in docs/laws.md); the built-in laws (pd,
computed-torque, dsc, rbfn-dsc) are written on it, each in its own module. A law declares

- `Settings`: a frozen dataclass of its settings. Each field is read from the scenario: a field
  named like a key of `[controller]` (kp, kd, lam, ...: controller_settings.ControllerSettings)
  takes that key's value, the others come from `[controller.params]` (a plugin's own table),
  else the field's default. Fields are numbers, booleans, `per_joint(...)` (one value or one a
  joint) or `choice(...)` (a string among some, given to the step as its index);
- `state`: its named per-simulation state arrays, name -> shape, zero at the start (override
  `initial_state` for other values); `log`: the names of those logged at every log row, with
  their units (they lead the state vector, in that order); `finals`: metrics.json keys taken
  from scalar state fields at the run's end;
- `step`: a numba function step(settings, state, ref, q, dq, model, out) -> int, its settings,
  state and reference row records of named fields (dar_mujoco.core.laws), compiled by the
  framework into a C entry that the closed loop calls by its address.

Its Python side (`settings_layout`, `settings_vector`, `state_layout`, `initial_state`,
`on_reset`) runs once per run; nothing of it runs at a step.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import inspect
import math
import os
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numba import njit
from numba.core.dispatcher import Dispatcher

from ..controller_settings import ControllerSettings
from ..core.laws import compile_entry, entry_key, law_call, reference_rows
from ..core.layouts import IO, JOINTS, REF, J, Layout
from ..core.loop import loop_io
from ..errors import DarError, short_error, user_traceback
from ..params import RobotParams, _per_link
from ..robot.rows import model_rows
from .base import reference_grasp_force
from .registry import ControllerError

if TYPE_CHECKING:
    from ..loop.reference import RefSample

SIGNATURE = "step(settings, state, ref, q, dq, model, out) -> int"
_SECTION_KEYS = frozenset(f.name for f in dataclasses.fields(ControllerSettings)) - {"params"}


def per_joint(default: float | tuple | None = None):
    """A settings field with one value a joint (the robot's joint count of them; one number, or
    a list of equal numbers, sets all)."""
    meta = {"per_joint": True}
    if default is None:
        return dataclasses.field(metadata=meta)
    return dataclasses.field(default=_joints("default", default), metadata=meta)


def choice(options: tuple[str, ...], default: str | None = None):
    """A settings field that is one of `options` (strings); the step sees its index."""
    meta = {"choices": tuple(options)}
    if default is None:
        return dataclasses.field(metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _joints(name: str, value: Any, joints: int = JOINTS) -> tuple[float, ...]:
    """One value a joint (the parameters' per-link rule, at `joints`)."""
    return _per_link(name, value, joints, "joint")


def settings_layout(settings_class: type, **derived: tuple) -> Layout:
    """The layout of a Settings dataclass (a per_joint field (J,), every other field one float),
    then the `derived` fields (name -> shape, J for the joint count) its law fills in
    settings_vector; at the paper robot's joint count until a run binds it (for_joints)."""
    shapes = {f.name: (J,) if f.metadata.get("per_joint") else () for f in dataclasses.fields(settings_class)}
    return Layout("settings", {**shapes, **derived}, JOINTS)


def settings_values(config: Any) -> dict[str, Any]:
    """A Settings instance's fields as the floats its layout holds (choices as their index)."""
    out = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if "choices" in f.metadata:
            value = f.metadata["choices"].index(value)
        out[f.name] = np.asarray(value, dtype=float)
    return out


def state_layout(state: dict[str, tuple], log: dict[str, str]) -> Layout:
    """The state vector's layout: the logged fields first (in `log`'s order), then the rest (a
    shape may hold J, the robot's joint count; bound by a run: for_joints)."""
    order = [*log, *(k for k in state if k not in log)]
    return Layout("state", {key: tuple(state[key]) for key in order}, JOINTS)


@dataclasses.dataclass(frozen=True)
class NoSettings:
    """The settings of a law that has none."""


class BoundLaw:
    """A law bound to one run of n simulations: its C entry's address, its settings vector (of
    settings_layout), the nominal model's rows (n, MODEL size: core.laws), its state rows (n,
    layout.size) and how many leading floats of a state row a log row ends with. The plants and
    the compiled segment consume it. `keep` holds what the model rows point at (a MuJoCo
    nominal model's data)."""

    def __init__(
        self,
        compile_entry: Callable,
        settings,
        settings_layout: Layout,
        models,
        layout: Layout,
        n: int,
        logged: int,
        keep: Any = None,
    ):
        self._compile, self._entry = compile_entry, None  # compiled (or loaded) at load or first use
        self.settings = np.ascontiguousarray(settings, dtype=float)
        self.settings_layout, self.joints = settings_layout, layout.joints
        self.models, self._keep = np.ascontiguousarray(models, dtype=float), keep
        self.layout, self.logged = layout, logged
        self.state = np.zeros((n, layout.size))

    @property
    def address(self) -> int:
        """The C entry's address (its step compiled, or loaded from numba's cache, when first asked)."""
        if self._entry is None:
            self._entry = self._compile()
        return self._entry.address

    def view(self, name: str) -> np.ndarray:
        """State field `name` of every simulation, (n, *shape), a view."""
        return self.layout.view(self.state, name)

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays the compiled segment's context takes (layouts.CONTEXT)."""
        return {"settings": self.settings, "model": self.models, "state": self.state}

    def load(self) -> None:
        """Compile (or load) the law's C entry and law_call for these arrays' types (a call on
        no simulation: no effect); the driver's load, timed as the run's load_time_s."""
        none, n = np.zeros((0, self.joints)), self.joints
        law_call(
            self.address, self.settings, np.zeros((0, self.layout.size)),
            np.zeros((1, REF.for_joints(n).size)), 0, none, none, self.models[:0], none,
            np.zeros((0, IO.for_joints(n).size)), none,
        )  # fmt: skip

    def step(self, q, dq, rows, j, u, io, ctrl) -> int:
        """One call of the law for measured q, dq (n, joints) at reference row j of rows: the
        command into u, the actuator's output into ctrl (n, joints); a Stop code."""
        return law_call(self.address, self.settings, self.state, rows, j, q, dq, self.models, u, io, ctrl)


_ENTRIES: dict[tuple, Any] = {}  # (step, settings record, state record, joints) -> its compiled C entry


def _where(obj: Any) -> str:
    """file:line of a function or class, for messages."""
    try:
        target = getattr(obj, "py_func", obj)
        lines, start = inspect.getsourcelines(target)
        at = start + next((k for k, line in enumerate(lines) if line.lstrip().startswith("def ")), 0)
        return f"{os.path.relpath(inspect.getsourcefile(target))}:{at}"  # the def, past its decorators
    except (OSError, TypeError, ValueError):
        return getattr(obj, "__qualname__", repr(obj))


def _check_arity(owner: type, step: Any) -> None:
    """ControllerError unless the step takes the signature's seven arguments."""
    params = list(inspect.signature(step.py_func).parameters)
    if len(params) != len(SIGNATURE.split(",")):
        raise ControllerError(
            f"controller {owner.name or owner.__qualname__}: its step ({_where(step)}) takes {len(params)} "
            f"arguments ({', '.join(params)}); a step is {SIGNATURE}"
        )


def _compiled(owner: type, step: Any, settings: np.dtype, state: np.dtype, joints: int):
    """The C entry of `owner`'s step for these records (its settings' and state's) at `joints`
    joints, compiled once per process (and cached on disk by numba)."""
    key = (step, settings, state, joints)
    label = owner.name or owner.__qualname__
    if key not in _ENTRIES:
        qualname = f"{owner.__qualname__}.entry_{entry_key(settings, state, joints)}"
        try:
            _ENTRIES[key] = compile_entry(step, settings, state, qualname, joints)
        except Exception as exc:  # noqa: BLE001 (numba's typing and lowering errors have no common base)
            first = " ".join(str(exc).split("\n\n")[0].split())
            raise ControllerError(
                f"controller {label}: its step ({_where(step)}) does not compile as {SIGNATURE}: "
                f"{type(exc).__name__}: {first[:300]}"
            ) from None
    return _ENTRIES[key]


class Law:
    """A compiled control law (see the module docstring): the built-ins and a plugin's alike.

    The loop drives it through the Controller protocol (reset, compute, extras) from Python
    and calls its step compiled: in dar run and dar compare, in a batch, a sweep (local or
    Ray), dar tune and the native vector environment.
    """

    name: ClassVar[str] = ""
    Settings: ClassVar[type] = NoSettings
    state: ClassVar[dict[str, tuple[int, ...]]] = {}
    log: ClassVar[dict[str, str]] = {}
    finals: ClassVar[dict[str, str]] = {}
    # the [controller] keys the law reads outside its Settings (dar tune refuses a --param it
    # does not read): grasp_margin, where the law uses the reference's grasp forces
    also_reads: ClassVar[tuple[str, ...]] = ()
    # whether [controller.params] feeds Settings (a plugin's own table); the built-in laws
    # read [controller] alone and leave [controller.params] to plugins
    reads_params: ClassVar[bool] = True
    step: ClassVar[Any] = None

    def __init__(self) -> None:
        self._ready = False
        self.law: BoundLaw | None = None

    # -- what the framework reads --------------------------------------------------------------

    @property
    def reads(self) -> tuple[str, ...]:
        """The [controller] keys the law reads (its Settings fields named so, and also_reads),
        with "params" where [controller.params] feeds it."""
        fields = [f.name for f in dataclasses.fields(type(self).Settings)]
        keys = [f for f in fields if f in _SECTION_KEYS] + list(type(self).also_reads)
        if type(self).reads_params and any(f not in _SECTION_KEYS for f in fields):
            keys.append("params")
        return tuple(dict.fromkeys(keys))

    @classmethod
    def compiled_step(cls):
        """The step as a numba dispatcher (a plain function is compiled with njit, cached)."""
        step = cls.__dict__.get("step", cls.step)
        if isinstance(step, staticmethod):
            step = step.__func__
        if step is None:
            raise ControllerError(f"controller {cls.name or cls.__qualname__}: its class sets no `step`")
        if not isinstance(step, Dispatcher):
            if not callable(step):
                raise ControllerError(
                    f"controller {cls.name or cls.__qualname__}: its `step` is not a function"
                )
            step = compiled(step)
        return step

    # -- hooks a law may override (Python, once per run) ---------------------------------------

    def settings_layout(self, config: Any) -> Layout:
        """The settings record's layout: the Settings fields (settings_layout); override to add
        fields derived from them (a shape may depend on the settings)."""
        return settings_layout(type(config))

    def settings_vector(self, config: Any) -> np.ndarray:
        """The settings vector the step reads as its record: the Settings fields (override to
        fill the fields settings_layout adds)."""
        layout = self.settings_layout(config).for_joints(self.joints)
        return layout.fill(layout.zeros(), **settings_values(config))

    def state_layout(self, config: Any) -> Layout:
        """The state's layout (override where a shape depends on the settings)."""
        return state_layout(type(self).state, type(self).log)

    def initial_state(self, state: np.ndarray) -> None:
        """Set the state rows (n, size) before the first step (they start at zero)."""

    def on_reset(self) -> None:
        """Checks and set-up after the run's settings are known (self.config, self.settings)."""

    # -- the Controller protocol ---------------------------------------------------------------

    def reset(
        self,
        *,
        n: int,
        nominal: RobotParams,
        settings: ControllerSettings,
        control_period: float,
        q0: np.ndarray,
        dq0: np.ndarray,
        reference: Callable[[float | np.ndarray], RefSample],
        duration: float,
        rng: np.random.Generator,
        params: dict[str, Any] | None = None,
    ) -> None:
        """Start a run of n simulations (see controllers.base.Controller.reset): the law's
        Settings from the scenario's [controller] (and [controller.params]), its state, its
        compiled step. What a plugin's hooks raise becomes a PluginError in the loop's
        reset_controller, as for any controller's reset."""
        label = self.name or type(self).__qualname__
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ControllerError(f"{label}: n must be an integer >= 1, got {n!r}")
        if not (np.isfinite(control_period) and control_period > 0):
            raise ControllerError(f"{label}: control_period must be > 0, got {control_period!r}")
        if not (np.isfinite(duration) and duration >= 0):
            raise ControllerError(f"{label}: duration must be >= 0, got {duration!r}")
        self.n, self.nominal, self.settings = int(n), nominal, settings
        self.joints = nominal.robot.dof
        self.control_period, self.reference, self.duration, self.rng = (
            float(control_period),
            reference,
            float(duration),
            rng,
        )
        self.q0, self.dq0 = self._rows("q0", q0), self._rows("dq0", dq0)
        self.config = self._config(settings, params or {})
        self.on_reset()
        layout = self.state_layout(self.config).for_joints(self.joints)
        settings_layout = self.settings_layout(self.config).for_joints(self.joints)
        logged = sum(layout.widths[key] for key in type(self).log)
        vector = np.asarray(self.settings_vector(self.config), dtype=float)
        if vector.shape != (settings_layout.size,):
            raise ControllerError(
                f"controller {label}: its settings_vector has shape {vector.shape}, its settings_layout "
                f"({settings_layout.size},)"
            )
        step, owner = type(self).compiled_step(), type(self)
        _check_arity(owner, step)  # a wrong signature is bad input, before anything runs
        entry = functools.partial(_compiled, owner, step, settings_layout.dtype, layout.dtype, self.joints)
        models, keep = nominal_rows(nominal, self.n)
        self.law = BoundLaw(entry, vector, settings_layout, models, layout, self.n, logged, keep)
        self.initial_state(self.law.state)
        self._ready = True

    def _config(self, section: ControllerSettings, params: dict[str, Any]) -> Any:
        """The law's Settings from [controller] and [controller.params] (see the module)."""
        cls, label = type(self).Settings, self.name or type(self).__qualname__
        fields = {f.name: f for f in dataclasses.fields(cls)}
        if type(self).reads_params:
            unknown = [key for key in params if key not in fields]
            if unknown:
                close = difflib.get_close_matches(unknown[0], list(fields), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                known = ", ".join(fields) or "none"
                raise ControllerError(
                    f"controller {label}: controller.params.{unknown[0]} is not one of its settings{hint}; "
                    f"its settings: {known}"
                )
        values: dict[str, Any] = {}
        for name, f in fields.items():
            if type(self).reads_params and name in params:
                values[name], where = params[name], f"controller.params.{name}"
            elif name in _SECTION_KEYS:
                values[name], where = getattr(section, name), f"controller.{name}"
            else:
                continue
            try:
                values[name] = _coerced(f, values[name], where, self.joints)
            except ValueError as exc:
                raise ControllerError(f"controller {label}: {exc}") from None
        for name, f in fields.items():  # a per_joint default at the robot's joint count
            if name not in values and f.metadata.get("per_joint") and f.default is not dataclasses.MISSING:
                values[name] = _joints(f"{label}.{name}", f.default, self.joints)
        try:
            return cls(**values)
        except (TypeError, ValueError) as exc:
            raise ControllerError(f"controller {label}: settings: {short_error(exc, named=False)}") from None

    def reference_rows(self, ref: RefSample) -> np.ndarray:
        """The law's reference rows (..., REF.size) of a RefSample, F_ref on the nominal model."""
        force = reference_grasp_force(ref, self.nominal, margin=self.settings.grasp_margin)
        return reference_rows(ref, force)

    def compute(self, t: float, q: np.ndarray, dq: np.ndarray, ref: RefSample) -> np.ndarray:
        """The command u (n, joints), N m, from the measured q, dq (n, joints) at reference ref:
        one call of the compiled step per simulation (what the loop does at a step)."""
        if not self._ready or self.law is None:
            raise ControllerError(f"{self.name}: compute called before reset")
        q, dq = self._rows("q", q), self._rows("dq", dq)
        u = np.empty((self.n, self.joints))
        rows = np.atleast_2d(self.reference_rows(ref))
        io, applied = loop_io(self.n, joints=self.joints), np.empty((self.n, self.joints))
        self.law.step(np.ascontiguousarray(q), np.ascontiguousarray(dq), rows, 0, u, io, applied)
        return u

    def extras(self) -> dict[str, np.ndarray]:
        """Copies of the logged state fields after the last call, (n, *shape) each."""
        if self.law is None:
            return {}
        return {key: self.law.view(key).copy() for key in type(self).log}

    def _rows(self, what: str, x: Any) -> np.ndarray:
        arr = np.asarray(x, dtype=float)
        if arr.shape != (self.n, self.joints):
            raise ControllerError(
                f"{self.name}: {what} must have shape ({self.n}, {self.joints}), got {arr.shape}"
            )
        return arr

    @classmethod
    def where(cls) -> str:
        """file:line of the law's step, for messages."""
        return _where(cls.compiled_step())

    def diagnose(self, sim: int, q: np.ndarray, dq: np.ndarray, ref_row: np.ndarray) -> tuple[str, str]:
        """What the step raised for simulation sim, found by running its Python source on a copy
        of its state at q, dq and the reference row: (one line, traceback); a line that says
        so where the Python run raises nothing."""
        step, law = type(self).compiled_step(), self.law
        settings, state = (
            law.settings_layout.record(law.settings.copy()),
            law.layout.record(law.state[sim].copy()),
        )
        out = np.zeros(law.joints)
        model = law.models[sim].copy()
        try:
            ref = REF.for_joints(law.joints).record(ref_row.copy())
            step.py_func(settings, state, ref, q.copy(), dq.copy(), model, out)
        except Exception as exc:  # noqa: BLE001 (the plugin's own error, reported as such)
            return f"the controller's step raised {short_error(exc)}", user_traceback(exc)
        return f"the controller's compiled step ({_where(step)}) raised", ""


def nominal_rows(nominal: RobotParams, n: int) -> tuple[np.ndarray, Any]:
    """The model rows (n, MODEL size) of n simulations' nominal model and what they point at
    (dar_mujoco.robot.rows: the paper's formulas for its shape, else the robot's MJCF in MuJoCo,
    an MjData a simulation); a model that cannot be built is the controller's error."""
    try:
        return model_rows([nominal] * n)
    except DarError as exc:
        raise ControllerError(f"the nominal model of robot {nominal.robot.name!r}: {exc}") from None


def compiled(function: Callable) -> Dispatcher:
    """A step (or a helper of one) compiled by numba (njit), cached beside its file where it has
    one (a notebook cell's or exec's function compiles uncached, once a process)."""
    return njit(cache=_has_file(function))(function)


def log_width(controller: Any, joints: int = JOINTS) -> int:
    """The floats of a log row the controller's law adds (its `log` fields, as its `state`
    declares them, at `joints` joints; 0 for a Python controller): for planning a log's size
    before a run."""
    if not isinstance(controller, Law):
        return 0
    layout = state_layout(type(controller).state, type(controller).log).for_joints(joints)
    return sum(layout.widths[key] for key in type(controller).log)


def _has_file(function: Callable) -> bool:
    """Whether a function's source is a file numba can cache beside (not a notebook cell or exec)."""
    name = getattr(getattr(function, "__code__", None), "co_filename", "")
    return bool(name) and os.path.isfile(name)


def _coerced(f: dataclasses.Field, value: Any, where: str, joints: int) -> Any:
    """A settings value as its field takes it (ValueError with one line otherwise)."""
    if f.metadata.get("per_joint"):
        return _joints(where, value, joints)
    if "choices" in f.metadata:
        if value not in f.metadata["choices"]:
            raise ValueError(f"{where}: must be one of {', '.join(f.metadata['choices'])}, got {value!r}")
        return value
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float, np.integer, np.floating)):
        if not math.isfinite(float(value)):
            raise ValueError(f"{where}: must be finite, got {value!r}")
        return value
    raise ValueError(f"{where}: expected a number, a boolean or a choice, got {value!r}")
