"""The contact grasp (grasp.model = "contact"): the model's edits, the pads' read-out, and runs
whose payload is held by friction alone, single and batched: when it drops, where it lands, how
it tilts, and that until the grasp a contact run is its weld run."""

import mujoco
import numpy as np
import pytest

from dar_mujoco.core import native
from dar_mujoco.core.contacts import contact_layout, read_pads
from dar_mujoco.core.tally import DROP_DEPTH
from dar_mujoco.errors import DarError
from dar_mujoco.loop.batch import simulate_batch
from dar_mujoco.loop.runner import simulate
from dar_mujoco.loop.scenario import load_scenario, with_overrides
from dar_mujoco.params import RobotParams, TaskGeometry
from dar_mujoco.robot import analytic
from dar_mujoco.robot.model import CONTACT_NAMES, PAD_RADIUS, Indices, load_model

FAST = ["time.timestep=5e-4", "time.control_period=5e-4", "time.duration=2.6", "grasp.model=contact"]


def fast(name, *extra):
    return with_overrides(load_scenario(name), [*FAST, *extra])


def test_the_contact_model_adds_pads_a_vertical_slide_the_tilt_and_a_fixture():
    params = RobotParams(friction_coefficient=0.5)
    weld, contact = load_model(params), load_model(params, grasp="contact")
    assert contact.nq == weld.nq + 3 and contact.neq == weld.neq + 1
    axes = {name: contact.joint(name).axis.tolist() for name in CONTACT_NAMES["joint"]}
    assert axes == {"payload_z": [0, 0, 1], "payload_roll": [1, 0, 0], "payload_pitch": [0, 1, 0]}
    assert contact.eq_type[contact.equality("fixture").id] == mujoco.mjtEq.mjEQ_JOINT
    assert contact.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and contact.opt.noslip_iterations > 0
    assert weld.opt.noslip_iterations == 0  # the weld model is the MJCF's own
    for name in CONTACT_NAMES["geom"]:
        pad = contact.geom(name)
        assert pad.friction[0] == 0.5 and pad.condim == 3 and pad.size[0] == PAD_RADIUS
    payload = contact.geom("payload")
    assert payload.size[0] == pytest.approx(params.payload_length / 2 - PAD_RADIUS)
    assert contact.eq_active0[contact.equality("fixture").id] == 1
    # only pads and payload collide, and the payload with the table
    colliding = [g for g in range(contact.ngeom) if contact.geom_contype[g] or contact.geom_conaffinity[g]]
    assert sorted(contact.geom(g).name for g in colliding) == ["pad1", "pad2", "payload", "table"]
    twisting = load_model(params, grasp="contact", torsional_friction=0.004)
    assert twisting.geom("pad1").condim == 4 and twisting.geom("pad1").friction[1] == 0.004


def test_the_payload_s_tilt_is_the_rotation_its_hinges_say():
    m = load_model(grasp="contact")
    d = mujoco.MjData(m)
    yaw, roll, pitch = 0.3, -0.2, 0.5
    for name, value in (("payload_yaw", yaw), ("payload_roll", roll), ("payload_pitch", pitch)):
        d.qpos[m.joint(name).qposadr[0]] = value
    mujoco.mj_kinematics(m, d)

    def rot(axis, a):
        c, s = np.cos(a), np.sin(a)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        r = np.eye(3)
        r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
        return r

    expected = rot(2, yaw) @ rot(0, roll) @ rot(1, pitch)  # as core.contacts.read_pads reads it
    np.testing.assert_allclose(d.xmat[m.body("payload").id].reshape(3, 3), expected, atol=1e-12)


def _held(share: float, seconds: float, slick_pad: int | None = None):
    """Arms at the grasp pose under a stiff PD plus a squeeze of share * m g / (2 mu) per pad;
    the fixture off after 0.1 s; pad `slick_pad` (0 or 1) without friction, where given. Returns
    the model, data, payload z drop after `seconds` (m)."""
    p, task = RobotParams(), TaskGeometry()
    m = load_model(p, task, grasp="contact")
    if slick_pad is not None:  # a contact takes its friction from the geom of higher priority
        pad = m.geom(CONTACT_NAMES["geom"][slick_pad]).id
        m.geom_friction[pad], m.geom_priority[pad] = 0.0, 1
    d, ix = mujoco.MjData(m), Indices(m)
    c = np.array(task.grasp_center)
    q0 = analytic.inverse_kinematics(
        np.array([[c[0] + p.payload_length / 2, c[1]], [c[0] - p.payload_length / 2, c[1]]]), p
    )
    squeeze = share * p.payload_mass * p.gravity / (2 * p.friction_coefficient)
    feedforward = analytic.tip_jacobians(q0, p).T @ np.array([-squeeze, 0.0, squeeze, 0.0])
    d.qpos[ix.arm_qpos] = q0
    z = m.joint("payload_z").qposadr[0]
    settle = int(0.1 / m.opt.timestep)
    for k in range(settle + int(seconds / m.opt.timestep)):
        if k == settle:
            d.eq_active[m.equality("fixture").id] = 0
            z0 = d.qpos[z]
        q, dq = d.qpos[ix.arm_qpos], d.qvel[ix.arm_dof]
        d.ctrl[ix.actuators] = feedforward + 4000.0 * (q0 - q) - 200.0 * dq
        mujoco.mj_step(m, d)
    return m, d, d.qpos[z] - z0


def test_a_payload_squeezed_too_little_falls_and_one_inside_the_cone_does_not_creep():
    assert _held(0.0, 0.1)[2] < -0.045  # free fall: 4.9 cm in 0.1 s
    m, _, landed = _held(0.0, 0.5)  # then the table (0.08 m down) stops it, under its half height
    assert landed == pytest.approx(m.geom("table").pos[2] + m.geom("payload").size[2], abs=1e-3)
    assert _held(0.9, 0.3)[2] < -0.02  # sliding: at least (1 - 0.9) g t^2 / 2 = 4.4 cm
    m, d, drop = _held(1.3, 1.0)
    assert abs(drop) < 0.25e-3  # the creep bound, 1 mm over the 4 s carry, pro rata


def test_the_pads_read_out_is_mujoco_s_contact_force_in_the_payload_frame():
    m, d, _ = _held(1.3, 0.2)
    mujoco.mj_forward(m, d)
    ix, p = Indices(m), RobotParams()
    pads = np.array([m.geom(n).id for n in CONTACT_NAMES["geom"]])
    offsets = native.DATA_OFFSET_VECTOR
    z = m.joint("payload_z").qposadr[0]
    pose, height = d.qpos[ix.payload_qpos].copy(), d.qpos[z : z + 3].copy()
    force, vertical, points, found = np.zeros(4), np.zeros(2), np.zeros((2, 3)), np.zeros(2)
    read_pads(
        native.pointer_of(d),
        offsets,
        contact_layout(),
        pads,
        m.geom("payload").id,
        pose,
        height,
        force,
        vertical,
        points,
        found,
    )
    assert found.tolist() == [1.0, 1.0]
    # at rest the pads carry the payload's weight between them, and squeeze it as commanded
    assert vertical.sum() == pytest.approx(p.payload_mass * p.gravity, rel=1e-6)
    squeeze = 1.3 * p.payload_mass * p.gravity / (2 * p.friction_coefficient)
    np.testing.assert_allclose(force[[0, 2]], squeeze, rtol=0.05)
    # against mj_contactForce: each pad's contact force in the world, horizontal and vertical; its
    # normal lies along the payload's axis but for the payload's small tilt
    for i in range(d.ncon):
        f6 = np.zeros(6)
        mujoco.mj_contactForce(m, d, i, f6)
        geoms = d.contact.geom[i]
        k = int(np.flatnonzero(pads == geoms[np.isin(geoms, pads)][0])[0])
        sign = 1 if geoms[1] == m.geom("payload").id else -1  # geom 1's force on geom 2
        on_payload = sign * d.contact.frame[i].reshape(3, 3).T @ f6[:3]
        assert np.hypot(force[2 * k], force[2 * k + 1]) == pytest.approx(np.hypot(*on_payload[:2]), rel=1e-9)
        assert vertical[k] == pytest.approx(on_payload[2], rel=1e-9)
        assert force[2 * k] == pytest.approx(f6[0], rel=1e-6)
    np.testing.assert_allclose(np.abs(points[:, 0]), p.payload_length / 2 - PAD_RADIUS, atol=1e-4)


def test_one_sided_support_tilts_the_payload_and_two_pads_hold_it_level():
    m, d, _ = _held(1.3, 0.2)
    tilt = [d.qpos[m.joint(name).qposadr[0]] for name in ("payload_roll", "payload_pitch")]
    assert np.abs(tilt).max() < 1e-3
    # pad 2 cannot carry weight: the payload hangs on pad 1, squeezed to carry it all (3 > 2 m g / 2)
    m, d, _ = _held(3.0, 0.04, slick_pad=1)  # it turns about pad 1 as it slides down pad 2
    assert abs(d.qpos[m.joint("payload_pitch").qposadr[0]]) > 0.02


def test_the_printed_law_drops_the_payload_onto_the_table_and_the_remedies_hold_it():
    printed = simulate(fast("paper-consistent"), "rbfn-dsc", "mujoco")
    assert printed.status == "dropped"  # the run ran to its end; the drop fails it
    m = printed.metrics
    assert m["outcome"] == "dropped" and m["drop_cause"] in ("fell", "lost")
    assert m["payload_dropped"] and m["drop_time"] > 2.0 and m["payload_drop_max"] > 0.01
    assert "payload dropped at t = " in printed.reason
    assert printed.log["payload_z"][-1] < -0.01 and printed.log["pad_force"].shape[1:] == (2, 3)
    # it lies on the table: the table's top, 0.08 m below the grasp height, under its half height
    model = load_model(grasp="contact")
    floor = model.geom("table").pos[2] + model.geom("payload").size[2]
    assert printed.log["payload_z"][-1] == pytest.approx(floor, abs=2e-3)
    assert m["payload_drop_max"] <= -floor + 2e-3 and printed.log["payload_tilt"].shape[1:] == (2,)
    held = simulate(fast("grasp-aware", "grasp.torsional_friction=0.005"), "dsc", "mujoco")
    assert held.status == "ok" and held.metrics["outcome"] == "carried"
    # mu_required from the load the pads carry: sqrt(tangential^2 + vertical^2) / normal
    pads, on = held.log["pad_force"], held.log["pad_force"][..., 0] > 0
    assert on[held.log["t"] > 2.1].all()
    needed = np.hypot(pads[..., 1], pads[..., 2]) / np.where(on, pads[..., 0], 1.0)
    np.testing.assert_allclose(held.log["mu_required"][on], needed[on], rtol=1e-12)
    held = held.metrics
    assert not held["payload_dropped"] and held["drop_time"] is None and held["drop_cause"] is None
    assert held["payload_drop_max"] < 1e-4 and held["grasp_hold_fraction"] > 0.99


def test_a_drop_is_an_event_not_the_last_step_s_contact():
    # ends a step apart, in the first instants after the grasp: the same run, the same outcome
    base = with_overrides(load_scenario("uncertain"), ["grasp.model=contact", "time.log_every=1"])
    ends = [simulate(with_overrides(base, [f"time.duration={d}"]), "dsc", "mujoco") for d in (2.0403, 2.0404)]
    touching = [bool((r.log["pad_force"][-1, :, 0] != 0).any()) for r in ends]
    assert touching == [False, True]  # no pad touches at the one's last step, one does at the other's
    assert ends[0].status == ends[1].status and ends[0].metrics["outcome"] == ends[1].metrics["outcome"]
    for r in ends:  # a sag short of DROP_DEPTH is reported as a sag
        assert r.metrics["payload_drop_max"] < DROP_DEPTH and not r.metrics["payload_dropped"]
    # and later, once it has fallen: the same drop, at the same time, whichever step ends the run
    later = [
        simulate(with_overrides(base, [f"time.duration={d}"]), "dsc", "mujoco") for d in (2.3001, 2.3002)
    ]
    assert [r.status for r in later] == ["dropped", "dropped"]
    assert later[0].metrics["drop_time"] == later[1].metrics["drop_time"]


@pytest.mark.parametrize("controller", ["pd", "dsc", "rbfn-dsc"])
def test_a_contact_run_is_its_weld_run_until_the_grasp(controller):
    weld = with_overrides(load_scenario("uncertain"), [*FAST[:2], "time.duration=2.2", "time.log_every=1"])
    contact = with_overrides(weld, ["grasp.model=contact"])
    a, b = simulate(weld, controller, "mujoco"), simulate(contact, controller, "mujoco")
    before = a.log["t"] < weld.grasp_time
    assert before.sum() > 3000
    for key in a.log:
        np.testing.assert_array_equal(b.log[key][before], a.log[key][before], err_msg=key)
    assert not np.array_equal(b.log["q"], a.log["q"])  # after it they differ


def test_a_contact_batch_gives_bit_for_bit_its_single_runs():
    scenarios = [
        fast("grasp-aware", "seed=1"),
        fast(
            "grasp-aware",
            "seed=2",
            "robot.payload_mass=4",
            "nominal.payload_mass=1.5",
            "disturbance.amplitude=30",
            "disturbance.start=2.05",
        ),
    ]
    batch = simulate_batch(scenarios, "dsc", threads=2)
    for sc, got in zip(scenarios, batch, strict=True):
        alone = simulate(sc, "dsc", "mujoco")
        for key, value in alone.log.items():
            np.testing.assert_array_equal(got.log[key], value, err_msg=key)
        for key in (
            "payload_dropped", "drop_time", "drop_cause", "payload_drop_max", "payload_tilt_max", "slip_max",
            "grasp_hold_fraction", "outcome",
        ):  # fmt: skip
            assert got.metrics[key] == alone.metrics[key], key


@pytest.mark.parametrize("plant", ["analytic", "paper"])
def test_the_rigid_plants_refuse_the_contact_grasp_in_one_line(plant):
    with pytest.raises(DarError, match="holds the payload rigidly"):
        simulate(fast("paper-consistent"), "dsc", plant)


def test_the_weld_grasp_logs_no_contact_columns_and_its_payload_cannot_tilt():
    r = simulate(with_overrides(load_scenario("paper-consistent"), FAST[:3]), "dsc", "mujoco")
    assert "payload_z" not in r.log and "payload_tilt" not in r.log and "payload_dropped" not in r.metrics
    assert r.metrics["outcome"] == "carried" and r.status == "ok"
    weld = load_model()
    joints = [weld.joint(j).name for j in range(weld.njnt) if weld.jnt_bodyid[j] == weld.body("payload").id]
    assert joints == ["payload_x", "payload_y", "payload_yaw"]  # planar: its tilt is zero by construction
