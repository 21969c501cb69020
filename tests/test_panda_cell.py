"""The ``panda`` cell: the Panda arm built from example-robot-data's URDF, the parallel gripper, and
the primitives of the ``panda/arm`` embodiment, on the real MuJoCo cell and the real drivers.

The tests that run primitives use the in-process harness (``services.executor.harness``); only the
test, never the primitive, reads the sim's truth (to place the approach and to judge a lift).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from common import cell, tasks, urdf_import
from common.geometry import quat_to_rot, rotation_error
from common.messages import HandCommand
from services.executor import vocabulary
from services.executor.harness import InProcessCell
from services.executor.primitive import CommonParams, make_params
from services.executor.primitives.grasp import Grasp, NaiveGrasp
from services.hand import hands
from services.hand.driver import HandDriver
from services.launcher import compose
from tests.test_primitive_grasp import servo

SIDE = "arm"
EMBODIMENT = "panda/arm"
POSITION_TOL_M = 1e-6  # Pinocchio vs MuJoCo forward kinematics
ROTATION_TOL = 1e-6  # rotation-matrix entries, Pinocchio vs MuJoCo
GRAVITY_TOL_NM = 1e-6  # Pinocchio vs MuJoCo gravity torques
HOLD_DRIFT_TOL_RAD = 1e-4  # at home under the sim's gravity feed-forward, for 1 s
SERVO_TOL_M = 2e-3  # the approach pose is reached within 2 mm
FINGER_LENGTH_M = 0.054  # fingertips past the hand frame (models/parallel_gripper.xml)
CLEARANCE_M = 0.015  # fingertips this far above the object's top at the approach
CYLINDER_TOP_M = 0.12  # the grasp_cylinder scenario's cylinder height
LIFT_M = 0.10  # the hand's lift after the grasp
ROSE_MIN_M = 0.05  # the object rose at least this much with the hand (the brief's 5 cm)
HELD_REL_TOL_M = 0.01  # object motion minus hand motion during the lift
TRANSPORT_M = 0.20  # the transport test's hand travel
TRANSPORT_TOL_M = 0.0065  # the hand ends this close to the target (as tests/test_primitive_transport.py)
TRANSPORT_ANG_TOL_RAD = 0.035
PAD_MIN_N = 5.0  # each pad of a gripper closed on a box reads at least this much
PAD_SUM_REL_TOL = 0.05  # the pad's taxel sum vs the contact normal force on the finger
GRIP_FORCE_TOL_REL = 0.15  # the force adaptation's fingertip force vs grip_force_n
TABLE_Z_M = 0.75


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return cell.build_cell("panda")


# ------------------------------------------------------------------ the build step


def test_arm_is_built_from_the_urdf_not_copied():
    urdf = urdf_import.urdf_path()
    assert urdf.name == "panda.urdf" and "example-robot-data" in str(urdf)
    root = ET.parse(urdf).getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}
    arm = mujoco.MjModel.from_xml_string(urdf_import.panda_arm_xml())
    assert arm.njnt == cell.N_ARM_JOINTS and arm.nu == cell.N_ARM_JOINTS  # the finger joints are dropped
    for k in range(1, 8):
        lim = joints[f"panda_joint{k}"].find("limit")
        j = arm.joint(f"j{k}")
        np.testing.assert_allclose(j.range, [float(lim.get("lower")), float(lim.get("upper"))])
        assert arm.jnt_actfrcrange[j.id, 1] == pytest.approx(float(lim.get("effort")))
        a = arm.actuator(f"a{k}")
        assert a.trnid[0] == j.id and a.gainprm[0] == pytest.approx(urdf_import.KP[k - 1])
        assert a.biasprm[2] == pytest.approx(-urdf_import.KV[k - 1])
        assert arm.dof_armature[j.id] == pytest.approx(urdf_import.ARMATURE[k - 1])
    vel = [float(joints[f"panda_joint{k}"].find("limit").get("velocity")) for k in range(1, 8)]
    np.testing.assert_allclose(cell.numeric(arm, "vel_limits"), vel)
    # masses: the URDF's links 0..7 plus our FT sensor
    urdf_mass = sum(float(root.find(f"link[@name='panda_link{k}']/inertial/mass").get("value"))
                    for k in range(8))
    assert arm.body_mass.sum() == pytest.approx(urdf_mass + urdf_import.FT_MASS_KG)
    # one capsule per link, fitted to the collision mesh
    capsules = [g for g in range(arm.ngeom) if arm.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE]
    assert len(capsules) == 8
    for name in ("flange", "ft_site", "hand_mount"):
        assert arm.site(name).id >= 0
    # cached: a second build gives the same file
    d = cell._cache_dir()
    assert urdf_import.panda_arm_file(d) == urdf_import.panda_arm_file(d)


def test_capsule_fit_of_a_known_cloud():
    # a cylinder of radius 0.05 along z from 0 to 0.3: axis z, radius 0.05, the ends inset by it
    t = np.linspace(0, 2 * math.pi, 64, endpoint=False)
    ring = np.c_[0.05 * np.cos(t), 0.05 * np.sin(t)]
    cloud = np.vstack([np.c_[ring, np.full(64, z)] for z in (0.0, 0.1, 0.2, 0.3)])
    a, b, r = urdf_import.fit_capsule(cloud)
    assert r == pytest.approx(0.05, abs=1e-5)  # the vertices are deduplicated at 1 um
    assert sorted([a[2], b[2]]) == pytest.approx([0.05, 0.25], abs=1e-5)
    assert np.allclose(a[:2], 0, atol=1e-5) and np.allclose(b[:2], 0, atol=1e-5)


# ------------------------------------------------------------------ the cell


def test_cell_builds_with_one_arm_and_the_gripper(model):
    assert cell.cell_sides("panda") == (SIDE,)
    assert cell.cell_sides("torso") == ("right", "left")
    arm = cell.arm_device(model, SIDE)
    assert arm.joint_names == tuple(f"arm_j{k}" for k in range(1, 8))
    hand = cell.hand_device(model, SIDE)
    assert hand.kind == "parallel" and hand.fingers == ("f1", "f2")
    assert hand.actuator_names == ("arm_hand_f1_slide_act", "arm_hand_f2_slide_act")
    np.testing.assert_allclose(hand.joint_range, [[0.0, 0.04], [0.0, 0.04]])
    np.testing.assert_allclose(hand.effort_limit, [70.0, 70.0])
    for pad in hand.pads:
        assert pad.shape == (4, 3)
        assert np.allclose(pad.positions[:, 2], 0.0)
        rows, cols = pad.positions[:, 0].reshape(pad.shape), pad.positions[:, 1].reshape(pad.shape)
        assert np.all(np.diff(rows, axis=0) > 0) and np.all(np.diff(cols, axis=1) > 0)  # row-major
    # open at the reference configuration: 80 mm between the finger faces
    np.testing.assert_allclose(model.qpos0[list(hand.qpos_adr)], [0.04, 0.04])
    assert model.body_subtreemass[hand.base_body] == pytest.approx(0.77, abs=0.01)
    assert hands.kind_for_side(SIDE, "panda").name == "parallel"


def test_same_table_and_camera_as_the_torso(model):
    torso = cell.build_cell("torso")
    for name in ("table_top", "table_reach", "head_rgbd_intrinsics"):
        np.testing.assert_allclose(cell.numeric(model, name), cell.numeric(torso, name))
    dp, dt = mujoco.MjData(model), mujoco.MjData(torso)
    mujoco.mj_kinematics(model, dp)
    mujoco.mj_kinematics(torso, dt)
    for obj, name in ((mujoco.mjtObj.mjOBJ_GEOM, "table_top"), (mujoco.mjtObj.mjOBJ_CAMERA, "head_rgbd")):
        ip, it = mujoco.mj_name2id(model, obj, name), mujoco.mj_name2id(torso, obj, name)
        xp = dp.geom_xpos[ip] if obj == mujoco.mjtObj.mjOBJ_GEOM else dp.cam_xpos[ip]
        xt = dt.geom_xpos[it] if obj == mujoco.mjtObj.mjOBJ_GEOM else dt.cam_xpos[it]
        np.testing.assert_allclose(xp, xt, atol=1e-12)


def test_home_is_free_and_holds_under_feedforward(model):
    arm = cell.arm_device(model, SIDE)
    data = mujoco.MjData(model)
    data.qpos[list(arm.qpos_adr)] = arm.home_q
    data.ctrl[list(arm.actuator_ids)] = arm.home_q
    hand = cell.hand_device(model, SIDE)
    data.ctrl[list(hand.actuator_ids)] = 0.04
    mujoco.mj_forward(model, data)
    assert data.ncon == 0, [(model.geom(c.geom1).name, model.geom(c.geom2).name) for c in data.contact]
    # pointing down above the table
    rot = data.site_xmat[arm.hand_site].reshape(3, 3)
    assert rot[2, 2] < -0.999 and data.site_xpos[arm.hand_site][2] > TABLE_Z_M + 0.2
    dofs = list(arm.dof_adr)
    for _ in range(1000):
        data.qfrc_applied[:] = 0.0
        data.qfrc_applied[dofs] = data.qfrc_bias[dofs]
        mujoco.mj_step(model, data)
    assert np.max(np.abs(data.qpos[list(arm.qpos_adr)] - arm.home_q)) < HOLD_DRIFT_TOL_RAD


def test_pinocchio_agrees_with_mujoco_on_the_flange_and_hand(model):
    arm = cell.arm_device(model, SIDE)
    pm = pin.buildModelFromMJCF(cell.arm_mjcf(SIDE, "panda"))
    pd = pm.createData()
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(arm.q_min, arm.q_max)
        data.qpos[list(arm.qpos_adr)] = q
        mujoco.mj_forward(model, data)
        qp = pin.neutral(pm)
        for k, name in enumerate(arm.joint_names):
            qp[pm.joints[pm.getJointId(name)].idx_q] = q[k]
        pin.forwardKinematics(pm, pd, qp)
        pin.updateFramePlacements(pm, pd)
        for site in ("arm_flange", "arm_hand_frame", "arm_ft_site"):
            f = pd.oMf[pm.getFrameId(site)]
            s = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
            np.testing.assert_allclose(f.translation, data.site_xpos[s], atol=POSITION_TOL_M)
            np.testing.assert_allclose(f.rotation, data.site_xmat[s].reshape(3, 3), atol=ROTATION_TOL)
        g = pin.computeGeneralizedGravity(pm, pd, qp)
        gm = np.array([data.qfrc_bias[a] for a in arm.dof_adr])  # at rest: gravity only
        gp = np.array([g[pm.joints[pm.getJointId(n)].idx_v] for n in arm.joint_names])
        np.testing.assert_allclose(gp, gm, atol=GRAVITY_TOL_NM)


def test_gripper_closes_on_a_box_and_the_pads_read_it(model):
    """A fixed 40 mm box between the open fingers; the closed fingers squeeze it, both pads read the force."""
    spec = cell.cell_spec("panda")
    arm = cell.arm_device(model, SIDE)
    data = mujoco.MjData(model)
    data.qpos[list(arm.qpos_adr)] = arm.home_q
    mujoco.mj_kinematics(model, data)
    pos = data.site_xpos[arm.hand_site].copy()
    rot = data.site_xmat[arm.hand_site].reshape(3, 3).copy()
    centre = pos + rot @ np.array([0.0, 0.0, 0.035])  # at the middle of the pads
    box = spec.worldbody.add_body(name="probe", pos=centre.tolist())
    box.add_geom(name="probe_box", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.02, 0.03, 0.02])
    m = spec.compile()
    arm, hand = cell.arm_device(m, SIDE), cell.hand_device(m, SIDE)
    d = mujoco.MjData(m)
    d.qpos[list(arm.qpos_adr)] = arm.home_q
    d.ctrl[list(arm.actuator_ids)] = arm.home_q
    d.ctrl[list(hand.actuator_ids)] = 0.0  # close
    dofs = list(arm.dof_adr)
    for _ in range(1500):
        d.qfrc_applied[:] = 0.0
        d.qfrc_applied[dofs] = d.qfrc_bias[dofs]
        mujoco.mj_step(m, d)
    probe = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "probe_box")
    for pad, body in zip(hand.pads, hand.finger_bodies, strict=True):
        reading = float(sum(d.sensordata[a] for a in pad.sensor_adr))
        normal = 0.0
        for i, c in enumerate(d.contact[:d.ncon]):
            if probe in (c.geom1, c.geom2) and body in (m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]):
                f = np.zeros(6)
                mujoco.mj_contactForce(m, d, i, f)
                normal += f[0]
        assert reading > PAD_MIN_N, (pad.name, reading)
        assert reading == pytest.approx(normal, rel=PAD_SUM_REL_TOL), (pad.name, reading, normal)
    # each finger stopped on its box face, 20 mm from the centre
    np.testing.assert_allclose(d.qpos[list(hand.qpos_adr)], [0.02, 0.02], atol=1e-3)


# ------------------------------------------------------------------ the hand driver


def test_driver_of_the_gripper_offers_only_the_pinch(model):
    driver = HandDriver(model, SIDE)
    assert driver.kind.name == "parallel" and driver.layout.spread_act is None
    assert driver.preshape.name == "pinch"
    refused = driver.set_command(HandCommand(stamp_ns=0, tick=0, mode="preshape", preshape="hook",
                                             aperture=1.0))
    assert refused is not None and refused.kind == "refused"
    assert "unknown preshape 'hook'; valid: pinch" in refused.message
    assert driver.set_command(HandCommand(stamp_ns=0, tick=0, mode="preshape", preshape="pinch",
                                          aperture=0.5)) is None
    # closure 0..1 is the finger face from 40 mm off the centre to the centre
    np.testing.assert_allclose(hands.closure_to_q(driver.layout, "f1", 0.5), [0.02])


# ------------------------------------------------------------------ the vocabulary


def test_vocabulary_of_panda_has_no_unscrew_and_says_why():
    emb = vocabulary.embodiment_for(EMBODIMENT)
    assert emb.side == SIDE and emb.hand_kind == "parallel" and emb.fingers == ("f1", "f2")
    voc = vocabulary.build(emb)
    names = set(voc.registry.names())  # perception modules may add embodiment-independent ones
    assert {"explore", "grasp", "naive_grasp", "place", "release", "slide", "transport"} <= names
    assert "unscrew" not in names
    assert "unscrew: needs a hand kind in ['barrett', 'sdh2'], this embodiment has 'parallel'" in voc.skipped
    doc = {e["name"]: e for e in voc.document()}
    assert doc["slide"]["implementation"] == "slide_force_band_gripper"
    assert [p for p in doc["slide"]["params"] if p["name"] == "preshape"][0]["choices"] == ["pinch"]
    # the torso keeps its own
    assert "unscrew" in vocabulary.build(vocabulary.embodiment_for("torso/right")).registry.names()
    with pytest.raises(ValueError, match="unknown embodiment 'panda/right'"):
        vocabulary.embodiment_for("panda/right")


def test_a_plan_that_needs_unscrew_is_refused_on_panda():
    doc = {"task": "open_it", "start": "turn",
           "nodes": [{"id": "turn", "primitive": "unscrew", "on": {"success": "done", "failure": "failed"}}],
           "outcomes": ["done", "failed"]}
    task = tasks.task_from_doc(doc, "open_it.yaml")
    panda = [vocabulary.build(vocabulary.embodiment_for(EMBODIMENT)).document()]
    torso = [vocabulary.build(vocabulary.embodiment_for("torso/right")).document()]
    issues = [str(i) for i in tasks.validate(task, tasks.Library(), panda)]
    assert any("unknown primitive 'unscrew'" in i for i in issues), issues
    assert not [i for i in tasks.validate(task, tasks.Library(), torso) if i.field == "primitive"]


# ------------------------------------------------------------------ primitives in the in-process cell


def _top_approach(c: InProcessCell, top_m: float) -> float:
    """Servo the hand above the scenario's object (truth), fingertips CLEARANCE_M over it; residual (m)."""
    obj = c.world.truth().objects[0]
    rot = quat_to_rot(c.tick_of(SIDE).arm.ee_pose[3:])
    target = np.array(obj.pose[:3]) + [0.0, 0.0, top_m + FINGER_LENGTH_M + CLEARANCE_M]
    return servo(c, SIDE, target, rot)


def _lift(c: InProcessCell) -> tuple[float, float]:
    """Lift the hand LIFT_M; (object motion minus hand motion (m), object rise (m)) from truth."""
    o0, h0 = np.array(c.world.truth().objects[0].pose[:3]), np.array(c.tick_of(SIDE).arm.ee_pose[:3])
    servo(c, SIDE, h0 + [0, 0, LIFT_M], quat_to_rot(c.tick_of(SIDE).arm.ee_pose[3:]), max_s=4.0)
    o1, h1 = np.array(c.world.truth().objects[0].pose[:3]), np.array(c.tick_of(SIDE).arm.ee_pose[:3])
    return float(np.linalg.norm((o1 - o0) - (h1 - h0))), float(o1[2] - o0[2])


@pytest.mark.parametrize("cls", [Grasp, NaiveGrasp])
def test_panda_grasps_the_cylinder_from_above_and_lifts_it(cls):
    c = InProcessCell("grasp_cylinder", cell="panda")
    assert _top_approach(c, CYLINDER_TOP_M) < SERVO_TOL_M
    prim = cls(make_params(cls.Params), CommonParams(timeout_s=30.0), c.embodiment(SIDE))
    run = c.run(SIDE, prim)
    assert run.outcome.event == "success", run.outcome
    m = run.outcome.measurements
    assert m["fingers_in_contact"] == 2
    target = prim.params.grip_force_n if cls is Grasp else prim.params.distal_force_n
    for f in ("f1", "f2"):
        assert m[f"force_{f}_n"] == pytest.approx(target, rel=GRIP_FORCE_TOL_REL), m
    rel, rose = _lift(c)
    assert rose > ROSE_MIN_M and rel < HELD_REL_TOL_M, (rel, rose)


def test_transport_moves_the_hand_20_cm():
    c = InProcessCell("empty", cell="panda")
    pose = np.array(c.tick_of(SIDE).arm.ee_pose)
    target = pose.copy()
    target[1] += TRANSPORT_M
    voc = vocabulary.build(c.embodiment(SIDE))
    prim = voc.registry.create("transport", {"target": target.tolist(), "planning_distance_limit_m": 0.5,
                                             "timeout_s": 20.0}, c.embodiment(SIDE))
    run = c.run(SIDE, prim)
    assert run.outcome.event == "success", run.outcome
    m, d = c.world.model, c.world.data
    s = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "arm_hand_frame")
    assert np.linalg.norm(d.site_xpos[s] - target[:3]) < TRANSPORT_TOL_M
    assert np.linalg.norm(rotation_error(quat_to_rot(target[3:]), d.site_xmat[s].reshape(3, 3))) \
        < TRANSPORT_ANG_TOL_RAD


@pytest.mark.slow  # ~18 s of wall time here: `make test` kept under 15 min
def test_explore_finds_the_table_and_place_stops_on_it():
    c = InProcessCell("empty", cell="panda")
    voc = vocabulary.build(c.embodiment(SIDE))
    start = c.tick_of(SIDE).arm.ee_pose
    explore = voc.registry.create("explore", {"velocity_m_s": 0.02, "direction": [0, 0, -1],
                                              "timeout_s": 20.0}, c.embodiment(SIDE))
    out = c.run(SIDE, explore).outcome
    assert out.event == "contact", out
    z = out.outputs["contact_pose"][2]
    # the fingertips (54 mm below the hand frame) met the table
    assert z < start[2] - 0.1 and abs(z - (TABLE_Z_M + FINGER_LENGTH_M)) < 0.01, z
    pose = c.tick_of(SIDE).arm.ee_pose
    up = [*pose[:2], pose[2] + 0.03, *pose[3:]]
    servo(c, SIDE, up[:3], quat_to_rot(up[3:]))
    place = voc.registry.create("place", {"timeout_s": 20.0}, c.embodiment(SIDE))
    run = c.run(SIDE, place)
    assert run.outcome.event == "success", run.outcome
    assert abs(run.outcome.outputs["contact_pose"][2] - (TABLE_Z_M + FINGER_LENGTH_M)) < 0.01


def test_release_opens_the_gripper_off_the_cylinder():
    c = InProcessCell("grasp_cylinder", cell="panda")
    _top_approach(c, CYLINDER_TOP_M)
    grasp = Grasp(make_params(Grasp.Params), CommonParams(timeout_s=30.0), c.embodiment(SIDE))
    assert c.run(SIDE, grasp).outcome.event == "success"
    before = np.array(c.world.truth().objects[0].pose[:3])
    voc = vocabulary.build(c.embodiment(SIDE))
    run = c.run(SIDE, voc.registry.create("release", {"timeout_s": 20.0}, c.embodiment(SIDE)))
    assert run.outcome.event == "success", run.outcome
    hand = run.ticks[-1].hand
    assert hand.aperture > 0.98 and not any(f.in_contact for f in hand.fingers)
    assert np.linalg.norm(np.array(c.world.truth().objects[0].pose[:3]) - before) < 0.005


BLOCK_TOP_M = 0.045  # the grasp_wood_block scenario's block height
SLIDE_M = 0.12  # the hand's travel along base +x while sliding
SLIDE_MOVED_MIN_M = 0.10  # the block moved at least this much with it (the fingers' bend takes a little)
SLIDE_IN_BAND_MIN = 0.9  # share of the sliding samples with the wrist force in the band


@pytest.mark.slow  # ~20 s of wall time here: `make test` kept under 15 min
def test_slide_pushes_the_block_with_the_closed_gripper():
    c = InProcessCell("grasp_wood_block", cell="panda")
    before = np.array(c.world.truth().objects[0].pose[:3])
    q = c.tick_of(SIDE).arm.ee_pose[3:]
    # the closed fingertips 6 mm above the block's top, 1 cm behind its centre
    start = np.array([before[0] - 0.01, before[1], TABLE_Z_M + BLOCK_TOP_M + FINGER_LENGTH_M + 0.006])
    servo(c, SIDE, start + [0, 0, 0.04], quat_to_rot(q))
    voc = vocabulary.build(c.embodiment(SIDE))
    target = [start[0] + SLIDE_M, start[1], start[2]]
    prim = voc.registry.create("slide", {"approach": [*start, *q], "target_position": target,
                                         "target_velocity_m_s": 0.01, "timeout_s": 40.0}, c.embodiment(SIDE))
    run = c.run(SIDE, prim)
    assert run.outcome.event == "success", run.outcome
    assert run.outcome.measurements["in_band_ratio"] > SLIDE_IN_BAND_MIN
    moved = np.array(c.world.truth().objects[0].pose[:3]) - before
    assert moved[0] > SLIDE_MOVED_MIN_M and abs(moved[1]) < 0.01, moved


def test_compose_file_of_the_panda_cell():
    project = compose.load(Path(cell.MODELS_DIR.parent / "deploy" / "compose.panda.yaml"), {})
    assert set(project.names) == {"router", "sim", "recorder", "arm-arm", "hand-arm", "executor-arm",
                                  "broker"}
    assert project.service("sim").command[:5] == ("python", "-m", "services.sim", "--cell-model", "panda")
    for driver in ("arm", "hand"):
        argv = project.service(f"{driver}-arm").command
        assert argv[argv.index("--side") + 1] == SIDE and argv[argv.index("--cell-model") + 1] == "panda"
    argv = project.service("executor-arm").command
    assert argv[argv.index("--embodiment") + 1] == EMBODIMENT
