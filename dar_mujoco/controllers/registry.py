"""Controllers by name: the built-ins, plugins of the entry-point group, or "module:Class".

A plugin is any class whose instances have the Controller protocol's reset, compute and
extras; it is instantiated with no arguments. "module:Class" imports module as `python -m`
would: the working directory comes first on the import path. Register one in a package's
metadata:

    [project.entry-points."dar_mujoco.controllers"]
    my-law = "my_package.my_module:MyController"
"""

from __future__ import annotations

import difflib
import functools
import importlib
import os
import sys
from importlib.metadata import EntryPoint, entry_points
from typing import TYPE_CHECKING, Any

from ..errors import DarError, short_error

if TYPE_CHECKING:
    from .base import Controller

ENTRY_POINT_GROUP = "dar_mujoco.controllers"
BUILTINS = {
    "computed-torque": "dar_mujoco.controllers.computed_torque:ComputedTorqueController",
    "dsc": "dar_mujoco.controllers.dsc:DscController",
    "pd": "dar_mujoco.controllers.pd:PdController",
    "rbfn-dsc": "dar_mujoco.controllers.rbfn_dsc:RbfnDscController",
}
REQUIRED_METHODS = ("reset", "compute", "extras")


class ControllerError(DarError):
    """A controller cannot be found, imported, built or driven; the message is one line."""


# a plugin's error as its type and the first line of its message (the rest is its traceback's)
_first_line = functools.partial(short_error, first_line=True, limit=None)


def _plugins() -> dict[str, EntryPoint]:
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def available() -> list[str]:
    """Every controller name create() accepts, sorted: the built-ins and the registered plugins."""
    return sorted(set(BUILTINS) | set(_plugins()))


def describe() -> list[tuple[str, str]]:
    """(name, one line) for every controller available(): the first line of its class's
    docstring, marked "(plugin)" for the registered ones; a plugin that cannot be loaded says so
    in its line instead of failing the listing."""
    plugins = _plugins()
    out = []
    for name in available():
        try:
            factory = _load_path(BUILTINS[name]) if name in BUILTINS else plugins[name].load()
            doc = (getattr(factory, "__doc__", None) or "").strip().splitlines()
            line = doc[0] if doc else "(no description)"
        except (Exception, SystemExit) as exc:  # a broken plugin is listed, not fatal
            line = f"cannot be loaded: {_first_line(exc)}"
        out.append((name, line if name in BUILTINS else f"{line} (plugin {plugins[name].value})"))
    return out


def _load_path(spec: str) -> Any:
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise ControllerError(f"controller {spec!r}: expected a name or 'package.module:Class'")
    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:  # a console script does not put it there
        sys.path.insert(0, cwd)
    try:
        obj: Any = importlib.import_module(module_name)
    except (Exception, SystemExit) as exc:  # a plugin may fail in any way (even sys.exit); report it
        raise ControllerError(
            f"controller {spec!r}: cannot import {module_name!r}: {_first_line(exc)}"
        ) from None
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ControllerError(f"controller {spec!r}: {module_name!r} has no attribute {attr!r}") from None
    return obj


def create(spec: str) -> Controller:
    """A new controller from a registered name or "package.module:Class"; ControllerError if not."""
    if not isinstance(spec, str) or not spec.strip():
        raise ControllerError(f"controller: expected a name or 'package.module:Class', got {spec!r}")
    spec = spec.strip()
    if spec in BUILTINS:
        factory = _load_path(BUILTINS[spec])
    elif ":" in spec:
        factory = _load_path(spec)
    else:
        plugins = _plugins()
        if spec not in plugins:
            close = difflib.get_close_matches(spec, available(), n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise ControllerError(f"unknown controller {spec!r}; {hint}available: {', '.join(available())}")
        try:
            factory = plugins[spec].load()
        except (Exception, SystemExit) as exc:  # a plugin may fail in any way (even sys.exit)
            raise ControllerError(
                f"controller {spec!r}: cannot load plugin {plugins[spec].value!r}: {_first_line(exc)}"
            ) from None
    if not callable(factory):
        raise ControllerError(f"controller {spec!r}: {factory!r} is not a class")
    try:
        controller = factory()
    except Exception as exc:  # a plugin may fail in any way
        raise ControllerError(f"controller {spec!r}: cannot instantiate it: {_first_line(exc)}") from None
    missing = [m for m in REQUIRED_METHODS if not callable(getattr(controller, m, None))]
    if missing:
        raise ControllerError(
            f"controller {spec!r}: {type(controller).__name__} is not a controller "
            f"(it lacks {', '.join(missing)})"
        )
    return controller
