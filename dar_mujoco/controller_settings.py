"""The controllers' settings: the scenario's [controller] section (Table 1 plus documented choices).

Per-joint gains accept one number (every joint) or one per joint of the robot (joints 1..4 of
planar-2x2) and are stored as tuples of floats, one per joint (`for_joints`). Everything the
paper never gives (the filter constant, the network's layout, the boundary layer) has a default
chosen and documented here; see ERRATA.md.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np

from .errors import ParamsError
from .params import _per_link, _scalar


class Switching(IntEnum):
    """sw(s) of the sliding-mode term: sign(s), sat(s/phi), tanh(s/phi)."""

    SIGN = 0
    SAT = 1
    TANH = 2


class RbfnVariant(IntEnum):
    """RBFN-DSC's readings of eq. 34/35 (docs/errata.md, "Eq. 34/35"): PRINTED both as printed
    (no stability argument covers it), MINV reading A (the update carries M^-1), DELTA reading B
    (the network estimates M^-1 K)."""

    PRINTED = 0
    DELTA = 1
    MINV = 2


# Old names of RBFN variants, still accepted (with a deprecation note): old -> new.
RBFN_VARIANT_ALIASES = {"paper": "printed"}


PER_JOINT_FIELDS = ("lam", "c1", "c2", "c3", "kp", "kd")
SWITCHING = tuple(kind.name.lower() for kind in Switching)
RBF_CENTERS = ("reference", "random")
RBFN_VARIANTS = tuple(variant.name.lower() for variant in RbfnVariant)
_CHOICES = {"switching": SWITCHING, "rbf_centers": RBF_CENTERS, "rbfn_variant": RBFN_VARIANTS}
_FLAGS = ("squeeze_projection", "rbfn_grasp_feedforward", "rbf_normalized")
_INTEGERS = ("rbf_neurons",)
_POSITIVE = ("lam", "c1", "c3", "filter_tau", "boundary_layer", "rbf_width", "grasp_margin")
_NON_NEGATIVE = ("c2", "kp", "kd", "rbf_sigma", "rbf_gamma")

Gains = tuple[float, float, float, float]
_LOG = logging.getLogger("dar_mujoco")


_noted: set[str] = set()


def _deprecated_variant(old: str) -> str:
    """The variant an old name stands for; says so once per process."""
    new = RBFN_VARIANT_ALIASES[old]
    if old not in _noted:
        _noted.add(old)
        _LOG.warning("note: rbfn_variant %r is deprecated; it is %r (eq. 34 and 35 as printed)", old, new)
    return new


@dataclass(frozen=True)
class ControllerSettings:
    """Gains and design choices of the built-in controllers (SI units; Table 1 defaults).

    DSC and RBFN-DSC (eq. 16-35): lam, c1, c2, c3, filter_tau, switching, boundary_layer.
    RBFN-DSC only: rbf_* and rbfn_variant: "printed" (eq. 34 and 35 as printed, the default: what
    the paper states and its figures claim; its Lyapunov argument weights the surface by M:
    docs/errata.md, dar_mujoco.loop.stability), "minv" (reading A
    of ERRATA: the printed law, the update W_dot = Gamma (h s^T M^-1 - varsigma |s| W)), "delta"
    (reading B: the network estimates delta = M^-1 K); "paper" is a deprecated alias of
    "printed". pd / computed-torque: kp, kd.
    Grasp: grasp_margin multiplies eq. 8/10's squeeze (1 = exactly on the friction cone);
    squeeze_projection removes the feedback's component along the squeeze direction while
    grasped; rbfn_grasp_feedforward adds the nominal grasp feed-forward to RBFN-DSC.
    """

    lam: Gains = (15.0, 15.0, 15.0, 15.0)  # lambda of eq. 21, 1/s
    c1: Gains = (122.0, 122.0, 122.0, 122.0)  # eq. 23, 1/s
    c2: Gains = (122.0, 122.0, 122.0, 122.0)  # switching gain of eq. 27, rad/s^2
    c3: Gains = (152.0, 152.0, 152.0, 152.0)  # eq. 27, 1/s
    filter_tau: float = 1e-3  # tau of the first-order filter eq. 20, s (not in the paper)
    switching: str = "sign"  # sign(s), sat(s/phi) or tanh(s/phi)
    boundary_layer: float = 0.05  # phi of sat/tanh, rad/s
    kp: Gains = (400.0, 400.0, 400.0, 400.0)  # pd / computed-torque: N m/rad or 1/s^2
    kd: Gains = (40.0, 40.0, 40.0, 40.0)  # pd / computed-torque: N m s/rad or 1/s
    rbf_neurons: int = 25
    rbf_centers: str = "reference"  # along (q_ref, dq_ref) in time, or uniform in its bounding box
    rbf_width: float = 1.0  # b_i of eq. 33, the same for every neuron
    rbf_normalized: bool = True  # eq. 33's normalised Gaussians (sum h = 1), or plain exp(-D/b^2)
    rbf_sigma: float = 0.01  # varsigma of eq. 34
    rbf_gamma: float = 30.0  # Gamma = gamma I of eq. 34 (Table 1's diag(30, ...))
    rbfn_variant: str = "printed"
    grasp_margin: float = 1.0  # kappa
    squeeze_projection: bool = False
    rbfn_grasp_feedforward: bool = False
    # [controller.params]: a plugin controller's own settings, handed to its reset as `params`
    # and validated by the plugin alone; the built-ins ignore them. Stored as sorted (key,
    # value) pairs, arrays as tuples, so that settings stay hashable.
    params: tuple[tuple[str, Any], ...] = ()

    def for_joints(self, joints: int) -> ControllerSettings:
        """These settings for a robot of `joints` joints: each per-joint gain one per joint (a
        list of equal gains counts as one gain); ParamsError where a list has another length."""
        values = {name: _per_link(name, getattr(self, name), joints, "joint") for name in PER_JOINT_FIELDS}
        if all(values[name] == getattr(self, name) for name in PER_JOINT_FIELDS):
            return self
        return dataclasses.replace(self, **values)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            name, value = f.name, getattr(self, f.name)
            if name == "params":
                value = _frozen_params(value)
            elif name in PER_JOINT_FIELDS:
                value = _per_link(name, value, None, "joint")
            elif name in _CHOICES:
                if name == "rbfn_variant" and value in RBFN_VARIANT_ALIASES:
                    value = _deprecated_variant(value)
                if not isinstance(value, str) or value not in _CHOICES[name]:
                    raise ParamsError(f"{name}: must be one of {', '.join(_CHOICES[name])}, got {value!r}")
            elif name in _FLAGS:
                if not isinstance(value, (bool, np.bool_)):
                    raise ParamsError(f"{name}: must be true or false, got {value!r}")
                value = bool(value)
            elif name in _INTEGERS:
                if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                    raise ParamsError(f"{name}: must be an integer >= 1, got {value!r}")
                value = int(value)
            else:
                value = _scalar(name, value)
            object.__setattr__(self, name, value)
        self._validate()

    def _validate(self) -> None:
        for name in dict.fromkeys([*PER_JOINT_FIELDS, *_POSITIVE, *_NON_NEGATIVE]):
            if not np.all(np.isfinite(np.atleast_1d(getattr(self, name)))):
                raise ParamsError(f"{name}: must be finite, got {getattr(self, name)!r}")
        for name in _POSITIVE:
            if np.any(np.atleast_1d(getattr(self, name)) <= 0):
                raise ParamsError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        for name in _NON_NEGATIVE:
            if np.any(np.atleast_1d(getattr(self, name)) < 0):
                raise ParamsError(f"{name}: must be >= 0, got {getattr(self, name)!r}")

    def validate_timing(self, control_period: float) -> None:
        """Raise ParamsError if the settings cannot work at this control period (s).

        sat/tanh: inside the boundary layer the discrete sliding dynamics have the gain c2/phi,
        stable only for (c2/phi) dt < 2. The filter: its explicit derivative (alpha - alpha_2f)/tau
        is held for a whole period, which needs tau >= dt/2.
        """
        if not (isinstance(control_period, (int, float, np.number)) and math.isfinite(control_period)):
            raise ParamsError(f"control_period: must be a finite number, got {control_period!r}")
        if control_period <= 0:
            raise ParamsError(f"control_period: must be > 0, got {control_period!r}")
        if self.switching in ("sat", "tanh"):
            gain = max(self.c2) / self.boundary_layer * control_period
            if gain >= 2:
                raise ParamsError(
                    f"boundary_layer: (c2/φ)·dt = {gain:.4g} must be < 2 for {self.switching} switching "
                    f"(c2 = {max(self.c2):g}, φ = {self.boundary_layer:g}, dt = {control_period:g} s); "
                    "widen the boundary layer or shorten the control period"
                )
        if self.filter_tau < control_period / 2:
            raise ParamsError(
                f"filter_tau: {self.filter_tau:g} s must be >= control_period/2 = {control_period / 2:g} s"
            )

    def replace(self, **changes: Any) -> ControllerSettings:
        """A copy with some fields changed (validated again)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ParamsError(f"unknown controller setting(s): {', '.join(sorted(unknown))}")
        return dataclasses.replace(self, **changes)

    def plugin_params(self) -> dict[str, Any]:
        """[controller.params] as a plain dict (arrays as lists), what a plugin's reset receives."""
        return {key: _thawed(value) for key, value in self.params}

    def to_dict(self) -> dict[str, Any]:
        """Plain numbers, strings and lists, for TOML and JSON."""
        out = {
            f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
            for f in dataclasses.fields(self)
        }
        out["params"] = self.plugin_params()
        return out


def _frozen_params(value: Any) -> tuple[tuple[str, Any], ...]:
    """[controller.params] as sorted (key, value) pairs: a table of numbers, strings, booleans
    and arrays of them (nested arrays allowed, tables not)."""
    if isinstance(value, dict):
        pairs = list(value.items())
    elif isinstance(value, (tuple, list)) and all(isinstance(p, tuple) and len(p) == 2 for p in value):
        pairs = [tuple(p) for p in value]
    else:
        raise ParamsError(f"params: expected a table of a plugin's settings, got {value!r}")
    out = []
    for key, item in pairs:
        if not isinstance(key, str) or not key:
            raise ParamsError(f"params: a setting's name must be a non-empty string, got {key!r}")
        out.append((key, _frozen_value(f"params.{key}", item)))
    return tuple(sorted(out))


def _frozen_value(path: str, value: Any) -> Any:
    if isinstance(value, (list, tuple)):
        return tuple(_frozen_value(path, v) for v in value)
    if isinstance(value, float) and not math.isfinite(value):
        raise ParamsError(f"{path}: must be finite, got {value!r}")
    if isinstance(value, (bool, int, float, str)):
        return value
    raise ParamsError(f"{path}: expected a number, string, boolean or array, got {value!r}")


def _thawed(value: Any) -> Any:
    return [_thawed(v) for v in value] if isinstance(value, tuple) else value
