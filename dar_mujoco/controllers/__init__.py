"""Controllers of the dual-arm robot: PD, computed torque, DSC and RBFN-DSC, and plugins.

They see the robot only through dar_mujoco.robot.analytic with the nominal parameters, and work on
a batch of n simulations at once: q, dq, u are (n, 4).
"""

from __future__ import annotations

from ..controller_settings import ControllerSettings
from .base import Controller, ControllerBase, project_out, squeeze_direction, switching
from .computed_torque import ComputedTorqueController
from .dsc import DscController
from .pd import PdController
from .rbfn_dsc import RbfnDscController, rbf_activations
from .registry import ENTRY_POINT_GROUP, ControllerError, available, create

__all__ = [
    "ENTRY_POINT_GROUP",
    "ComputedTorqueController",
    "Controller",
    "ControllerBase",
    "ControllerError",
    "ControllerSettings",
    "DscController",
    "PdController",
    "RbfnDscController",
    "available",
    "create",
    "project_out",
    "rbf_activations",
    "squeeze_direction",
    "switching",
]
