"""A robot as data: the description whose names and dimensions the rest of the testbed follows.

A robot is an MJCF and a short TOML mapping of its names: the two arms' joints (base to tip),
their motors, the bodies the joints move, the bases, the tip sites, the grasp welds, and the
payload's body, joints and grasp sites. The built-in robots are such files, shipped beside
their MJCFs (`models/<name>.toml`); a scenario names one by `robot.model` (a built-in name or
the path of a robot file). This module reads and checks the mapping alone (no mujoco: the
scenario layer validates with it); dar_mujoco.robot.model checks it against the compiled MJCF.

A mapping file (docs/robots.md shows one written from scratch):

    name = "my-robot"
    summary = "one line for dar robots"
    mjcf = "my_robot.xml"  # relative to this file
    planar = true          # the arms move in the xy plane (hinges about z)
    [payload]
    body = "payload"
    joints = ["payload_x", "payload_y", "payload_yaw"]
    grasp_sites = ["end1", "end2"]  # where arm 1 and arm 2 hold it
    [[arms]]  # twice: arm 1, then arm 2
    joints = [...]; motors = [...]; links = [...]; base = "..."; tip = "..."; weld = "..."
"""

from __future__ import annotations

import difflib
import functools
import importlib.resources
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import DarError

ARMS = 2  # a dual-arm testbed: every robot has two arms, each grasping one end of the payload
PAPER_ARMS, PAPER_JOINTS = 2, 2  # the paper's robot: two planar arms of two links (its formulas')
DEFAULT = "planar-2x2"  # the paper's robot, the default of robot.model
SUFFIX = ".toml"


class RobotError(DarError, ValueError):
    """A robot's mapping file is missing, malformed, or names what its MJCF lacks."""


@dataclass(frozen=True)
class Arm:
    """One arm's names, base to tip: a motor and a moved body per joint."""

    joints: tuple[str, ...]
    motors: tuple[str, ...]
    links: tuple[str, ...]
    base: str
    tip: str
    weld: str
    # rad: the pose the inverse kinematics starts from on its way to the reference's first point
    # (dar_mujoco.robot.ik.reach; a robot of another shape than the paper's), so that it picks
    # the arm's branch (elbow up or down) the robot's author means
    home: tuple[float, ...] = ()


@dataclass(frozen=True)
class Payload:
    body: str
    joints: tuple[str, ...]
    grasp_sites: tuple[str, ...]


@dataclass(frozen=True)
class Robot:
    """A robot's description: its names (a mapping file) and the MJCF they belong to."""

    name: str
    summary: str
    mjcf: Path
    planar: bool
    payload: Payload
    arms: tuple[Arm, ...]
    source: Path  # the mapping file
    builtin: bool

    @property
    def joints_per_arm(self) -> int:
        return len(self.arms[0].joints)

    @property
    def dof(self) -> int:
        """The arms' joints, all of them: the length of q, dq and the torque."""
        return sum(len(arm.joints) for arm in self.arms)

    @property
    def joints(self) -> tuple[str, ...]:
        """The arms' joints in the testbed's order: arm 1 base to tip, then arm 2."""
        return tuple(name for arm in self.arms for name in arm.joints)

    @property
    def motors(self) -> tuple[str, ...]:
        return tuple(name for arm in self.arms for name in arm.motors)

    @property
    def links(self) -> tuple[str, ...]:
        """The bodies the joints move, in the joints' order (one per joint)."""
        return tuple(name for arm in self.arms for name in arm.links)

    @property
    def bases(self) -> tuple[str, ...]:
        return tuple(arm.base for arm in self.arms)

    @property
    def tips(self) -> tuple[str, ...]:
        return tuple(arm.tip for arm in self.arms)

    @property
    def home(self) -> tuple[float, ...]:
        """The arms' home pose (rad, the joints' order): where the inverse kinematics starts."""
        return tuple(v for arm in self.arms for v in arm.home)

    @property
    def welds(self) -> tuple[str, ...]:
        return tuple(arm.weld for arm in self.arms)

    @property
    def kind(self) -> str:
        return "planar" if self.planar else "spatial"

    @property
    def paper_shape(self) -> bool:
        """Two planar arms of two joints each: the shape the paper's corrected formulas model
        (dar_mujoco.formulas), which serve as its nominal model; any other robot's nominal model
        is its MJCF in MuJoCo (dar_mujoco.robot.nominal)."""
        arms = self.arms
        return self.planar and len(arms) == PAPER_ARMS and all(len(a.joints) == PAPER_JOINTS for a in arms)

    def line(self) -> str:
        """One line for dar robots: its joints per arm, its kind and its summary."""
        return f"{self.joints_per_arm} joints per arm, {self.kind}: {self.summary}"


def _models_dir() -> Path:
    """The built-in robots' folder: the package's dar_mujoco.models (models/ in a checkout)."""
    try:
        return Path(str(importlib.resources.files("dar_mujoco.models")))
    except ModuleNotFoundError:
        return Path(__file__).resolve().parents[1] / "models"


def builtin_names() -> list[str]:
    """The built-in robots' names, sorted."""
    return sorted(p.stem for p in _models_dir().glob(f"*{SUFFIX}"))


def is_path(spec: str) -> bool:
    """Whether robot.model names a file (a path, or a name ending in .toml), not a built-in."""
    return spec.endswith(SUFFIX) or "/" in spec or "\\" in spec


def load_robot(spec: str = DEFAULT) -> Robot:
    """The robot robot.model names: a built-in name or the path of a mapping file (relative to
    the working directory). RobotError, in one line, where it names none or the file is wrong."""
    if not isinstance(spec, str) or not spec.strip():
        raise RobotError(f"expected a built-in robot's name or a robot file's path, got {spec!r}")
    if is_path(spec):
        path = Path(spec).expanduser()
        if not path.is_file():
            raise RobotError(f"robot file not found: {spec}")
        path = path.resolve()
        return _load(path, path.stat().st_mtime_ns, builtin=False)
    path = _models_dir() / f"{spec}{SUFFIX}"
    if not path.is_file():
        names = builtin_names()
        close = difflib.get_close_matches(spec, names, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise RobotError(
            f"unknown robot {spec!r}{hint}: the built-in ones are {', '.join(names)}; "
            "or give a robot file's path"
        )
    return _load(path, path.stat().st_mtime_ns, builtin=True)


@functools.lru_cache(maxsize=32)
def _load(path: Path, mtime_ns: int, *, builtin: bool) -> Robot:
    """The mapping at path, read and checked (cached until the file changes: mtime_ns)."""
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise RobotError(f"robot file {path}: cannot read it ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise RobotError(f"robot file {path}: not valid TOML ({exc})") from None
    return _parse(doc, path, builtin)


_TOP = {"name": str, "summary": str, "mjcf": str, "planar": bool, "payload": dict, "arms": list}
_ARM = ("joints", "motors", "links", "base", "tip", "weld")
_PAYLOAD = ("body", "joints", "grasp_sites")
_LISTS = {"joints", "motors", "links", "grasp_sites"}


def _parse(doc: dict[str, Any], path: Path, builtin: bool) -> Robot:
    def fail(key: str, what: str) -> RobotError:
        return RobotError(f"robot file {path}: {key}: {what}")

    def table_keys(table: dict, allowed: tuple[str, ...], where: str, optional: tuple[str, ...] = ()) -> None:
        for key in table:
            if key not in allowed + optional:
                close = difflib.get_close_matches(key, allowed + optional, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise fail(f"{where}{key}", f"unknown key{hint}")
        for key in allowed:
            if key not in table:
                raise fail(f"{where}{key}", "missing")

    def names(value: Any, key: str, many: bool) -> Any:
        if many:
            if not isinstance(value, list) or not value or not all(isinstance(v, str) and v for v in value):
                raise fail(key, f"expected a non-empty list of names, got {value!r}")
            return tuple(value)
        if not isinstance(value, str) or not value:
            raise fail(key, f"expected a name, got {value!r}")
        return value

    def home(table: dict, where: str) -> tuple[float, ...]:
        value = table.get("home", [0.0] * len(table.get("joints", [])))
        ok = isinstance(value, list) and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value or [None]
        )
        if not ok or len(value) != len(table.get("joints", [])) or not all(math.isfinite(v) for v in value):
            raise fail(f"{where}home", f"expected one finite angle (rad) per joint, got {value!r}")
        return tuple(float(v) for v in value)

    table_keys(doc, tuple(_TOP), "")
    kinds = {dict: "a table", list: "a list of tables", bool: "true or false", str: "a string"}
    for key, kind in _TOP.items():
        if not isinstance(doc[key], kind):
            raise fail(key, f"expected {kinds[kind]}, got {doc[key]!r}")
    table_keys(doc["payload"], _PAYLOAD, "payload.")
    payload = Payload(**{k: names(doc["payload"][k], f"payload.{k}", k in _LISTS) for k in _PAYLOAD})
    if len(payload.grasp_sites) != ARMS:
        raise fail(
            "payload.grasp_sites", f"expected {ARMS} sites, one per arm, got {len(payload.grasp_sites)}"
        )
    if len(doc["arms"]) != ARMS or not all(isinstance(a, dict) for a in doc["arms"]):
        raise fail("arms", f"expected {ARMS} [[arms]] tables (a dual-arm robot), got {len(doc['arms'])}")
    arms = []
    for i, table in enumerate(doc["arms"]):
        where = f"arms[{i + 1}]."
        table_keys(table, _ARM, where, optional=("home",))
        arm = Arm(**{k: names(table[k], f"{where}{k}", k in _LISTS) for k in _ARM}, home=home(table, where))
        for key in ("motors", "links"):
            if len(getattr(arm, key)) != len(arm.joints):
                raise fail(
                    f"{where}{key}",
                    f"expected one per joint ({len(arm.joints)}), got {len(getattr(arm, key))}",
                )
        arms.append(arm)
    if len({len(a.joints) for a in arms}) != 1:
        raise fail("arms", f"the arms must have as many joints each, got {[len(a.joints) for a in arms]}")
    if not doc["name"] or not doc["mjcf"]:
        raise fail("name" if not doc["name"] else "mjcf", "must not be empty")
    mjcf = (path.parent / doc["mjcf"]).resolve()
    if not mjcf.is_file():
        raise fail("mjcf", f"file not found: {mjcf}")
    robot = Robot(
        name=doc["name"], summary=doc["summary"], mjcf=mjcf, planar=doc["planar"], payload=payload,
        arms=tuple(arms), source=path, builtin=builtin,
    )  # fmt: skip
    for kind, listed in (
        ("joint", robot.joints + payload.joints),
        ("actuator", robot.motors),
        ("body", robot.links),
    ):
        seen = {n for n in listed if listed.count(n) > 1}
        if seen:
            raise fail("arms", f"{kind} {sorted(seen)[0]!r} is named twice")
    return robot
