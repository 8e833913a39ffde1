"""dar-mujoco: a MuJoCo testbed for the dual-arm robot of Pham et al. (DSC and RBFN-DSC)."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from .errors import DarError, KinematicsError, ModelError, ParamsError
from .params import RobotParams, TaskGeometry

try:
    __version__ = version("dar-mujoco")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"

__all__ = [
    "DarError",
    "KinematicsError",
    "ModelError",
    "ParamsError",
    "RobotParams",
    "TaskGeometry",
    "__version__",
]
