"""The contact grasp (grasp.model = "contact"): the model's edits, the pads' read-out, and runs
whose payload is held by friction alone, single and batched."""

import mujoco
import numpy as np
import pytest

from dar_mujoco.core import native
from dar_mujoco.core.contacts import contact_layout, read_pads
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


def test_the_contact_model_adds_pads_a_vertical_slide_and_a_fixture():
    params = RobotParams(friction_coefficient=0.5)
    weld, contact = load_model(params), load_model(params, grasp="contact")
    assert contact.nq == weld.nq + 1 and contact.neq == weld.neq + 1
    assert contact.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and contact.opt.noslip_iterations > 0
    assert weld.opt.noslip_iterations == 0  # the weld model is the MJCF's own
    for name in CONTACT_NAMES["geom"]:
        pad = contact.geom(name)
        assert pad.friction[0] == 0.5 and pad.condim == 3 and pad.size[0] == PAD_RADIUS
    payload = contact.geom("payload")
    assert payload.size[0] == pytest.approx(params.payload_length / 2 - PAD_RADIUS)
    assert contact.eq_active0[contact.equality("fixture").id] == 1
    # only pads and payload collide
    colliding = [g for g in range(contact.ngeom) if contact.geom_contype[g] or contact.geom_conaffinity[g]]
    assert sorted(contact.geom(g).name for g in colliding) == ["pad1", "pad2", "payload"]


def _held(share: float, seconds: float):
    """Arms at the grasp pose under a stiff PD plus a squeeze of share * m g / (2 mu) per pad;
    the fixture off after 0.1 s. Returns the model, data, payload z drop after `seconds` (m)."""
    p, task = RobotParams(), TaskGeometry()
    m = load_model(p, task, grasp="contact")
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
    assert _held(0.0, 0.3)[2] < -0.3  # free fall: 0.44 m in 0.3 s
    assert _held(0.9, 0.3)[2] < -0.02  # sliding: at least (1 - 0.9) g t^2 / 2 = 4.4 cm
    m, d, drop = _held(1.3, 1.0)
    assert abs(drop) < 0.25e-3  # the creep bound, 1 mm over the 4 s carry, pro rata


def test_the_pads_read_out_is_mujoco_s_contact_force_in_the_payload_frame():
    m, d, _ = _held(1.3, 0.2)
    mujoco.mj_forward(m, d)
    ix, p = Indices(m), RobotParams()
    pads = np.array([m.geom(n).id for n in CONTACT_NAMES["geom"]])
    offsets = native.DATA_OFFSET_VECTOR
    pose, z = d.qpos[ix.payload_qpos].copy(), d.qpos[m.joint("payload_z").qposadr[0]]
    force, vertical, points, found = np.zeros(4), np.zeros(2), np.zeros((2, 3)), np.zeros(2)
    read_pads(
        native.pointer_of(d),
        offsets,
        contact_layout(),
        pads,
        m.geom("payload").id,
        pose,
        z,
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
    # against mj_contactForce: the normal component of each pad's contact
    for i in range(d.ncon):
        f6 = np.zeros(6)
        mujoco.mj_contactForce(m, d, i, f6)
        k = int(np.flatnonzero(pads == d.contact.geom[i][np.isin(d.contact.geom[i], pads)][0])[0])
        assert force[2 * k] == pytest.approx(f6[0], rel=1e-9)
    np.testing.assert_allclose(np.abs(points[:, 0]), p.payload_length / 2 - PAD_RADIUS, atol=1e-4)


def test_the_printed_law_drops_the_payload_and_the_remedies_hold_it():
    printed = simulate(fast("paper-consistent"), "rbfn-dsc", "mujoco")
    assert printed.status == "ok"  # a dropped payload does not stop the run
    m = printed.metrics
    assert m["payload_dropped"] and m["drop_time"] > 2.0 and m["payload_drop_max"] > 0.01
    assert printed.log["payload_z"][-1] < -0.01 and printed.log["pad_force"].shape[1:] == (2, 3)
    held = simulate(fast("grasp-aware"), "dsc", "mujoco").metrics
    assert not held["payload_dropped"] and held["drop_time"] is None
    assert held["payload_drop_max"] < 1e-4 and held["grasp_hold_fraction"] > 0.99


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
        for key in ("payload_dropped", "drop_time", "payload_drop_max", "slip_max", "grasp_hold_fraction"):
            assert got.metrics[key] == alone.metrics[key], key


@pytest.mark.parametrize("plant", ["analytic", "paper"])
def test_the_rigid_plants_refuse_the_contact_grasp_in_one_line(plant):
    with pytest.raises(DarError, match="holds the payload rigidly"):
        simulate(fast("paper-consistent"), "dsc", plant)


def test_the_weld_grasp_logs_no_contact_columns():
    r = simulate(with_overrides(load_scenario("paper-consistent"), FAST[:3]), "dsc", "mujoco")
    assert "payload_z" not in r.log and "payload_dropped" not in r.metrics
