import math
import os
import signal
import subprocess
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from dar_mujoco import RobotParams
from dar_mujoco.robot.model import load_model

# Compiles (or loads from numba's cache) what every run loads, once, before the workers start:
# otherwise each xdist worker compiles it at once on a fresh machine (tens of seconds each), and
# the runs that compile say so on stderr (driver.COMPILE_NOTE_S), which tests of quiet runs see.
WARM_UP = """
from dar_mujoco.loop.runner import simulate
from dar_mujoco.loop.scenario import load_scenario, with_overrides

scenario = with_overrides(load_scenario("paper-consistent"), ["time.duration=0.01"])
for plant in ("mujoco", "analytic", "paper"):  # one law_call and one segment serve every law
    simulate(scenario, "dsc", plant)
for law in ("pd", "computed-torque", "rbfn-dsc", "examples.my_pd:MyPD"):  # each law's own step
    simulate(scenario, law, "mujoco")
"""


def pytest_configure(config) -> None:
    if hasattr(config, "workerinput"):  # an xdist worker: the controller has warmed the cache up
        return
    import sys

    subprocess.run([sys.executable, "-c", WARM_UP], check=True, capture_output=True, timeout=900)


def _default_sigint() -> None:
    """In a child process: Ctrl-C's default, as in a terminal. A shell's background job (a CI
    runner's, say) starts its children with SIGINT ignored, and Python then never raises
    KeyboardInterrupt."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture(scope="session")
def as_in_a_terminal():
    """subprocess.Popen's preexec_fn for a child that SIGINT stops however the suite was started."""
    return _default_sigint


@pytest.fixture(scope="session")
def params() -> RobotParams:
    return RobotParams()


@pytest.fixture(scope="session")
def model(params):
    return load_model(params)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


# Asymmetric parameters: every link different, so a swapped index cannot hide.
ASYMMETRIC = RobotParams(
    link_mass=(1.3, 1.7, 2.1, 0.9),
    link_inertia=(0.15, 0.21, 0.12, 0.25),
    link_length=(1.1, 1.25, 1.3, 1.15),
    com_distance=(0.40, 0.55, 0.62, 0.45),
    damping=(90.0, 120.0, 100.0, 130.0),
    payload_length=0.3,
    base_distance=1.1,
    payload_mass=2.4,
    payload_inertia=0.02,
)


@pytest.fixture(scope="session")
def asym() -> RobotParams:
    return ASYMMETRIC


FREE_BYTES = 40_000  # room for a run's small files, not for its log and figures


@contextmanager
def _tmpfs(disk: Path, options: str, why: str, size: str = "1M"):
    """A tmpfs of `size` (1 MiB) mounted at disk with these mount options (root only: else the
    test is skipped, saying why); unmounted after."""
    disk.mkdir()
    if os.geteuid() != 0:
        pytest.skip(f"mounting a tmpfs needs root{why}")
    mount = ["mount", "-t", "tmpfs", "-o", f"{options}size={size}", "tmpfs", str(disk)]
    done = subprocess.run(mount, capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"mount -t tmpfs is not permitted here: {done.stderr.decode().strip()}")
    try:
        yield disk
    finally:
        subprocess.run(["umount", str(disk)], check=True)


@pytest.fixture
def small_disk(tmp_path):
    """A 1 MiB tmpfs at tmp_path/disk (root only), filled up to FREE_BYTES; unmounted after."""
    with _tmpfs(tmp_path / "disk", "", " (the fault-injected tests cover a full disk)") as disk:
        free = os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize
        (disk / "filler").write_bytes(b"\0" * (free - FREE_BYTES))
        yield disk


@pytest.fixture
def empty_disk(tmp_path):
    """An empty 16 MiB tmpfs at tmp_path/disk (root only), for a test to fill when it chooses;
    unmounted after."""
    with _tmpfs(tmp_path / "disk", "", " (the fault-injected tests cover a full disk)", "16M") as disk:
        yield disk


@pytest.fixture
def read_only_disk(tmp_path):
    """A read-only tmpfs at tmp_path/ro (root only); unmounted after."""
    with _tmpfs(tmp_path / "ro", "ro,", "") as disk:
        yield disk


def _needs(what: str, present: bool) -> None:
    if present:
        return
    if os.environ.get("DAR_REQUIRE_SERVERS"):
        pytest.fail(f"{what} (DAR_REQUIRE_SERVERS is set: .ci/run installs it)")
    pytest.skip(what)


@pytest.fixture(scope="session")
def needs():
    """needs(what, present): skip the test, saying what is missing, unless it is present;
    .ci/run sets DAR_REQUIRE_SERVERS=1, under which a missing server package fails it instead."""
    return _needs


@pytest.fixture(scope="session")
def planar_robot():
    """planar_robot(folder, links): a robot file of two planar arms of `links` links each
    (_planar_robot)."""
    return _planar_robot


def _planar_robot(folder: Path, links: int, name: str = "planar-test", home: bool = False) -> Path:
    """A robot file of two planar arms of `links` links each, written from scratch (its MJCF
    generated here, its mapping beside it): a robot that needs no code. With `home`, each arm's
    home pose (where the inverse kinematics starts) bends it toward the workspace's middle.
    Returns the mapping."""
    arms, motors, bodies = [], [], []
    for a, (sign, colour) in enumerate(((1, "0.2 0.4 0.8 1"), (-1, "0.8 0.4 0.2 1"))):
        chain = f'<site name="a{a}_tip" pos="0.5 0 0" size="0.02"/>'
        for k in reversed(range(links)):
            pos = "" if k == 0 else ' pos="0.5 0 0"'
            chain = (
                f'<body name="a{a}_l{k}"{pos}><joint name="a{a}_j{k}"/>'
                f'<inertial pos="0.2 0 0" mass="1" diaginertia="0.001 0.1 0.1"/>'
                f'<geom name="a{a}_l{k}" type="capsule" size="0.02" fromto="0 0 0 0.5 0 0" rgba="{colour}"/>'
                f"{chain}</body>"
            )
        bodies.append(f'<body name="a{a}_base" pos="{sign * 0.6} 0 0">{chain}</body>')
        motors += [f'<motor name="a{a}_m{k}" joint="a{a}_j{k}"/>' for k in range(links)]
        arms.append(a)
    xml = f"""<mujoco model="{name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0001" gravity="0 0 -9.8" integrator="implicitfast"/>
  <default><joint type="hinge" axis="0 0 1" damping="0"/><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <geom name="table" type="plane" pos="0 0.9 -0.08" size="2.4 1.8 0.1"/>
    <geom name="obstacle" type="cylinder" pos="0 1.4 0" size="0.025 0.04"/>
    <camera name="overview" pos="0 0.85 3.6" xyaxes="1 0 0 0 1 0"/>
    <camera name="oblique" pos="0 -0.9 2.0" xyaxes="1 0 0 0 0.725 0.689"/>
    {"".join(bodies)}
    <body name="bar" pos="-0.4 1.4 0">
      <joint name="bar_x" type="slide" axis="1 0 0" ref="-0.4"/>
      <joint name="bar_y" type="slide" axis="0 1 0" ref="1.4"/>
      <joint name="bar_yaw"/>
      <inertial pos="0 0 0" mass="1.5" diaginertia="0.01 0.01 0.01"/>
      <geom name="bar" type="box" size="0.125 0.03 0.02"/>
      <site name="bar_end0" pos="0.125 0 0"/><site name="bar_end1" pos="-0.125 0 0"/>
    </body>
  </worldbody>
  <equality>
    <weld name="a0_grasp" body1="a0_l{links - 1}" body2="bar" relpose="0.5 0 0 1 0 0 0"
          torquescale="0" active="false"/>
    <weld name="a1_grasp" body1="a1_l{links - 1}" body2="bar" relpose="0.5 0 0 1 0 0 0"
          torquescale="0" active="false"/>
  </equality>
  <actuator>{"".join(motors)}</actuator>
</mujoco>
"""
    (folder / f"{name}.xml").write_text(xml)
    quoted = lambda names: "[" + ", ".join(f'"{n}"' for n in names) + "]"  # noqa: E731
    lines = [
        f'name = "{name}"',
        f'summary = "two planar {links}-link arms"',
        f'mjcf = "{name}.xml"',
        "planar = true",
    ]
    lines += [
        "[payload]",
        'body = "bar"',
        'joints = ["bar_x", "bar_y", "bar_yaw"]',
        'grasp_sites = ["bar_end0", "bar_end1"]',
    ]
    for a in arms:
        lines += ["[[arms]]", f"joints = {quoted(f'a{a}_j{k}' for k in range(links))}"]
        lines += [f"motors = {quoted(f'a{a}_m{k}' for k in range(links))}"]
        lines += [f"links = {quoted(f'a{a}_l{k}' for k in range(links))}"]
        lines += [f'base = "a{a}_base"', f'tip = "a{a}_tip"', f'weld = "a{a}_grasp"']
        if home:  # the first joint up and in, the others bent by equal shares of 3 rad
            first, bend = (0.5, 3.0 / (links - 1)) if a == 0 else (math.pi - 0.5, -3.0 / (links - 1))
            lines += [f"home = {[first] + [bend] * (links - 1)}"]
    path = folder / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path
