"""A control law of your own, compiled: joint-space PD written on the public law API only.

    dar run paper-consistent --controller examples.my_pd:MyPD
    dar sweep paper-consistent --controllers examples.my_pd:MyPD,pd --vary robot.payload_mass=uniform:1:3

give the log of `--controller pd` bit for bit (the scenario's [controller] kp and kd are its
gains), and run on the batch engine like a built-in. Copy this file to start your own law; the
guide is docs/laws.md.
"""

from __future__ import annotations

from dataclasses import dataclass

from dar_mujoco import law


@dataclass(frozen=True)
class Settings:
    """A field named like a [controller] key reads it (kp, kd here); any other field is read
    from [controller.params] (e.g. `--set controller.params.my_gain=2`)."""

    kp: tuple = law.per_joint(400.0)  # N m/rad, one value or one a joint
    kd: tuple = law.per_joint(40.0)  # N m s/rad


@law.compiled
def step(settings, state, ref, q, dq, model, out):
    """out = -kp (q - q_ref) - kd (dq - dq_ref), N m; returns law.OK. settings, state and ref
    are records: their fields by name (settings.kp[j], ref.q[j])."""
    for j in range(q.shape[0]):
        e, de = q[j] - ref.q[j], dq[j] - ref.dq[j]
        out[j] = -settings.kp[j] * e - settings.kd[j] * de
    return law.OK


class MyPD(law.Law):
    """Joint-space PD on the scenario's kp and kd, written as a plugin (examples/my_pd.py)."""

    name = "my-pd"
    Settings = Settings
    step = step
