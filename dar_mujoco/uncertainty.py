"""What stands between the controller and the ideal plant: disturbance, actuator, sensor.

One implementation each, written for a leading batch axis of n simulations, shared by the
single-run loop and any batch path.
"""

from __future__ import annotations

import numpy as np

from .scenario import ActuatorSettings, DisturbanceSettings, SensorSettings


class Disturbance:
    """T_d(t) as joint torques (n, 4) N m and a payload force (n, 3) (fx, fy, mz)."""

    def __init__(
        self, settings: DisturbanceSettings, n: int = 1, *, amplitude_scale: np.ndarray | None = None
    ):
        self.settings = settings
        self.n = n
        self.scale = np.ones(n) if amplitude_scale is None else np.asarray(amplitude_scale, dtype=float)
        self._joints = np.asarray(settings.joints)

    def _wave(self, t: float) -> float:
        s = self.settings
        if s.kind == "none" or not s.start <= t <= s.end:
            return 0.0
        if s.kind == "step":
            return s.amplitude
        return s.amplitude * np.sin(2 * np.pi * s.frequency * (t - s.start))

    def joint_torque(self, t: float) -> np.ndarray:
        """(n, 4): torque added to each joint, N m (-T_d of eq. 12)."""
        if self.settings.kind not in ("sine", "step"):
            return np.zeros((self.n, 4))
        return (self.scale * self._wave(t))[:, None] * self._joints

    def payload_force(self, t: float) -> np.ndarray:
        """(n, 3): force on the payload's centre (fx, fy) N and torque mz N m."""
        out = np.zeros((self.n, 3))
        if self.settings.kind == "payload-sine":
            out[:, 1] = self.scale * self._wave(t)
        return out


def apply_actuator(u: np.ndarray, settings: ActuatorSettings) -> np.ndarray:
    """The torque the motors give for command u (..., 4): dead zone, then saturation."""
    out = np.asarray(u, dtype=float)
    if settings.deadzone > 0:
        out = np.sign(out) * np.maximum(np.abs(out) - settings.deadzone, 0.0)
    if settings.saturation > 0:
        out = np.clip(out, -settings.saturation, settings.saturation)
    return out


class Sensor:
    """Measured q, dq: the true ones plus seeded Gaussian noise."""

    def __init__(self, settings: SensorSettings, rng: np.random.Generator):
        self.settings, self.rng = settings, rng

    def measure(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self.settings
        if s.noise_std > 0:
            q = q + self.rng.normal(0.0, s.noise_std, q.shape)
        if s.velocity_noise_std > 0:
            dq = dq + self.rng.normal(0.0, s.velocity_noise_std, dq.shape)
        return q, dq
