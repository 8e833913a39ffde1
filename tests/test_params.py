import dataclasses

import pytest

from dar_mujoco import ParamsError, RobotParams, TaskGeometry


def test_defaults_are_table_1():
    p = RobotParams()
    assert p.link_mass == (1.5,) * 4
    assert p.link_inertia == (0.18,) * 4
    assert p.link_length == (1.2,) * 4
    assert p.com_distance == (0.48,) * 4
    assert p.damping == (110.0,) * 4
    assert (p.payload_length, p.base_distance, p.payload_mass) == (0.25, 1.2, 1.5)
    assert (p.friction_coefficient, p.gravity) == (0.35, 9.8)
    assert p.payload_inertia == pytest.approx(1.5 * 0.25**2 / 12)


def test_dynamic_coefficients_match_the_paper():
    a = RobotParams().dynamic_coefficients
    assert a[0] == pytest.approx(1.5 * 0.48**2 + 1.5 * 1.2**2 + 0.18)
    assert a[1] == pytest.approx(1.5 * 0.48**2 + 0.18)
    assert a[2] == pytest.approx(1.5 * 1.2 * 0.48)
    assert list(a[3:]) == pytest.approx(list(a[:3]))


def test_scalar_broadcasts_to_all_links_and_lists_are_kept():
    assert RobotParams(link_mass=2).link_mass == (2.0,) * 4
    assert RobotParams(damping=[1, 2, 3, 4]).damping == (1.0, 2.0, 3.0, 4.0)


def test_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        RobotParams().payload_mass = 3.0  # type: ignore[misc]


@pytest.mark.parametrize(
    "change, fragment",
    [
        ({"payload_mass": 0}, "payload_mass: must be > 0"),
        ({"link_length": -1}, "link_length: must be > 0"),
        ({"link_inertia": [0.1, 0.1, 0.0, 0.1]}, "link_inertia: must be > 0"),
        ({"damping": -1}, "damping: must be >= 0"),
        ({"payload_mass": float("inf")}, "payload_mass: must be finite"),
        ({"link_mass": [1, 2]}, "link_mass: expected a number or a list of 4"),
        ({"payload_mass": "3"}, "payload_mass: expected a number"),
        ({"gravity": True}, "gravity: expected a number"),
        ({"com_distance": 1.3}, "com_distance: link 1's centre of mass must lie on the link"),
        ({"payload_length": 10.0}, "payload_length: 10.0 m is longer than the two arms can hold"),
    ],
)
def test_bad_values_are_rejected_naming_the_field(change, fragment):
    with pytest.raises(ParamsError, match=fragment):
        RobotParams().replace(**change)


def test_replace_rejects_unknown_fields():
    with pytest.raises(ParamsError, match="unknown robot parameter"):
        RobotParams().replace(payload_mas=3)


def test_to_dict_round_trips():
    p = RobotParams(link_mass=(1, 2, 3, 4), payload_mass=2.0)
    assert RobotParams(**p.to_dict()) == p


def test_task_geometry_grasp_centre_is_between_the_reach_ends():
    assert list(TaskGeometry().grasp_center) == pytest.approx([-0.4, 1.4])
    with pytest.raises(ParamsError, match="carry_radius"):
        TaskGeometry(carry_radius=0)
