"""The controllers: settings, batch axis, DSC on the exact model, grasp terms, RBFN, registry."""

import ast
import dataclasses
import subprocess
import sys
import textwrap
import types
import warnings
from importlib.metadata import EntryPoint
from pathlib import Path

import numpy as np
import pytest

import dar_mujoco.controllers as ctl
from dar_mujoco import ParamsError, analytic
from dar_mujoco.controllers import ControllerError, ControllerSettings, create, rbf_activations

BUILTINS = ["computed-torque", "dsc", "pd", "rbfn-dsc"]
DT = 1e-4
Q0 = np.array([0.3, 1.9, 2.8, -1.9])  # elbows out, well away from singularities
RATES = np.array([1.0, 1.3, 0.7, 1.1])  # rad/s of each joint's sine
AMP = 0.1


def make_reference(*, grasped: bool = False, ddpayload=(0.0, 0.0, 0.0), yaw: float = 0.0):
    """A RefSample-like reference, q_ref = Q0 + 0.1 sin(w t), vectorised over t."""

    def reference(t):
        t = np.asarray(t, dtype=float)
        a = t[..., None]
        shape = t.shape
        return types.SimpleNamespace(
            t=t,
            q=Q0 + AMP * np.sin(RATES * a),
            dq=AMP * RATES * np.cos(RATES * a),
            ddq=-AMP * RATES**2 * np.sin(RATES * a),
            tips=np.zeros(shape + (2, 2)),
            dtips=np.zeros(shape + (2, 2)),
            ddtips=np.zeros(shape + (2, 2)),
            payload=np.broadcast_to(np.array([0.0, 1.4, yaw]), shape + (3,)),
            dpayload=np.zeros(shape + (3,)),
            ddpayload=np.broadcast_to(np.asarray(ddpayload, dtype=float), shape + (3,)),
            phase=np.full(shape, 1 if grasped else 0),
            grasped=np.full(shape, grasped),
        )

    return reference


def started(name, params, *, n=1, settings=None, reference=None, seed=0, duration=1.0, period=DT):
    controller = create(name)
    reference = reference or make_reference()
    r0 = reference(0.0)
    controller.reset(
        n=n,
        nominal=params,
        settings=settings or ControllerSettings(),
        control_period=period,
        q0=np.tile(r0.q, (n, 1)),
        dq0=np.tile(r0.dq, (n, 1)),
        reference=reference,
        duration=duration,
        rng=np.random.default_rng(seed),
    )
    return controller


def off_reference_states(rng, n, ref):
    return ref.q + rng.normal(0, 0.05, (n, 4)), ref.dq + rng.normal(0, 0.2, (n, 4))


# ------------------------------------------------------------------------------------------
# Settings


def test_settings_defaults_are_table_1_and_the_documented_choices():
    s = ControllerSettings()
    assert (s.lam, s.c1, s.c2, s.c3) == ((15.0,) * 4, (122.0,) * 4, (122.0,) * 4, (152.0,) * 4)
    assert (s.kp, s.kd) == ((400.0,) * 4, (40.0,) * 4)
    assert (s.filter_tau, s.switching, s.boundary_layer) == (1e-3, "sign", 0.05)
    assert (s.rbf_neurons, s.rbf_centers, s.rbf_width, s.rbf_sigma, s.rbf_gamma) == (
        25,
        "reference",
        1.0,
        0.01,
        30.0,
    )
    assert s.rbfn_variant == "printed" and s.grasp_margin == 1.0
    assert s.squeeze_projection is False and s.rbfn_grasp_feedforward is False


def test_the_old_variant_name_paper_is_printed_with_a_note(caplog):
    with caplog.at_level("WARNING", logger="dar_mujoco"):
        assert ControllerSettings(rbfn_variant="paper").rbfn_variant == "printed"
    assert not caplog.records or "deprecated" in caplog.records[0].getMessage()


def test_minv_and_printed_command_alike_until_the_weights_differ(params, rng):
    """minv keeps eq. 35's command; only the update differs, so the first command (W = 0) and
    the first network output agree, and the weights part after the first update."""
    reference = make_reference()
    printed = started("rbfn-dsc", params, n=2, reference=reference)
    minv = started(
        "rbfn-dsc", params, n=2, settings=ControllerSettings(rbfn_variant="minv"), reference=reference
    )
    ref = reference(0.0)
    q, dq = off_reference_states(rng, 2, ref)
    assert np.array_equal(printed.compute(0.0, q, dq, ref), minv.compute(0.0, q, dq, ref))
    assert not np.allclose(printed.weights, minv.weights)


def test_settings_broadcast_scalars_and_keep_four_numbers():
    s = ControllerSettings(c1=100, kd=[1, 2, 3, 4])
    assert s.c1 == (100.0,) * 4 and all(isinstance(v, float) for v in s.c1)
    assert s.kd == (1.0, 2.0, 3.0, 4.0)
    assert dataclasses.replace(s, lam=np.array([1, 2, 3, 4])).lam == (1.0, 2.0, 3.0, 4.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.c1 = (1.0,) * 4  # type: ignore[misc]


@pytest.mark.parametrize(
    "change, start",
    [
        ({"c2": -1.0}, "c2: must be >= 0, got"),
        ({"c1": [1, 2, 0, 4]}, "c1: must be > 0"),
        ({"lam": 0}, "lam: must be > 0"),
        ({"c3": -5}, "c3: must be > 0"),
        ({"c3": float("nan")}, "c3: must be finite"),
        ({"c1": [1, 2]}, "c1: expected a number or a list of 4"),
        ({"kp": -1}, "kp: must be >= 0"),
        ({"kd": float("inf")}, "kd: must be finite"),
        ({"filter_tau": 0.0}, "filter_tau: must be > 0"),
        ({"boundary_layer": -0.1}, "boundary_layer: must be > 0"),
        ({"rbf_width": 0}, "rbf_width: must be > 0"),
        ({"rbf_sigma": -0.01}, "rbf_sigma: must be >= 0"),
        ({"rbf_gamma": -1}, "rbf_gamma: must be >= 0"),
        ({"rbf_gamma": "30"}, "rbf_gamma: expected a number"),
        ({"grasp_margin": 0}, "grasp_margin: must be > 0"),
        ({"rbf_neurons": 0}, "rbf_neurons: must be an integer >= 1"),
        ({"rbf_neurons": 2.5}, "rbf_neurons: must be an integer >= 1"),
        ({"rbf_neurons": True}, "rbf_neurons: must be an integer >= 1"),
        ({"switching": "foo"}, "switching: must be one of sign, sat, tanh, got 'foo'"),
        ({"rbf_centers": "grid"}, "rbf_centers: must be one of reference, random"),
        ({"rbfn_variant": "A"}, "rbfn_variant: must be one of printed, delta, minv"),
        ({"squeeze_projection": "yes"}, "squeeze_projection: must be true or false"),
        ({"rbfn_grasp_feedforward": 1}, "rbfn_grasp_feedforward: must be true or false"),
    ],
)
def test_settings_reject_bad_values_naming_the_field_first(change, start):
    with pytest.raises(ParamsError) as info:
        ControllerSettings(**change).for_joints(4)  # a per-joint list's length is the robot's
    assert str(info.value).startswith(start), str(info.value)


def test_settings_zero_is_allowed_where_documented():
    s = ControllerSettings(c2=0, kp=0, kd=0, rbf_sigma=0, rbf_gamma=0)
    assert s.c2 == (0.0,) * 4 and s.rbf_gamma == 0.0


def test_settings_replace_and_to_dict_round_trip():
    s = ControllerSettings().replace(c2=[1, 2, 3, 4], switching="tanh")
    assert ControllerSettings(**s.to_dict()) == s
    with pytest.raises(ParamsError, match="unknown controller setting"):
        s.replace(c4=1.0)


def test_validate_timing_boundary_layer():
    s = ControllerSettings(switching="sat", c2=122.0, boundary_layer=0.05)
    s.validate_timing(1e-4)  # (c2/phi) dt = 0.244
    with pytest.raises(ParamsError) as info:
        s.validate_timing(1e-3)  # 2.44
    assert str(info.value).startswith("boundary_layer: (c2/φ)·dt = 2.44")
    with pytest.raises(ParamsError, match="^boundary_layer:"):
        s.replace(switching="tanh").validate_timing(1e-3)
    ControllerSettings(switching="sign").validate_timing(1e-3)  # sign has no boundary layer


def test_validate_timing_filter_constant():
    s = ControllerSettings(filter_tau=1e-3)
    s.validate_timing(2e-3)  # tau = dt/2 is the limit
    with pytest.raises(ParamsError) as info:
        s.validate_timing(2.5e-3)
    assert str(info.value).startswith("filter_tau: ")
    assert "control_period/2" in str(info.value)


def test_dsc_reset_checks_the_timing(params):
    with pytest.raises(ParamsError, match="^boundary_layer"):
        started("dsc", params, settings=ControllerSettings(switching="sat"), period=1e-3)


# ------------------------------------------------------------------------------------------
# The batch axis


@pytest.mark.parametrize("name", BUILTINS)
@pytest.mark.parametrize("grasped", [False, True])
def test_a_batch_is_row_by_row_the_same_as_single_runs(name, grasped, asym, rng):
    settings = ControllerSettings(grasp_margin=1.2, squeeze_projection=True, rbfn_grasp_feedforward=True)
    reference = make_reference(grasped=grasped, ddpayload=(0.4, -0.7, 0.0))
    batch = started(name, asym, n=3, settings=settings, reference=reference)
    singles = [started(name, asym, n=1, settings=settings, reference=reference) for _ in range(3)]
    for k in range(5):
        t = k * DT
        ref = reference(t)
        q, dq = off_reference_states(rng, 3, ref)
        u = batch.compute(t, q, dq, ref)
        assert u.shape == (3, 4)
        extras = batch.extras()
        for i, single in enumerate(singles):
            assert np.array_equal(single.compute(t, q[i : i + 1], dq[i : i + 1], ref)[0], u[i])
            for key, value in single.extras().items():
                assert np.array_equal(value[0], extras[key][i]), key
    assert set(extras) == set(singles[0].extras())


@pytest.mark.parametrize("name", BUILTINS)
def test_one_bad_simulation_of_a_batch_fails_alone(name, asym, rng):
    from dar_mujoco.core.layouts import IO, Stop
    from dar_mujoco.core.loop import loop_io

    reference = make_reference(grasped=True, ddpayload=(0.4, -0.7, 0.0))
    batch = started(name, asym, n=3, reference=reference)
    single = started(name, asym, n=1, reference=reference)
    io, io1 = loop_io(3), loop_io(1)
    u, u1, ctrl, ctrl1 = np.zeros((3, 4)), np.zeros((1, 4)), np.zeros((3, 4)), np.zeros((1, 4))
    for k in range(4):
        ref = reference(k * DT)
        rows = np.atleast_2d(batch.reference_rows(ref))
        q, dq = off_reference_states(rng, 3, ref)
        if k >= 2:
            q[1, 2] = np.nan  # simulation 1 goes bad at the third step
        code = batch.law.step(q, dq, rows, 0, u, io, ctrl)
        assert single.law.step(q[2:], dq[2:], rows, 0, u1, io1, ctrl1) == Stop.OK
        assert code == (Stop.BAD_STATE if k == 2 else Stop.OK)  # reported once, when it fails
        np.testing.assert_array_equal(u[2], u1[0])  # the others go on as alone
        np.testing.assert_array_equal(ctrl[2], ctrl1[0])
    assert io[:, IO.at.status].tolist() == [Stop.OK, Stop.BAD_STATE, Stop.OK]
    assert np.all(ctrl[1] == 0) and io[1, IO.at.count] == 2  # frozen at zero torque from then on


def test_compute_checks_shapes_and_reset(params):
    controller = create("dsc")
    ref = make_reference()(0.0)
    with pytest.raises(ControllerError, match="before reset"):
        controller.compute(0.0, ref.q[None], ref.dq[None], ref)
    controller = started("dsc", params, n=2)
    with pytest.raises(ControllerError, match=r"q must have shape \(2, 4\)"):
        controller.compute(0.0, ref.q[None], ref.dq[None], ref)


# ------------------------------------------------------------------------------------------
# DSC on the exact nominal model


def simulate(controller, params, q0, dq0, reference, *, duration, dt=DT):
    """RK4 of the free arms under the controller's zero-order-held command; errors, s and u."""
    q, dq = q0.copy(), dq0.copy()
    errors, surfaces, commands = [], [], []

    def f(q, dq, u):
        return dq, analytic.forward_dynamics(q, dq, u, params)

    for k in range(int(round(duration / dt))):
        t = k * dt
        u = controller.compute(t, q, dq, reference(t))
        k1 = f(q, dq, u)
        k2 = f(q + dt / 2 * k1[0], dq + dt / 2 * k1[1], u)
        k3 = f(q + dt / 2 * k2[0], dq + dt / 2 * k2[1], u)
        k4 = f(q + dt * k3[0], dq + dt * k3[1], u)
        q = q + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        dq = dq + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        surfaces.append(controller.extras()["s"])
        commands.append(u)
        errors.append(q - reference(t + dt).q)
    return np.array(errors), np.array(surfaces), np.array(commands)


@pytest.fixture(scope="module")
def dsc_runs():
    """DSC on the exact nominal model for 0.3 s: sim 0 starts on the reference, sim 1 0.5 rad/s off."""
    from dar_mujoco import RobotParams

    params, reference = RobotParams(), make_reference()
    r0 = reference(0.0)
    q0, dq0 = np.stack([r0.q, r0.q]), np.stack([r0.dq, r0.dq + 0.5])
    runs = {}
    for switching in ("sign", "sat"):
        controller = started("dsc", params, n=2, settings=ControllerSettings(switching=switching))
        runs[switching] = simulate(controller, params, q0, dq0, reference, duration=0.3)
    return runs


def test_dsc_tracks_the_reference_on_the_exact_model(dsc_runs):
    for errors, _, _ in dsc_runs.values():
        assert np.abs(errors[:, 0]).max() < 1e-3  # started on the reference
        assert np.abs(errors[:, 1]).max() < 1e-2  # started 0.5 rad/s off
        assert np.abs(errors[1000:, 1]).max() < 1e-4


def test_dsc_sliding_surface_obeys_s_dot_equal_minus_c2_sign_minus_c3_s(dsc_runs):
    """Eq. 28: from s0 = 0.5, s(t) = (s0 + c2/c3) exp(-c3 t) - c2/c3 until it reaches 0 (3.2 ms)."""
    _, surfaces, _ = dsc_runs["sign"]
    c2, c3, s0 = 122.0, 152.0, 0.5
    assert np.allclose(surfaces[0, 1], s0)
    for k in (5, 10, 20):  # the extras hold s at the instant of each command, t = k dt
        predicted = (s0 + c2 / c3) * np.exp(-c3 * k * DT) - c2 / c3
        assert np.allclose(surfaces[k, 1], predicted, rtol=0.03), (k, surfaces[k, 1], predicted)
        # without the switching term it would be far slower
        assert np.all(surfaces[k, 1] < 0.9 * s0 * np.exp(-c3 * k * DT))
    # then it chatters inside a band of about c2 dt
    assert np.abs(surfaces[100:]).max() < c2 * DT


def test_saturated_switching_chatters_far_less_than_sign(dsc_runs):
    chatter = {k: np.abs(np.diff(u[1000:], axis=0)).mean() for k, (_, _, u) in dsc_runs.items()}
    assert chatter["sign"] > 1.0  # N m per step: sign(s) flips every few steps
    assert chatter["sat"] < 1e-3 * chatter["sign"]
    _, surfaces, _ = dsc_runs["sat"]
    assert np.abs(surfaces[1000:]).max() < 1e-4


def test_dsc_filter_starts_at_alpha_and_follows_the_exact_exponential(params, rng):
    """alpha_2f(0) = alpha(0), then alpha_2f += (1 - exp(-T/tau)) (alpha - alpha_2f) each period."""
    tau = 2e-3
    settings = ControllerSettings(lam=[10, 12, 14, 16], c1=[100, 110, 120, 130], filter_tau=tau)
    lam, c1 = np.array(settings.lam), np.array(settings.c1)
    controller = started("dsc", params, settings=settings)
    reference = make_reference()
    alpha_f = None
    for k in range(4):
        ref = reference(k * DT)
        q, dq = off_reference_states(rng, 1, ref)
        controller.compute(k * DT, q, dq, ref)
        alpha = ref.dq - c1 * (q - ref.q)
        alpha_f = alpha if alpha_f is None else alpha_f
        assert np.allclose(controller.extras()["s"], lam * (q - ref.q) + dq - alpha_f, rtol=1e-12)
        alpha_f = alpha_f + (1 - np.exp(-DT / tau)) * (alpha - alpha_f)


# ------------------------------------------------------------------------------------------
# The grasp: feed-forward and squeeze projection


def eq_8_10(ddpayload, params, margin):
    """F = [F1, Fs1y, F2, Fs2y] written out from eq. 8/10, with the margin on the squeeze."""
    m, mu, g = params.payload_mass, params.friction_coefficient, params.gravity
    xdd, ydd = ddpayload[0], ddpayload[1]
    squeeze = margin / mu * np.sqrt((m * ydd / 2) ** 2 + (m * g / 2) ** 2)
    f1, f2 = (squeeze, squeeze + m * xdd) if xdd >= 0 else (squeeze - m * xdd, squeeze)
    return np.array([f1, m * ydd / 2, f2, m * ydd / 2])


def tau_of(q, force, params):
    """tau_F = J_std^T [F1, -Fs1y, -F2, -Fs2y] (ERRATA), payload level, (n, 4)."""
    tips = np.array([force[0], -force[1], -force[2], -force[3]])
    return np.einsum("nji,j->ni", analytic.tip_jacobians(q, params), tips)


@pytest.mark.parametrize("name", ["dsc", "computed-torque", "rbfn-dsc"])
@pytest.mark.parametrize("ddpayload", [(0.6, -0.9, 0.0), (-0.8, 0.3, 0.0)])
def test_grasped_reference_adds_minus_tau_of_eq_8_10(name, ddpayload, asym, rng):
    margin = 1.3
    settings = ControllerSettings(grasp_margin=margin, rbfn_grasp_feedforward=True)
    free, held = make_reference(), make_reference(grasped=True, ddpayload=ddpayload)
    ref_free, ref_held = free(0.5), held(0.5)
    q, dq = off_reference_states(rng, 2, ref_free)
    u_free = started(name, asym, n=2, settings=settings, reference=free).compute(0.5, q, dq, ref_free)
    u_held = started(name, asym, n=2, settings=settings, reference=held).compute(0.5, q, dq, ref_held)
    expected = -tau_of(q, eq_8_10(ddpayload, asym, margin), asym)
    assert np.abs(expected).max() > 1.0
    assert np.allclose(u_held - u_free, expected, rtol=1e-12, atol=1e-9)


# a changed value of every setting, from a base where each is live (sat switching with a wide
# boundary layer reads it, the feed-forward reads the grasp margin)
READ_BASE = dict(switching="sat", boundary_layer=1.0, rbfn_grasp_feedforward=True)
CHANGED = dict(
    lam=20.0, c1=100.0, c2=150.0, c3=120.0, filter_tau=2e-3, switching="tanh", boundary_layer=2.0,
    kp=300.0, kd=30.0, rbf_neurons=9, rbf_centers="random", rbf_width=0.5, rbf_normalized=False,
    rbf_sigma=0.1, rbf_gamma=60.0, rbfn_variant="delta", grasp_margin=1.5, squeeze_projection=True,
    rbfn_grasp_feedforward=False,
)  # fmt: skip


def test_changed_settings_cover_every_built_in_setting():
    fields = {f.name for f in dataclasses.fields(ControllerSettings)} - {"params"}
    assert set(CHANGED) == fields


@pytest.mark.parametrize("name", BUILTINS)
def test_a_law_reads_exactly_the_settings_it_declares(name, params, rng):
    """Changing a setting in `reads` changes the commands of a few control steps; changing any
    other leaves them equal, bit for bit (dar tune refuses to tune those)."""
    held = make_reference(grasped=True, ddpayload=(0.6, -0.9, 0.0), yaw=0.2)

    times = (0.5, 0.5001, 0.5002)
    states = [off_reference_states(rng, 2, held(t)) for t in times]

    def commands(**change):
        settings = ControllerSettings(**{**READ_BASE, **change})
        law = started(name, params, n=2, reference=held, settings=settings)
        return np.stack([law.compute(t, q, dq, held(t)) for t, (q, dq) in zip(times, states, strict=True)])

    base = commands()
    reads = {f for f, value in CHANGED.items() if not np.array_equal(commands(**{f: value}), base)}
    assert reads == set(create(name).reads)


def test_rbfn_has_no_grasp_model_unless_asked(params, rng):
    held = make_reference(grasped=True, ddpayload=(0.6, -0.9, 0.0))
    ref = held(0.5)
    q, dq = off_reference_states(rng, 2, ref)
    plain = started("rbfn-dsc", params, n=2, reference=held).compute(0.5, q, dq, ref)
    free = make_reference()
    same = started("rbfn-dsc", params, n=2, reference=free).compute(0.5, q, dq, free(0.5))
    assert np.array_equal(plain, same)


def test_pd_is_plain_pd_without_a_grasp_model(params, rng):
    held = make_reference(grasped=True, ddpayload=(0.6, -0.9, 0.0))
    q, dq = off_reference_states(rng, 2, held(0.5))
    u = started("pd", params, n=2, reference=held).compute(0.5, q, dq, held(0.5))
    ref = held(0.5)
    assert np.allclose(u, -400 * (q - ref.q) - 40 * (dq - ref.dq))


def test_computed_torque_imposes_the_error_dynamics_on_the_exact_model(asym, rng):
    """With the nominal model exact, q_dd = ddq_ref - kp e - kd e_dot, grasp forces included."""
    settings = ControllerSettings(kp=[100, 200, 300, 400], kd=[10, 20, 30, 40], grasp_margin=1.1)
    held = make_reference(grasped=True, ddpayload=(-0.3, 0.5, 0.0))
    ref = held(0.7)
    q, dq = off_reference_states(rng, 3, ref)
    u = started("computed-torque", asym, n=3, settings=settings, reference=held).compute(0.7, q, dq, ref)
    tau_f = tau_of(q, eq_8_10(ref.ddpayload, asym, 1.1), asym)
    acc = analytic.forward_dynamics(q, dq, u, asym, joint_force=tau_f)
    e, de = q - ref.q, dq - ref.dq
    assert np.allclose(acc, ref.ddq - np.array(settings.kp) * e - np.array(settings.kd) * de, atol=1e-9)


def finite_difference_squeeze_direction(q, params, h=1e-6):
    g = np.zeros_like(q)
    for j in range(4):
        step = np.zeros(4)
        step[j] = h

        def dist(x):
            tips = analytic.tip_positions(x, params)
            return np.linalg.norm(tips[:, 0] - tips[:, 1], axis=-1)

        g[:, j] = (dist(q + step) - dist(q - step)) / (2 * h)
    return g


def test_squeeze_direction_is_the_gradient_of_the_tip_distance(asym, rng):
    q = Q0 + rng.normal(0, 0.3, (6, 4))
    assert np.allclose(
        ctl.squeeze_direction(q, asym), finite_difference_squeeze_direction(q, asym), atol=1e-8
    )


@pytest.mark.parametrize("name", ["dsc", "rbfn-dsc", "computed-torque", "pd"])
def test_squeeze_projection_makes_the_feedback_orthogonal_to_g(name, asym, rng):
    held = make_reference(grasped=True, ddpayload=(0.6, -0.9, 0.0))
    ref = held(0.5)
    q, dq = off_reference_states(rng, 4, ref)
    g = finite_difference_squeeze_direction(q, asym)
    # The model part each law adds to its feedback (-K, or nothing for pd; rbfn-dsc with its
    # feed-forward and W = 0 at the first step is DSC with -tau_F only).
    tau_f = tau_of(q, eq_8_10(ref.ddpayload, asym, 1.0), asym)
    model = {
        "dsc": -tau_f + analytic.coriolis(q, dq, asym) + analytic.damping_torque(dq, asym),
        "computed-torque": -tau_f + analytic.coriolis(q, dq, asym) + analytic.damping_torque(dq, asym),
        "rbfn-dsc": -tau_f,
        "pd": 0.0,
    }[name]
    feedback = {}
    for on in (False, True):
        settings = ControllerSettings(squeeze_projection=on, rbfn_grasp_feedforward=True)
        u = started(name, asym, n=4, settings=settings, reference=held).compute(0.5, q, dq, ref)
        feedback[on] = u - model
    cos = lambda a: np.sum(a * g, -1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(g, axis=-1)  # noqa: E731
    assert np.all(np.abs(cos(feedback[True])) < 1e-6)
    assert np.all(np.abs(cos(feedback[False])) > 1e-3)  # the test can fail
    # only the component along g went
    removed = feedback[False] - feedback[True]
    assert np.allclose(np.abs(cos(removed)), 1.0)


def test_squeeze_projection_waits_for_the_grasp(params, rng):
    free = make_reference()
    ref = free(0.5)
    q, dq = off_reference_states(rng, 2, ref)
    on = started("dsc", params, n=2, settings=ControllerSettings(squeeze_projection=True), reference=free)
    off = started("dsc", params, n=2, reference=free)
    assert np.array_equal(on.compute(0.5, q, dq, ref), off.compute(0.5, q, dq, ref))


def test_project_out_leaves_rows_with_zero_direction():
    u = np.array([[1.0, 2.0, 3.0, 4.0], [1.0, 0.0, 0.0, 0.0]])
    g = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0]])
    assert np.allclose(ctl.project_out(u, g), [[1, 2, 3, 4], [0.5, -0.5, 0, 0]])


# ------------------------------------------------------------------------------------------
# RBFN-DSC


def test_rbf_activations_sum_to_one_and_peak_at_the_nearest_centre(rng):
    centers = rng.normal(0, 1, (7, 8))
    x = centers[3] + rng.normal(0, 0.01, (5, 8))
    h = rbf_activations(x, centers, 0.5)
    assert h.shape == (5, 7) and np.allclose(h.sum(-1), 1.0)
    assert np.all(np.argmax(h, -1) == 3)
    # eq. 33 with the minus sign: h_i proportional to exp(-D_i / b^2)
    d = np.sum((x[:, None] - centers) ** 2, -1)
    assert np.allclose(h, np.exp(-d / 0.25) / np.exp(-d / 0.25).sum(-1, keepdims=True))


def test_plain_rbf_activations_are_the_gaussians_themselves(params, rng):
    centers = rng.normal(0, 1, (7, 8))
    x = centers[3] + rng.normal(0, 0.3, (5, 8))
    d = np.sum((x[:, None] - centers) ** 2, -1)
    np.testing.assert_allclose(
        rbf_activations(x, centers, 0.5, normalized=False), np.exp(-d / 0.25), rtol=1e-12
    )
    # the law uses them: after one update from W = 0, W^T h2 = Gamma T s1 (h1 . h2)
    reference, gamma = make_reference(), 3000.0
    settings = ControllerSettings(rbf_normalized=False, rbf_gamma=gamma, rbf_sigma=0.0)
    plain = started("rbfn-dsc", params, n=1, settings=settings, reference=reference)
    states = [off_reference_states(rng, 1, reference(k * DT)) for k in range(2)]
    plain.compute(0.0, *states[0], reference(0.0))
    s1 = plain.extras()["s"].copy()
    plain.compute(DT, *states[1], reference(DT))
    h1, h2 = (rbf_activations(np.concatenate(x, -1), plain.centers, 1.0, normalized=False) for x in states)
    expected = gamma * DT * s1 * np.sum(h1 * h2)
    np.testing.assert_allclose(plain.extras()["network_output"], expected, rtol=1e-10)


def test_rbf_activations_stay_finite_far_from_every_centre(rng):
    centers = rng.normal(0, 1, (7, 8))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        far = rbf_activations(centers[2] * 1e6, centers, 1.0)  # exp(-D/b^2) is 0 for every centre
        assert np.all(np.isfinite(far)) and far.sum() == pytest.approx(1.0)
        assert np.argmax(far) == 2
        overflow = rbf_activations(np.full(8, 1e200), centers, 1.0)  # D overflows to inf
        assert np.all(np.isfinite(overflow)) and overflow.sum() == pytest.approx(1.0)
        assert np.all(np.isnan(rbf_activations(np.full(8, np.nan), centers, 1.0)))


def test_rbf_centres_lie_along_the_reference(params):
    settings = ControllerSettings(rbf_neurons=9)
    controller = started("rbfn-dsc", params, settings=settings, duration=2.0)
    ref = make_reference()(np.linspace(0, 2.0, 9))
    assert np.allclose(controller.centers, np.concatenate([ref.q, ref.dq], -1))


def test_random_rbf_centres_fill_the_reference_box_from_the_rng(params):
    settings = ControllerSettings(rbf_neurons=200, rbf_centers="random")
    a = started("rbfn-dsc", params, settings=settings, duration=3.0, seed=5).centers
    b = started("rbfn-dsc", params, settings=settings, duration=3.0, seed=5).centers
    c = started("rbfn-dsc", params, settings=settings, duration=3.0, seed=6).centers
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    ref = make_reference()(np.linspace(0, 3.0, 5001))
    dense = np.concatenate([ref.q, ref.dq], -1)
    lo, hi = dense.min(0), dense.max(0)
    assert np.all(a >= lo - 1e-6) and np.all(a <= hi + 1e-6)
    assert np.all(a.max(0) - a.min(0) > 0.8 * (hi - lo))  # it fills the box, not a corner


def step_rbfn(controller, q, dq, ref, steps, t0=0.5):
    out = []
    for k in range(steps):
        controller.compute(t0 + k * DT, q, dq, ref)
        out.append(controller.extras())
    return out


def test_rbfn_weights_start_at_zero_and_grow_under_persistent_s(params):
    reference = make_reference()
    ref = reference(0.5)
    q, dq = ref.q[None] + 0.01, ref.dq[None]  # held off the reference: s stays positive
    controller = started("rbfn-dsc", params, reference=reference)
    extras = step_rbfn(controller, q, dq, ref, 20)
    assert extras[0]["w_norm"][0] == 0.0 and np.all(extras[0]["network_output"] == 0.0)
    norms = np.array([e["w_norm"][0] for e in extras])
    assert np.all(np.diff(norms) > 0)
    # W^T h grows along s (eq. 34: W_dot = Gamma h s^T)
    last = extras[-1]
    assert np.sum(last["network_output"] * last["s"]) > 0


@pytest.mark.parametrize("variant", ["printed", "minv", "delta"])
def test_rbfn_adaptation_is_one_euler_step_of_its_update(params, rng, variant):
    """printed and delta: eq. 34, W_dot = Gamma (h s^T - varsigma |s| W); minv (reading A):
    W_dot = Gamma (h s^T M^-1 - varsigma |s| W), M the nominal mass matrix at the measured q."""
    gamma, sigma, b = 30.0, 0.5, 1.0
    settings = ControllerSettings(
        rbf_gamma=gamma, rbf_sigma=sigma, rbf_width=b, rbf_neurons=6, rbfn_variant=variant
    )
    reference = make_reference()
    controller = started("rbfn-dsc", params, n=2, settings=settings, reference=reference)
    w = np.zeros((2, 6, 4))
    for k in range(3):
        ref = reference(k * DT)
        q, dq = off_reference_states(rng, 2, ref)
        controller.compute(k * DT, q, dq, ref)
        h = rbf_activations(np.concatenate([q, dq], -1), controller.centers, b)
        extras = controller.extras()
        assert np.allclose(controller.law.view("h"), h, rtol=1e-12, atol=1e-15)  # the law's named activations
        assert np.allclose(extras["network_output"], np.einsum("nij,ni->nj", w, h), atol=1e-14)
        assert np.allclose(extras["w_norm"], np.linalg.norm(w, axis=(1, 2)))
        s = extras["s"]
        driven = (
            np.linalg.solve(analytic.mass_matrix(q, params), s[..., None])[..., 0] if variant == "minv" else s
        )
        w = w + DT * gamma * (
            h[:, :, None] * driven[:, None, :] - sigma * np.linalg.norm(s, axis=-1)[:, None, None] * w
        )
    assert np.abs(w).max() > 1e-6  # the weights did move


def test_rbfn_without_adaptation_is_dsc_without_k(params, rng):
    reference = make_reference()
    settings = ControllerSettings(rbf_gamma=0.0)
    rbfn = started("rbfn-dsc", params, n=3, settings=settings, reference=reference)
    dsc = started("dsc", params, n=3, settings=settings, reference=reference)
    for k in range(5):
        ref = reference(k * DT)
        q, dq = off_reference_states(rng, 3, ref)
        u_rbfn, u_dsc = rbfn.compute(k * DT, q, dq, ref), dsc.compute(k * DT, q, dq, ref)
        assert np.all(rbfn.extras()["network_output"] == 0.0)
        k_nominal = -analytic.coriolis(q, dq, params) - analytic.damping_torque(dq, params)
        assert np.allclose(u_rbfn, u_dsc + k_nominal, rtol=1e-12, atol=1e-9)


def test_rbfn_printed_and_delta_variants_differ_by_m_on_the_network_output(params, rng):
    reference = make_reference()
    paper = started("rbfn-dsc", params, n=2, reference=reference)  # the default: printed
    delta = started(
        "rbfn-dsc", params, n=2, settings=ControllerSettings(rbfn_variant="delta"), reference=reference
    )
    for k in range(6):
        ref = reference(k * DT)
        q, dq = off_reference_states(rng, 2, ref)
        u_paper, u_delta = paper.compute(k * DT, q, dq, ref), delta.compute(k * DT, q, dq, ref)
        out = paper.extras()["network_output"]
        assert np.array_equal(out, delta.extras()["network_output"])  # eq. 34 is shared
        mass = analytic.mass_matrix(q, params)
        expected = np.einsum("nij,nj->ni", mass, out) - out
        assert np.allclose(u_paper - u_delta, expected, rtol=1e-9, atol=1e-9)
    assert np.abs(out).max() > 1e-3  # the network did speak


# ------------------------------------------------------------------------------------------
# The registry


def test_available_lists_the_built_ins():
    assert set(BUILTINS) <= set(ctl.available())
    assert ctl.available() == sorted(ctl.available())


@pytest.mark.parametrize("name", BUILTINS)
def test_create_builds_each_built_in(name):
    controller = create(name)
    assert controller.name == name
    assert isinstance(controller, ctl.Controller)
    assert create(name) is not controller


def test_unknown_name_lists_the_available_ones():
    with pytest.raises(ControllerError) as info:
        create("nope")
    assert str(info.value) == "unknown controller 'nope'; available: computed-torque, dsc, pd, rbfn-dsc"
    with pytest.raises(ControllerError) as info:
        ctl.create("rbfn_dsc")
    assert str(info.value).startswith("unknown controller 'rbfn_dsc'; did you mean 'rbfn-dsc'? available: ")


def test_a_plugin_that_fails_to_import_gives_one_line():
    with pytest.raises(ControllerError) as info:
        create("no_such_pkg.mod:Cls")
    message = str(info.value)
    assert "\n" not in message and "no_such_pkg" in message


PLUGIN = """
import numpy as np

class MyCtl:
    name = "mine"

    def reset(self, *, n, **kwargs):
        self.n = n

    def compute(self, t, q, dq, ref):
        return np.zeros((self.n, 4))

    def extras(self):
        return {}

class NotACtl:
    def reset(self, **kwargs):
        pass

class Broken:
    def __init__(self):
        raise RuntimeError("first line\\nsecond line")
"""


@pytest.fixture
def plugin_module(tmp_path, monkeypatch):
    (tmp_path / "mymod_ctl_plugin.py").write_text(textwrap.dedent(PLUGIN))
    (tmp_path / "mymod_bad_plugin.py").write_text("raise ImportError('boom\\nmore')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "mymod_ctl_plugin"
    for name in ("mymod_ctl_plugin", "mymod_bad_plugin"):
        sys.modules.pop(name, None)


def test_create_imports_a_module_class(plugin_module, params):
    controller = create(f"{plugin_module}:MyCtl")
    assert controller.name == "mine" and isinstance(controller, ctl.Controller)


@pytest.mark.parametrize(
    "spec, fragment",
    [
        ("mymod_ctl_plugin:NotACtl", "lacks compute, extras"),
        ("mymod_ctl_plugin:Missing", "has no attribute 'Missing'"),
        ("mymod_ctl_plugin:Broken", "RuntimeError: first line"),
        ("mymod_bad_plugin:X", "ImportError: boom"),
        ("mymod_ctl_plugin:", "expected a name or 'package.module:Class'"),
    ],
)
def test_bad_plugins_are_rejected_in_one_line(plugin_module, spec, fragment):
    with pytest.raises(ControllerError) as info:
        create(spec)
    assert fragment in str(info.value) and "\n" not in str(info.value)


def test_entry_point_plugins_are_listed_and_created(plugin_module, monkeypatch):
    import dar_mujoco.controllers.registry as registry

    points = [
        EntryPoint(name="my-law", value=f"{plugin_module}:MyCtl", group=ctl.ENTRY_POINT_GROUP),
        EntryPoint(name="bad-law", value="no_such_pkg_xyz:Cls", group=ctl.ENTRY_POINT_GROUP),
    ]
    monkeypatch.setattr(registry, "entry_points", lambda group: [p for p in points if p.group == group])
    assert {"my-law", "bad-law"} <= set(ctl.available())
    assert create("my-law").name == "mine"
    with pytest.raises(ControllerError, match="no_such_pkg_xyz") as info:
        create("bad-law")
    assert "\n" not in str(info.value)


# ------------------------------------------------------------------------------------------
# No controller knows the plant


def test_no_controller_module_imports_mujoco():
    """Nor do the modules of the compiled core that they build their laws from."""
    folder = Path(ctl.__file__).parent
    sources = sorted(folder.glob("*.py"))
    assert {p.name for p in sources} >= {"base.py", "dsc.py", "rbfn_dsc.py", "registry.py"}
    core = folder.parent / "core"
    sources += [core / f"{name}.py" for name in ("layouts", "arm", "laws", "loop", "checks")]
    for path in sources:
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            assert not any(n.split(".")[0] == "mujoco" for n in names), (path.name, names)


def test_importing_the_controllers_does_not_load_mujoco():
    code = "import sys, dar_mujoco.controllers as c; c.create('rbfn-dsc'); print('mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_describe_lists_each_controller_in_a_line_and_survives_a_broken_plugin(monkeypatch):
    from dar_mujoco.controllers import registry

    plugins = {
        "broken": EntryPoint("broken", "no_such_module_xyz:Cls", registry.ENTRY_POINT_GROUP),
        "my-pd": EntryPoint("my-pd", "dar_mujoco.controllers.pd:PdController", registry.ENTRY_POINT_GROUP),
    }
    monkeypatch.setattr(registry, "_plugins", lambda: plugins)
    lines = dict(registry.describe())
    assert set(lines) == set(BUILTINS) | {"broken", "my-pd"}
    assert lines["dsc"].startswith("Eq. 28")
    assert lines["broken"].startswith("cannot be loaded: ModuleNotFoundError")
    assert lines["my-pd"].endswith("(plugin dar_mujoco.controllers.pd:PdController)")
