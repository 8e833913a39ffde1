"""Model rows (layouts.MODEL), one a simulation, of a list of robots' numbers: what the laws read
as their nominal model (dar_mujoco.controllers.law) and the MuJoCo plants' checks as the true
robot (dar_mujoco.loop.plants). For the paper's shape, the paper's corrected formulas on each
robot's GEO (no mujoco is loaded); for any other robot, its MJCF in MuJoCo built with each
robot's numbers, an MjData a simulation, one MjModel per distinct set of numbers
(dar_mujoco.robot.nominal)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..core.arm import geometry
from ..core.laws import model_vector
from ..params import RobotParams


def model_rows(robots: Sequence[RobotParams]) -> tuple[np.ndarray, list]:
    """The model rows (len(robots), MODEL size) of these robots (one robot model, at least one
    entry), and what the rows point at (the MuJoCo models: keep them while the rows are used)."""
    if robots[0].robot.paper_shape:
        return np.stack([model_vector(geometry(p)) for p in robots]), []
    from .nominal import NominalModel  # the MuJoCo model, for another robot only

    first: dict[RobotParams, NominalModel] = {}
    models = []
    for params in robots:
        shared = first.get(params)
        models.append(NominalModel(params, None if shared is None else shared.model))
        first.setdefault(params, models[-1])
    return np.stack([m.model_row() for m in models]), models
