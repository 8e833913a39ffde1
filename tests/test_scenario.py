import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dar_mujoco.loop.scenario import (
    Scenario,
    ScenarioError,
    from_dict,
    load_scenario,
    mismatch,
    preset_names,
    to_toml,
    with_overrides,
)


def test_presets_are_bundled():
    assert {"paper", "paper-consistent", "uncertain", "grasp-aware"} <= set(preset_names())


def test_paper_keeps_the_printed_theta0_and_table_1():
    s = load_scenario("paper")
    assert s.initial.theta == pytest.approx((math.pi / 6, math.pi / 2, math.pi, -2 * math.pi / 3))
    assert s.robot == s.nominal and s.robot.payload_mass == 1.5
    assert (s.controller.lam, s.controller.c1, s.controller.c2, s.controller.c3) == (
        (15.0,) * 4,
        (122.0,) * 4,
        (122.0,) * 4,
        (152.0,) * 4,
    )
    assert s.controller.switching == "sign" and s.controller.rbf_gamma == 30.0
    assert s.disturbance.kind == "sine"


def test_uncertain_believes_table_1_but_is_heavier():
    s = load_scenario("uncertain")
    assert s.robot.payload_mass == 3.0 and s.nominal.payload_mass == 1.5
    assert s.robot.link_mass == (1.8,) * 4 and s.nominal.link_mass == (1.5,) * 4
    assert s.actuator.deadzone > 0 and s.actuator.saturation > 0 and s.sensor.noise_std > 0
    assert s.initial.theta == "reference"


def test_set_on_robot_changes_the_plant_alone():
    for preset in ("paper", "uncertain"):  # without [nominal], and with one
        base = load_scenario(preset)
        s = with_overrides(base, ["robot.payload_mass=2.5"])
        assert s.robot.payload_mass == 2.5 and s.nominal == base.nominal
        s = with_overrides(base, ["nominal.payload_mass=2.5"])
        assert s.nominal.payload_mass == 2.5 and s.robot == base.robot


def test_a_file_without_nominal_believes_its_own_robot(tmp_path):
    path = tmp_path / "heavy.toml"
    path.write_text("[robot]\npayload_mass = 2.5\n")
    s = load_scenario(path)
    assert s.robot.payload_mass == 2.5 and s.nominal == s.robot
    # on a base preset with its own belief, the file keeps that belief where it is silent
    path.write_text('base = "uncertain"\n[robot]\npayload_mass = 4.0\n')
    s = load_scenario(path)
    assert s.robot.payload_mass == 4.0 and s.nominal.payload_mass == 1.5


def test_mismatch_names_every_differing_field():
    assert mismatch(load_scenario("paper")) is None
    line = mismatch(load_scenario("uncertain"))
    assert line.count("\n") == 0 and "robot.payload_mass 3.0 (nominal 1.5)" in line
    assert "robot.link_mass [1.8, 1.8, 1.8, 1.8] (nominal [1.5, 1.5, 1.5, 1.5])" in line


def test_plugin_params_are_a_table_of_their_own(tmp_path):
    s = with_overrides(load_scenario("paper"), ["controller.params.my_gain=3", "controller.params.mode=fast"])
    assert s.controller.plugin_params() == {"my_gain": 3, "mode": "fast"}
    path = tmp_path / "mine.toml"
    path.write_text(to_toml(s))
    assert load_scenario(path).controller == s.controller  # written and read back
    again = with_overrides(load_scenario(path), ["controller.params.other=[1, 2]"])
    assert again.controller.plugin_params() == {"my_gain": 3, "mode": "fast", "other": [1, 2]}
    with pytest.raises(ScenarioError, match="controller.params.x: must be finite"):
        with_overrides(s, ["controller.params.x=nan"])
    with pytest.raises(ScenarioError, match="expected SECTION.KEY=VALUE"):
        with_overrides(s, ["robot.payload_mass.x=1"])


@pytest.mark.parametrize(
    "assignment, expect",
    [
        ("robot.payload_mass=3", lambda s: s.robot.payload_mass == 3.0),
        ("robot.link_mass=[1.5,1.8,1.5,1.8]", lambda s: s.robot.link_mass == (1.5, 1.8, 1.5, 1.8)),
        ("robot.damping=100", lambda s: s.robot.damping == (100.0,) * 4),
        ("nominal.payload_mass=2", lambda s: s.nominal.payload_mass == 2.0),
        ("time.timestep=5e-5", lambda s: s.time.timestep == 5e-5),
        ("time.control_period=1e-3", lambda s: s.time.control_period == 1e-3),
        ("time.duration=3", lambda s: s.time.duration == 3.0),
        ("reference.carry_duration=5", lambda s: s.reference.carry_duration == 5.0),
        ("reference.carry_timing=linear", lambda s: s.reference.carry_timing == "linear"),
        ('reference.carry_timing="linear"', lambda s: s.reference.carry_timing == "linear"),
        ("disturbance.kind=step", lambda s: s.disturbance.kind == "step"),
        ("disturbance.amplitude=20", lambda s: s.disturbance.amplitude == 20.0),
        ("actuator.deadzone=1.5", lambda s: s.actuator.deadzone == 1.5),
        ("actuator.saturation=500", lambda s: s.actuator.saturation == 500.0),
        ("sensor.noise_std=1e-4", lambda s: s.sensor.noise_std == 1e-4),
        ("seed=7", lambda s: s.seed == 7),
    ],
)
def test_documented_fields_can_be_set(assignment, expect):
    assert expect(with_overrides(load_scenario("paper"), [assignment]))


@pytest.mark.parametrize(
    "assignment, fragment",
    [
        ("robot.payload_mas=3", "robot.payload_mas: unknown setting (did you mean 'payload_mass'?)"),
        ("robot.payload_mass=-1", "robot.payload_mass: must be > 0"),
        ("robot.payload_mass=nan", "robot.payload_mass: must be finite"),
        ("robot.payload_mass=abc", "robot.payload_mass: expected a number"),
        ("robot.link_length=0", "robot.link_length: must be > 0"),
        ("time.timestep=0", "time.timestep: must be > 0"),
        ("time.control_period=5e-5", "time.control_period: must be >= time.timestep"),
        ("time.log_every=1.5", "time.log_every: expected an integer"),
        ("seed=-1", "seed: must be >= 0"),
        ("seed=true", "seed: expected an integer"),
        ("robot.payload_length=20", "robot.payload_length: 20.0 m is longer than the two arms can hold"),
        ("disturbance.kind=gust", "disturbance.kind: must be one of"),
        ("reference.carry_timing=cubic", "reference.carry_timing"),
        ("controller.c2=-1", "controller.c2"),
        ("grasp.anchor=glue", "grasp.anchor: must be current or nominal"),
        ("robots.payload_mass=1", "robots: unknown section (did you mean 'robot'?)"),
        ("payload_mass", "expected SECTION.KEY=VALUE"),
        ("a.b.c=1", "expected SECTION.KEY=VALUE"),
    ],
)
def test_bad_overrides_name_the_field(assignment, fragment):
    with pytest.raises(ScenarioError) as err:
        with_overrides(load_scenario("paper"), [assignment])
    assert fragment in str(err.value)
    assert "\n" not in str(err.value)


def test_boundary_layer_too_thin_for_the_control_period():
    with pytest.raises(ScenarioError, match="controller.boundary_layer"):
        with_overrides(
            load_scenario("paper"), ["controller.switching=sat", "controller.boundary_layer=0.001"]
        )


def test_malformed_toml_gives_the_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('name = "x"\n[robot]\npayload_mass = = 3\n')
    with pytest.raises(ScenarioError, match=r"malformed TOML: .*line 3"):
        load_scenario(path)


def test_unknown_preset_lists_the_presets():
    with pytest.raises(ScenarioError, match="not a preset .*paper"):
        load_scenario("nonesuch")


def test_file_scenario_with_base(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('base = "uncertain"\n[robot]\npayload_mass = 3.5\n')
    s = load_scenario(path)
    assert s.robot.payload_mass == 3.5 and s.actuator.deadzone > 0 and s.name == "mine"


@pytest.mark.parametrize("name", ["paper", "paper-consistent", "uncertain", "grasp-aware"])
def test_resolved_toml_round_trips(name):
    import tomllib

    s = load_scenario(name)
    again = from_dict(tomllib.loads(to_toml(s)))
    assert again == s


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=20), st.text(max_size=20))
def test_any_text_in_a_scenario_round_trips_through_its_toml(description, value):
    # multi-line descriptions, control characters, quotes, backslashes: written escaped, read back
    import tomllib

    s = with_overrides(load_scenario("paper"), ["time.duration=1"])
    doc = s.to_dict()
    doc["description"], doc["controller"]["params"] = description, {"mode": value, value or "k": 1}
    s = from_dict(doc)
    again = from_dict(tomllib.loads(to_toml(s)))
    assert again.description == description and again.controller.params == s.controller.params


_values = st.one_of(
    st.integers(-10, 10),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=5),
    st.booleans(),
    st.lists(st.floats(-5, 5), max_size=5),
)
_keys = st.sampled_from(
    [
        "payload_mass",
        "link_mass",
        "timestep",
        "kind",
        "theta",
        "c2",
        "seed",
        "bogus",
        "control_period",
        "carry_timing",
        "duration",
        "switching",
        "rbf_neurons",
    ]
)
_sections = st.sampled_from(
    [
        "robot",
        "nominal",
        "time",
        "reference",
        "initial",
        "grasp",
        "disturbance",
        "actuator",
        "sensor",
        "controller",
        "bogus",
    ]
)


@settings(max_examples=150, deadline=None)
@given(st.dictionaries(_sections, st.dictionaries(_keys, _values, max_size=3), max_size=3))
def test_fuzzed_documents_give_a_scenario_or_a_scenario_error(doc):
    try:
        assert isinstance(from_dict(doc), Scenario)
    except ScenarioError as exc:
        assert "\n" not in str(exc)


@settings(max_examples=150, deadline=None)
@given(st.text(max_size=40))
def test_fuzzed_set_strings_give_a_scenario_or_a_scenario_error(text):
    try:
        with_overrides(Scenario(), [text])
    except ScenarioError:
        pass


def test_a_control_period_too_large_for_a_ratio_is_refused_in_one_line():
    """control_period / timestep overflows to inf: refused as not a whole multiple, no OverflowError."""
    with pytest.raises(ScenarioError, match="must be a whole multiple of time.timestep"):
        with_overrides(load_scenario("paper"), ["time.control_period=1.797693134862316e+304"])
