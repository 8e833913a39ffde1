"""Write a control law that runs everywhere a built-in does (docs/laws.md).

A law is a class: its `Settings` (a dataclass), its `state` (name -> shape), the fields it
`log`s, and a compiled `step`; examples/my_pd.py is one whole, a PD on the scenario's kp and kd.
`dar run paper-consistent --controller examples.my_pd:MyPD` runs it compiled, and so do
`dar compare`, `dar sweep` (local or Ray), `dar tune`, the batch (`simulate_batch`) and the
native vector environment. Everything here is the same API the built-in laws
(dar_mujoco.controllers.pd, computed_torque, dsc, rbfn_dsc) are written in.

The step's arguments, one simulation's; settings, state and ref are records of named fields
(settings.kp[j], state.started, ref.q[j]) over the flat float64 vectors the loop keeps:
  settings: the law's settings (its Settings fields, then what its settings_layout adds)
  state:    its state (its `state` declaration; kept from one call to the next)
  ref:      the reference row (REF: q, dq, ddq (rad, rad/s, rad/s^2), the reference grasp
            forces F_ref = [F1, Fs1y, F2, Fs2y] (N, zero before the grasp), the payload's yaw
            (rad), 1.0 once grasped)
  q, dq:    the measured joint angles and rates (the robot's joint count, both arms')
  model:    the nominal robot: pass it to the model functions (mass_times, mass_solve, model_k,
            reference_grasp_torque, subtract_k, squeeze_direction, project_feedback)
  out:      the command (as q), N m, which the step writes (it starts at zero)
and it returns OK (0); any other value, an exception, or a non-finite command or state ends
that simulation as a controller error, in one line naming the step's file and line.
"""

from __future__ import annotations

from .controllers.law import (
    SIGNATURE,
    Law,
    NoSettings,
    choice,
    compiled,
    per_joint,
    settings_layout,
    settings_values,
    state_layout,
)
from .core.laws import (
    mass_solve,
    mass_times,
    model_k,
    project_feedback,
    rbf_row,
    reference_grasp_torque,
    squeeze_direction,
    subtract_k,
    switch,
)
from .core.layouts import REF, J

OK = 0  # what a step returns when it computed its command

__all__ = [
    "J", "OK", "REF", "SIGNATURE", "Law", "NoSettings", "choice", "compiled", "mass_solve", "mass_times",
    "model_k", "per_joint", "project_feedback", "rbf_row", "reference_grasp_torque", "settings_layout",
    "settings_values", "squeeze_direction", "state_layout", "subtract_k", "switch",
]  # fmt: skip
