import numpy as np
import pytest

from dar_mujoco import RobotParams
from dar_mujoco.robot.model import load_model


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
