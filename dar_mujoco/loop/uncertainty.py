"""What stands between the controller and the ideal plant: the disturbance and the sensor.

One implementation each, written for a leading batch axis of n simulations, shared by the
single-run loop and the batch. The actuator (dead zone, saturation) is
formulas.actuator_output, applied at the end of every law (dar_mujoco.core.loop.finish).
"""

from __future__ import annotations

import numpy as np

from .scenario import DisturbanceSettings, SensorSettings


class Disturbance:
    """T_d(t) as joint torques (n, joints) N m (settings.joints: one weight a joint) and a payload
    force (n, 3) (fx, fy, mz).

    Held constant over each physics step (its value at the step's start) on every plant.
    amplitude_scale (n,) scales each simulation's disturbance (1 by default).
    """

    def __init__(
        self, settings: DisturbanceSettings, n: int = 1, *, amplitude_scale: np.ndarray | None = None
    ):
        self.settings = settings
        self.n = n
        self.scale = np.ones(n) if amplitude_scale is None else np.asarray(amplitude_scale, dtype=float)
        self._joints = np.asarray(settings.joints, dtype=float)

    def wave(self, t: np.ndarray) -> np.ndarray:
        """The unscaled disturbance signal at times t (...), N m or N; 0 outside its window."""
        s = self.settings
        t = np.asarray(t, dtype=float)
        if s.kind == "none":
            return np.zeros_like(t)
        window = (t >= s.start) & (t <= s.end)
        shape = (
            np.full_like(t, s.amplitude)
            if s.kind == "step"
            else s.amplitude * np.sin(2 * np.pi * s.frequency * (t - s.start))
        )
        return np.where(window, shape, 0.0)

    def tables(self, t: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(joint torques (k, n, joints) N m, payload forces (k, n, 3)) at times t (k,); None for
        the one the disturbance's kind leaves at zero."""
        kind = self.settings.kind
        if kind in ("sine", "step"):
            w = self.wave(t)[:, None] * self.scale
            return w[:, :, None] * self._joints, None
        if kind == "payload-sine":
            out = np.zeros((np.size(t), self.n, 3))
            out[:, :, 1] = self.wave(t)[:, None] * self.scale
            return None, out
        return None, None


class Sensor:
    """Measured q, dq: the true ones plus seeded Gaussian noise, drawn a block of steps at a time.

    rngs: one generator per simulation; each spawns two streams (angles, rates), so a
    simulation's noise depends on its own seed only, never on the block size or on the other
    simulations of a batch.
    """

    def __init__(
        self, settings: SensorSettings, rngs: np.random.Generator | list[np.random.Generator], joints: int
    ):
        self.settings, self.joints = settings, joints
        rngs = [rngs] if isinstance(rngs, np.random.Generator) else list(rngs)
        self._streams = [rng.spawn(2) for rng in rngs]
        self.n = len(rngs)

    @property
    def active(self) -> bool:
        return self.settings.noise_std > 0 or self.settings.velocity_noise_std > 0

    def block(self, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Noise on q and on dq for the next `steps` control steps, (steps, n, joints) each."""
        out = []
        for which, std in enumerate((self.settings.noise_std, self.settings.velocity_noise_std)):
            arr = np.zeros((steps, self.n, self.joints))
            if std > 0:
                for i, streams in enumerate(self._streams):
                    arr[:, i, :] = streams[which].normal(0.0, std, (steps, self.joints))
            out.append(arr)
        return out[0], out[1]
