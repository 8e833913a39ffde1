"""The physical parameters of the dual-arm robot: the one home of Table 1's numbers.

Indexing follows the paper: entries 0..3 of every per-link tuple belong to links 1..4
(links 1, 2 form arm 1, whose base is at (+d2/2, 0); links 3, 4 form arm 2, at (-d2/2, 0)).
`model` names the robot (dar_mujoco.robots): a per-link field has one entry per link of it.
"""

from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import ParamsError
from .robots import DEFAULT, Robot, RobotError, load_robot

PER_LINK_FIELDS = ("link_mass", "link_inertia", "link_length", "com_distance", "damping")
# m/s^2: the most gravity a robot may have (about 100 g; Jupiter's is 25 m/s^2): far beyond any
# experiment, and far below the values whose weights and grasp forces overflow a float.
MAX_GRAVITY = 1000.0


def _per_link(name: str, value: Any, links: int | None, what: str = "link") -> tuple[float, ...]:
    """A scalar (the same for every link) or one number per link, as a tuple of floats; a list
    of equal numbers counts as that number (so a robot of another link count takes it). With
    links None, a list keeps its length and a scalar takes the default robot's."""
    arr = np.asarray(value, dtype=float) if _is_number_like(value) else None
    if links is None and arr is not None:
        links = arr.shape[0] if arr.ndim == 1 and arr.shape[0] > 0 else load_robot(DEFAULT).dof
    if arr is not None and arr.ndim == 1 and arr.shape[0] > 0 and np.all(arr == arr[0]):
        arr = arr[:1]
    if arr is None or arr.ndim > 1 or (arr.ndim == 1 and arr.shape[0] not in (1, links)):
        raise ParamsError(
            f"{name}: expected a number or a list of {links or 'some'} numbers (one per {what}), "
            f"got {value!r}"
        )
    arr = np.broadcast_to(arr, (links,))
    return tuple(float(v) for v in arr)


def _is_number_like(value: Any) -> bool:
    if isinstance(value, (bool, str, bytes)):
        return False
    if isinstance(value, (int, float, np.integer, np.floating)):
        return True
    if isinstance(value, (list, tuple, np.ndarray)):
        return all(
            isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
            for v in np.asarray(value, dtype=object).ravel()
        )
    return False


def _scalar(name: str, value: Any) -> float:
    if not _is_number_like(value) or np.ndim(value) != 0:
        raise ParamsError(f"{name}: expected a number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of the two arms and the payload (Table 1 defaults, SI units).

    `model` is the robot (a built-in name or a robot file, dar_mujoco.robots). Per-link fields
    accept one number (every link) or one per link of the robot (links 1..4 of planar-2x2).
    `payload_inertia` is not in Table 1: the default is a thin bar of length d1,
    m d1^2 / 12, about the payload's vertical axis through its centre.
    """

    link_mass: tuple[float, ...] = (1.5, 1.5, 1.5, 1.5)  # m_i, kg
    link_inertia: tuple[float, ...] = (0.18, 0.18, 0.18, 0.18)  # I_i, kg m^2
    link_length: tuple[float, ...] = (1.2, 1.2, 1.2, 1.2)  # l_i, m
    com_distance: tuple[float, ...] = (0.48, 0.48, 0.48, 0.48)  # k_i, m
    damping: tuple[float, ...] = (110.0, 110.0, 110.0, 110.0)  # b_i, N m s/rad
    payload_length: float = 0.25  # d1, m
    base_distance: float = 1.2  # d2, m
    payload_mass: float = 1.5  # m, kg
    payload_inertia: float = 1.5 * 0.25**2 / 12  # kg m^2, about z
    friction_coefficient: float = 0.35  # mu, dry grasp
    gravity: float = 9.8  # g, m/s^2
    model: str = DEFAULT  # the robot: a built-in name (dar robots) or a robot file's path

    def __post_init__(self) -> None:
        try:
            robot = load_robot(self.model)
        except RobotError as exc:
            raise ParamsError(f"model: {exc}") from None
        if (
            not robot.builtin
        ):  # a robot file by its absolute path: a run dir's scenario finds it from anywhere
            object.__setattr__(self, "model", str(robot.source))
        links = robot.dof
        for name in PER_LINK_FIELDS:
            object.__setattr__(self, name, _per_link(name, getattr(self, name), links))
        for f in dataclasses.fields(self):
            if f.name == "model":
                continue
            if f.name not in PER_LINK_FIELDS:
                object.__setattr__(self, f.name, _scalar(f.name, getattr(self, f.name)))
        self._validate()

    def _validate(self) -> None:
        for f in dataclasses.fields(self):
            if f.name == "model":
                continue
            values = np.atleast_1d(getattr(self, f.name))
            if not np.all(np.isfinite(values)):
                raise ParamsError(f"{f.name}: must be finite, got {getattr(self, f.name)!r}")
        positive = (
            "link_mass",
            "link_inertia",
            "link_length",
            "payload_length",
            "base_distance",
            "payload_mass",
            "payload_inertia",
            "friction_coefficient",
        )
        for name in positive:
            if np.any(np.atleast_1d(getattr(self, name)) <= 0):
                raise ParamsError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        for name in ("damping", "gravity"):
            if np.any(np.atleast_1d(getattr(self, name)) < 0):
                raise ParamsError(f"{name}: must be >= 0, got {getattr(self, name)!r}")
        if self.gravity > MAX_GRAVITY:
            raise ParamsError(
                f"gravity: must be at most {MAX_GRAVITY:g} m/s^2 (about {MAX_GRAVITY / 9.8:.0f} g), "
                f"got {self.gravity!r}"
            )
        for i, (k, length) in enumerate(zip(self.com_distance, self.link_length, strict=True)):
            if not 0.0 <= k <= length:
                raise ParamsError(
                    f"com_distance: link {i + 1}'s centre of mass must lie on the link "
                    f"(0 <= k <= l = {length}), got {k}"
                )
        n = self.robot.joints_per_arm
        reach = tuple(sum(self.link_length[a * n : (a + 1) * n]) for a in range(len(self.robot.arms)))
        if self.payload_length >= sum(reach) + self.base_distance:
            raise ParamsError(
                f"payload_length: {self.payload_length} m is longer than the two arms can hold "
                f"(bases {self.base_distance} m apart, reaches {reach[0]} m and {reach[1]} m)"
            )

    @property
    def robot(self) -> Robot:
        """The robot `model` names (its description: names and dimensions)."""
        return load_robot(self.model)

    def replace(self, **changes: Any) -> RobotParams:
        """A copy with some fields changed (validated again)."""
        names = [f.name for f in dataclasses.fields(self)]
        unknown = sorted(set(changes) - set(names))
        if unknown:
            close = difflib.get_close_matches(unknown[0], names, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ParamsError(f"unknown robot parameter(s): {', '.join(unknown)}{hint}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain numbers and lists, for TOML and JSON."""
        return {
            f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
            for f in dataclasses.fields(self)
        }

    @property
    def base_positions(self) -> np.ndarray:
        """(2, 2): the bases of arm 1 (+d2/2, 0) and arm 2 (-d2/2, 0), m."""
        half = self.base_distance / 2
        return np.array([[half, 0.0], [-half, 0.0]])

    @property
    def dynamic_coefficients(self) -> np.ndarray:
        """(6,): A1..A6 of the paper's mass matrix, kg m^2."""
        m1, m2, m3, m4 = self.link_mass
        i1, i2, i3, i4 = self.link_inertia
        l1, _, l3, _ = self.link_length
        k1, k2, k3, k4 = self.com_distance
        return np.array(
            [
                m1 * k1**2 + m2 * l1**2 + i1,
                m2 * k2**2 + i2,
                m2 * l1 * k2,
                m3 * k3**2 + m4 * l3**2 + i3,
                m4 * k4**2 + i4,
                m4 * l3 * k4,
            ]
        )

    @property
    def payload_weight_share(self) -> float:
        """m g / 2: the vertical load each grasp must carry by friction, N."""
        return self.payload_mass * self.gravity / 2


@dataclass(frozen=True)
class TaskGeometry:
    """Where the task happens (Table 1's reference parameters), m.

    tip_start, tip_end: [[x1, y1], [x2, y2]] of eq. 45's reach; the payload lies between the
    reach's end points. obstacle_radius is not in the paper: the forearms pass about 5 cm
    from the obstacle's centre during the carry, so a larger obstacle would be hit.
    """

    tip_start: tuple[tuple[float, float], tuple[float, float]] = ((0.76, 0.6), (-0.76, 0.6))
    tip_end: tuple[tuple[float, float], tuple[float, float]] = ((-0.275, 1.4), (-0.525, 1.4))
    obstacle_center: tuple[float, float] = (0.0, 1.4)
    carry_radius: float = 0.4  # r_m
    obstacle_radius: float = 0.025

    def __post_init__(self) -> None:
        for name in ("tip_start", "tip_end", "obstacle_center"):
            value = np.asarray(getattr(self, name), dtype=float)
            if not np.all(np.isfinite(value)):
                raise ParamsError(f"{name}: must be finite, got {getattr(self, name)!r}")
        for name in ("carry_radius", "obstacle_radius"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ParamsError(f"{name}: must be > 0, got {getattr(self, name)!r}")

    @property
    def grasp_center(self) -> np.ndarray:
        """(2,): the payload centre at the grasp, midway between the reach's end points."""
        return np.asarray(self.tip_end, dtype=float).mean(axis=0)
