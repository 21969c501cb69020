"""The robot models and common/cell.py: naming contract, Pinocchio vs MuJoCo, reach, statics, hands, sensors.

Everything runs on the real cell (``build_cell()``): the PA-10 arms, the Barrett- and SDH2-like
hands, the wrist FT sensors, the taxels and the head camera of models/.
"""

from __future__ import annotations

import itertools
import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from common import cell
from common.geometry import rot_to_quat, rotation_error

POSITION_TOL_M = 1e-6  # Pinocchio vs MuJoCo forward kinematics
ROTATION_TOL = 1e-6  # rotation-matrix entries, Pinocchio vs MuJoCo
GRAVITY_TOL_NM = 1e-6  # Pinocchio vs MuJoCo gravity torques
REACH_POS_TOL_M = 1e-3  # top grasps reached within 1 mm ...
REACH_ANG_TOL_RAD = math.radians(1.0)  # ... and 1 deg
REACH_GRID_STEP_M = 0.05
REACH_HEIGHT_M = 0.12  # hand frame above the table top: a top grasp's, fingertips (0.144 m) at the table
HOLD_DRIFT_TOL_RAD = 1e-3  # at home under gravity feed-forward, for 1 s
HOLD_TIME_S = 1.0
FT_STATIC_TOL_N = 1e-4  # sensor force of the hanging hand vs load_mass * g
FT_STATIC_TOL_NM = 1e-4  # sensor torque vs load_com x load_mass * g
PRESS_MIN_N = 5.0  # pressing the fingertips into the table shows at least this much on the FT
COUPLING_TOL_RAD = 2e-3  # joint equalities hold to 2 mrad
SETTLE_TOL_RAD = 0.02  # a position actuator reaches its unloaded target within 20 mrad ...
SETTLE_TIME_S = 2.0  # ... in this long (the finger actuators are damped to about 0.3 s)
TOUCH_MIN_N = 0.5  # a pressing fingertip reads at least this much on its taxels
TOUCH_SUM_REL_TOL = 0.05  # taxel sum vs total contact normal force on the pad
CYL_RADIUS_M = 0.03  # the cylinder of the power grasp, pressed across a pad
CYL_HALF_LENGTH_M = 0.02  # longer than any pad is wide: it lies across the whole pad
CYL_PRESS_RAD = 0.1  # the pressing finger's joint references go this far past the touch
CYL_PRESS_S = 0.3
CYL_TOUCH_MIN_N = 1.0  # each press loads the pad at least this much
CYL_SUM_REL_TOL = 0.10  # taxel sum vs the pad's contact normal force, pressing the cylinder
EDGE_NEAR_M = 0.001  # a contact this close to a pad edge is "at the edge" ...
JOINT_EDGE_NEAR_M = 0.004  # ... at the joint end: pressing rolls the finger a few mm along the cylinder
TAXEL_MARGIN_MIN_M = 0.0005  # the taxel tiling reaches at least this far past every edge of the pad face
TAXEL_DEPTH_MIN_M = 0.002  # ... and this deep into the link and out of its surface
CAMERA_FOVY_DEG = 43.0

ARM_JOINT_AXES = ("z", "y", "z", "y", "z", "y", "z")  # S1 S2 S3 E1 E2 W1 W2, in each link's frame


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return cell.build_cell()


def _id(model, obj, name):
    return mujoco.mj_name2id(model, obj, name)


def _at_home(model) -> mujoco.MjData:
    data = mujoco.MjData(model)
    for side in cell.SIDES:
        dev = cell.arm_device(model, side)
        data.qpos[list(dev.qpos_adr)] = dev.home_q
        data.ctrl[list(dev.actuator_ids)] = dev.home_q
    mujoco.mj_forward(model, data)
    return data


def _step_with_feedforward(model, data, seconds: float) -> None:
    """Step like the sim does: arm gravity/Coriolis feed-forward (qfrc_bias) on the arm joints."""
    dofs = [a for side in cell.SIDES for a in cell.arm_device(model, side).dof_adr]
    for _ in range(int(round(seconds / model.opt.timestep))):
        data.qfrc_applied[:] = 0.0
        data.qfrc_applied[dofs] = data.qfrc_bias[dofs]
        mujoco.mj_step(model, data)


# ------------------------------------------------------------------ loading and the naming contract


def test_component_models_load_alone():
    for name in ("pa10", "barrett_bh8", "sdh2", "torso"):
        m = mujoco.MjModel.from_xml_path(str(cell.MODELS_DIR / f"{name}.xml"))
        assert m.nbody > 1, name


def test_cell_options(model):
    assert model.opt.timestep == pytest.approx(0.001)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def test_arm_naming_contract(model):
    O = mujoco.mjtObj
    for side in cell.SIDES:
        for k in range(1, 8):
            j = _id(model, O.mjOBJ_JOINT, f"{side}_j{k}")
            assert j >= 0 and model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
            a = _id(model, O.mjOBJ_ACTUATOR, f"{side}_a{k}")
            assert a >= 0 and model.actuator_trnid[a, 0] == j
            # a position actuator: gain kp, bias -kp q
            assert model.actuator_biasprm[a, 1] == pytest.approx(-model.actuator_gainprm[a, 0])
            assert model.jnt_limited[j] and model.jnt_actfrclimited[j]
            assert model.body_gravcomp[model.jnt_bodyid[j]] == 0  # the sim feeds gravity forward
        for name in (f"{side}_ft_site", f"{side}_hand_frame", f"{side}_hand_mount"):
            assert _id(model, O.mjOBJ_SITE, name) >= 0, name
        assert _id(model, O.mjOBJ_BODY, f"{side}_ft_body") >= 0
        force = _id(model, O.mjOBJ_SENSOR, f"{side}_ft_force")
        torque = _id(model, O.mjOBJ_SENSOR, f"{side}_ft_torque")
        assert model.sensor_type[force] == mujoco.mjtSensor.mjSENS_FORCE
        assert model.sensor_type[torque] == mujoco.mjtSensor.mjSENS_TORQUE
        for f in ("f1", "f2", "f3"):
            assert _id(model, O.mjOBJ_BODY, f"{side}_{f}") >= 0
            assert _id(model, O.mjOBJ_SITE, f"{side}_{f}_pad") >= 0
            for r, c in itertools.product(range(4), range(3)):
                name = f"{side}_{f}_tx_{r}_{c}"
                s = _id(model, O.mjOBJ_SENSOR, name)
                assert s >= 0 and model.sensor_type[s] == mujoco.mjtSensor.mjSENS_TOUCH, name
                assert model.sensor_objid[s] == _id(model, O.mjOBJ_SITE, name)
        assert cell.numeric(model, f"{side}_vel_limits").shape == (7,)
        assert cell.numeric(model, f"{side}_home_q").shape == (7,)
    assert cell.numeric(model, "table_top").shape == (5,)
    assert cell.numeric(model, "table_reach").shape == (4,)
    assert _id(model, O.mjOBJ_CAMERA, "head_rgbd") >= 0


def test_table_top_numeric_is_the_table(model):
    data = _at_home(model)
    g = _id(model, mujoco.mjtObj.mjOBJ_GEOM, "table_top")
    centre, half = data.geom_xpos[g], model.geom_size[g]
    expected = [centre[0] - half[0], centre[0] + half[0], centre[1] - half[1], centre[1] + half[1],
                centre[2] + half[2]]
    np.testing.assert_allclose(cell.numeric(model, "table_top"), expected, atol=POSITION_TOL_M)


def test_pa10_limits_and_chain(model):
    dev = cell.arm_device(model, "right")
    deg = np.degrees(dev.q_max)
    np.testing.assert_allclose(deg, [177, 94, 174, 137, 255, 165, 255])
    np.testing.assert_allclose(dev.q_min, -dev.q_max)
    np.testing.assert_allclose(dev.vel_limits, [1, 1, 2, 2, 2 * np.pi, 2 * np.pi, 2 * np.pi], rtol=1e-4)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    anchors = [data.xanchor[j] for j in dev.joint_ids]
    flange = data.site_xpos[_id(model, mujoco.mjtObj.mjOBJ_SITE, "right_flange")]
    # base->S2 0.317 (from the mount), S2->E1 0.45, E1->W1 0.48, W1->flange 0.07
    mount = data.xpos[dev.mount_body]
    assert np.linalg.norm(anchors[1] - mount) == pytest.approx(0.317)
    assert np.linalg.norm(anchors[3] - anchors[1]) == pytest.approx(0.45)
    assert np.linalg.norm(anchors[5] - anchors[3]) == pytest.approx(0.48)
    assert np.linalg.norm(flange - anchors[5]) == pytest.approx(0.07)
    for j, axis in zip(dev.joint_ids, ARM_JOINT_AXES, strict=True):
        np.testing.assert_allclose(model.jnt_axis[j], {"y": [0, 1, 0], "z": [0, 0, 1]}[axis])
    arm_mass = sum(model.body_mass[_id(model, mujoco.mjtObj.mjOBJ_BODY, f"right_{b}")]
                   for b in ("base", "link1", "link2", "link3", "link4", "link5", "link6", "link7"))
    assert 35.0 <= arm_mass <= 40.0


def test_hand_devices(model):
    right, left = cell.hand_device(model, "right"), cell.hand_device(model, "left")
    assert right.kind == "barrett" and left.kind == "sdh2"
    assert len(right.actuator_ids) == 4 and len(left.actuator_ids) == 7
    assert model.body_subtreemass[right.base_body] == pytest.approx(1.2, abs=0.1)
    assert model.body_subtreemass[left.base_body] == pytest.approx(1.95, abs=0.1)
    for hand in (right, left):
        for pad in hand.pads:
            assert pad.shape[0] * pad.shape[1] == len(pad.sensor_adr) >= 12
            assert np.allclose(pad.positions[:, 2], 0.0)  # on the pad surface
            rows = pad.positions[:, 0].reshape(pad.shape)
            cols = pad.positions[:, 1].reshape(pad.shape)
            assert np.all(np.diff(rows, axis=0) > 0) and np.all(np.diff(cols, axis=1) > 0)  # row-major
    with pytest.raises(ValueError, match="side"):
        cell.hand_device(model, "middle")


def test_missing_name_is_named():
    spec = cell.cell_spec()
    spec.delete(spec.sensor("left_ft_torque"))
    broken = spec.compile()
    with pytest.raises(ValueError, match="left_ft_torque"):
        cell.arm_device(broken, "left")
    cell.arm_device(broken, "right")  # the other arm is untouched


# ------------------------------------------------------------------ Pinocchio


@pytest.mark.parametrize("side", cell.SIDES)
def test_pinocchio_matches_mujoco(model, side):
    dev = cell.arm_device(model, side)
    pm = pin.buildModelFromMJCF(cell.arm_mjcf(side))
    pd = pm.createData()
    assert pm.nq == 7 and [pm.names[i] for i in range(1, 8)] == list(dev.joint_names)
    frame = pm.getFrameId(dev.hand_site_name)
    assert frame < len(pm.frames)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(11)
    for _ in range(20):
        q = rng.uniform(dev.q_min, dev.q_max)
        data.qpos[:] = model.qpos0
        data.qpos[list(dev.qpos_adr)] = q
        mujoco.mj_forward(model, data)
        pin.framesForwardKinematics(pm, pd, q)
        placement = pd.oMf[frame]
        np.testing.assert_allclose(placement.translation, data.site_xpos[dev.hand_site], atol=POSITION_TOL_M)
        np.testing.assert_allclose(placement.rotation, data.site_xmat[dev.hand_site].reshape(3, 3),
                                   atol=ROTATION_TOL)
        # same masses: gravity torques agree (hand rigid at its zero configuration in both)
        tau_g = pin.computeGeneralizedGravity(pm, pd, q)
        np.testing.assert_allclose(tau_g, data.qfrc_bias[list(dev.dof_adr)], atol=GRAVITY_TOL_NM)


def test_hand_frame_placement_in_parent(model):
    """The constant placement exposed for drivers that attach the hand frame themselves."""
    data = _at_home(model)
    for side in cell.SIDES:
        dev = cell.arm_device(model, side)
        body = _id(model, mujoco.mjtObj.mjOBJ_BODY, dev.hand_parent_body)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, dev.hand_in_parent_quat)
        world_r = data.xmat[body].reshape(3, 3)
        np.testing.assert_allclose(data.xpos[body] + world_r @ dev.hand_in_parent_pos,
                                   data.site_xpos[dev.hand_site], atol=POSITION_TOL_M)
        np.testing.assert_allclose(world_r @ rot.reshape(3, 3), data.site_xmat[dev.hand_site].reshape(3, 3),
                                   atol=ROTATION_TOL)


# ------------------------------------------------------------------ reach


def _ik(model, data, dev, pos, rot, q0, iters=300, damping=0.02):
    """Damped least squares on the hand frame with MuJoCo's site Jacobian; returns (q, pos err, ang err)."""
    jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    dofs, q = list(dev.dof_adr), q0.copy()
    for _ in range(iters):
        data.qpos[list(dev.qpos_adr)] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        err = np.concatenate([pos - data.site_xpos[dev.hand_site],
                              rotation_error(rot, data.site_xmat[dev.hand_site].reshape(3, 3))])
        if np.linalg.norm(err[:3]) < 1e-5 and np.linalg.norm(err[3:]) < 1e-4:
            break
        mujoco.mj_jacSite(model, data, jp, jr, dev.hand_site)
        jac = np.vstack([jp[:, dofs], jr[:, dofs]])
        dq = jac.T @ np.linalg.solve(jac @ jac.T + damping**2 * np.eye(6), err)
        dq *= min(1.0, 0.2 / max(np.abs(dq).max(), 1e-12))  # at most 0.2 rad a step
        q = np.clip(q + dq, dev.q_min, dev.q_max)
    data.qpos[list(dev.qpos_adr)] = q
    mujoco.mj_kinematics(model, data)
    return (q, np.linalg.norm(pos - data.site_xpos[dev.hand_site]),
            np.linalg.norm(rotation_error(rot, data.site_xmat[dev.hand_site].reshape(3, 3))))


def _reach_all(model, side, targets, rot) -> list[tuple]:
    """IK every target, warm-started from the previous solution, then home, then fixed random seeds."""
    dev = cell.arm_device(model, side)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    seeds = [rng.uniform(dev.q_min, dev.q_max) for _ in range(8)]
    prev, misses = dev.home_q, []
    for p in targets:
        for q0 in [prev, dev.home_q, *seeds]:
            q, e_pos, e_ang = _ik(model, data, dev, p, rot, q0)
            if e_pos <= REACH_POS_TOL_M and e_ang <= REACH_ANG_TOL_RAD:
                assert np.all(q >= dev.q_min) and np.all(q <= dev.q_max)
                prev = q
                break
        else:
            misses.append((tuple(np.round(p, 3)), e_pos, math.degrees(e_ang)))
    return misses


def _serpentine(x_range, y_range, z, step):
    xs = np.arange(x_range[0], x_range[1] + 1e-9, step)
    ys = np.arange(y_range[0], y_range[1] + 1e-9, step)
    return [np.array([x, y, z]) for i, x in enumerate(xs) for y in (ys if i % 2 == 0 else ys[::-1])]


TOP_GRASP = np.column_stack([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # hand z down, hand x forward


@pytest.mark.parametrize("side", cell.SIDES)
def test_top_grasps_reach_table_reach(model, side):
    x0, x1, y0, y1 = cell.numeric(model, "table_reach")
    assert x1 - x0 >= 0.35 and y1 - y0 >= 0.5
    top = cell.numeric(model, "table_top")
    assert top[0] <= x0 and x1 <= top[1] and top[2] <= y0 and y1 <= top[3]
    targets = _serpentine((x0, x1), (y0, y1), top[4] + REACH_HEIGHT_M, REACH_GRID_STEP_M)
    assert len(targets) >= 80
    assert _reach_all(model, side, targets, TOP_GRASP) == []


def test_left_hand_side_grasps_a_standing_bottle(model):
    """Hand z horizontal toward +x (approach from the robot), palm axis across, at bottle mid-height."""
    top = cell.numeric(model, "table_top")
    side_grasp = np.column_stack([[0, 1.0, 0], [0, 0, 1.0], [1.0, 0, 0]])
    targets = _serpentine((0.4, 0.6), (0.0, 0.2), top[4] + 0.1, 0.1)
    assert _reach_all(model, "left", targets, side_grasp) == []


# ------------------------------------------------------------------ statics and collisions


def test_no_contacts_at_home(model):
    data = _at_home(model)
    pairs = [(model.geom(c.geom1).name, model.geom(c.geom2).name) for c in data.contact[:data.ncon]]
    assert pairs == []
    for side in cell.SIDES:
        z = data.site_xpos[cell.arm_device(model, side).hand_site][2]
        assert z > cell.numeric(model, "table_top")[4] + 0.1  # above the table


def test_home_holds_still_under_gravity_feedforward(model):
    data = _at_home(model)
    _step_with_feedforward(model, data, HOLD_TIME_S)
    for side in cell.SIDES:
        dev = cell.arm_device(model, side)
        drift = np.abs(data.qpos[list(dev.qpos_adr)] - dev.home_q).max()
        assert drift < HOLD_DRIFT_TOL_RAD, side


def test_without_feedforward_the_arm_sags(model):
    """The gains are not so stiff that gravity feed-forward does not matter (and there is no gravcomp)."""
    data = _at_home(model)
    for _ in range(int(HOLD_TIME_S / model.opt.timestep)):
        mujoco.mj_step(model, data)
    dev = cell.arm_device(model, "right")
    assert np.abs(data.qpos[list(dev.qpos_adr)] - dev.home_q).max() > HOLD_DRIFT_TOL_RAD


def test_ft_reads_the_hanging_hand(model):
    """Sign convention of ArmDevice: force = support of the load, up in the world, |F| = m g."""
    data = _at_home(model)
    _step_with_feedforward(model, data, 0.3)
    g = -model.opt.gravity
    for side in cell.SIDES:
        dev = cell.arm_device(model, side)
        force = data.sensordata[dev.ft_force_adr:dev.ft_force_adr + 3]
        rot = data.site_xmat[dev.ft_site].reshape(3, 3)
        np.testing.assert_allclose(rot @ force, dev.load_mass * g, atol=FT_STATIC_TOL_N)
        torque = data.sensordata[dev.ft_torque_adr:dev.ft_torque_adr + 3]
        lever = rot @ dev.load_com
        np.testing.assert_allclose(rot @ torque, np.cross(lever, dev.load_mass * g), atol=FT_STATIC_TOL_NM)


def test_ft_pressing_down_adds_along_sensor_z(model):
    """Sign convention of ArmDevice: the table pushing the hand back adds force along the sensor's +z."""
    data = _at_home(model)
    dev = cell.arm_device(model, "right")
    scratch = mujoco.MjData(model)
    top_z = cell.numeric(model, "table_top")[4]
    readings = []
    for z in (top_z + 0.25, top_z + 0.13):  # free, then the fingertips (0.144 m) below the table top
        q, e_pos, _ = _ik(model, scratch, dev, np.array([0.5, -0.2, z]), TOP_GRASP,
                          data.qpos[list(dev.qpos_adr)].copy())
        assert e_pos < REACH_POS_TOL_M
        data.ctrl[list(dev.actuator_ids)] = q
        _step_with_feedforward(model, data, 1.0)
        readings.append(data.sensordata[dev.ft_force_adr:dev.ft_force_adr + 3].copy())
    assert readings[1][2] - readings[0][2] > PRESS_MIN_N


def test_hand_geoms_collide_with_the_world(model):
    table = _id(model, mujoco.mjtObj.mjOBJ_GEOM, "table_top")
    for side in cell.SIDES:
        hand = cell.hand_device(model, side)
        geoms = [g for g in range(model.ngeom) if cell._is_descendant(model, int(model.geom_bodyid[g]),
                                                                         hand.base_body)]
        assert geoms
        for g in geoms:
            assert (model.geom_contype[g] & model.geom_conaffinity[table]) or \
                   (model.geom_contype[table] & model.geom_conaffinity[g]), model.geom(g).name
        tips = [_id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{side}_{f}_dist_geom") for f in hand.fingers]
        assert all(model.geom_condim[t] in (4, 6) for t in tips)


# ------------------------------------------------------------------ hands


def _hand_ctrl(model, data, side, joint, value):
    hand = cell.hand_device(model, side)
    a = hand.actuator_ids[hand.actuator_joints.index(f"{side}_hand_{joint}")]
    data.ctrl[a] = value


def _q(model, data, joint):
    return data.qpos[model.jnt_qposadr[_id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)]]


def test_barrett_distal_follows_proximal(model):
    data = _at_home(model)
    targets = {"f1_prox": 1.2, "f2_prox": 0.6, "f3_prox": 1.5}  # spread 0: F1/F2 pass beside F3
    for joint, value in targets.items():
        _hand_ctrl(model, data, "right", joint, value)
    _step_with_feedforward(model, data, SETTLE_TIME_S)
    for f in ("f1", "f2", "f3"):
        prox, dist = _q(model, data, f"right_hand_{f}_prox"), _q(model, data, f"right_hand_{f}_dist")
        assert prox == pytest.approx(targets[f"{f}_prox"], abs=SETTLE_TOL_RAD)
        assert dist == pytest.approx(prox / 3.0, abs=COUPLING_TOL_RAD)


def test_barrett_spread_turns_f1_and_f2_together(model):
    data = _at_home(model)
    _hand_ctrl(model, data, "right", "spread", math.radians(90))
    _step_with_feedforward(model, data, SETTLE_TIME_S)
    spread = _q(model, data, "right_hand_spread")
    assert spread == pytest.approx(math.radians(90), abs=SETTLE_TOL_RAD)
    assert _q(model, data, "right_hand_spread_f2") == pytest.approx(spread, abs=COUPLING_TOL_RAD)
    # at 90 deg F1 and F2 close toward each other (opposed, pinch)
    c1, c2 = (data.xmat[_id(model, mujoco.mjtObj.mjOBJ_BODY, f"right_{f}_prox")].reshape(3, 3)[:, 0]
              for f in ("f1", "f2"))
    assert c1 @ c2 == pytest.approx(-1.0, abs=1e-3)


def test_sdh2_rotating_fingers_move_together(model):
    data = _at_home(model)
    _hand_ctrl(model, data, "left", "rot", math.radians(60))
    _step_with_feedforward(model, data, SETTLE_TIME_S)
    rot1, rot3 = _q(model, data, "left_hand_rot"), _q(model, data, "left_hand_rot_f3")
    assert rot1 == pytest.approx(math.radians(60), abs=SETTLE_TOL_RAD)
    assert rot3 == pytest.approx(rot1, abs=COUPLING_TOL_RAD)
    # at 60 deg the three fingers close toward the palm centre (tripod): each finger's closing
    # direction (its proximal body x axis) points at the hand frame's z axis
    hand = cell.hand_device(model, "left")
    centre, zaxis = data.site_xpos[hand.hand_site], data.site_xmat[hand.hand_site].reshape(3, 3)[:, 2]
    for f in hand.fingers:
        body = _id(model, mujoco.mjtObj.mjOBJ_BODY, f"left_{f}_prox")
        to_axis = centre - data.xpos[body]
        to_axis -= (to_axis @ zaxis) * zaxis
        closing = data.xmat[body].reshape(3, 3)[:, 0]
        assert closing @ to_axis / np.linalg.norm(to_axis) == pytest.approx(1.0, abs=1e-3), f


@pytest.mark.parametrize("side", cell.SIDES)
def test_fingertip_pressing_a_box_reads_on_its_taxels(side):
    """A small box fixed where F1's pad arrives at 0.6 rad: closing further, F1 presses it; taxel 5 reads."""
    probe = cell.build_cell()
    pad = cell.hand_device(probe, side).pad("f1")
    taxel = 5  # row 1, col 2
    data = _at_home(probe)
    contact_q = {f"{side}_hand_f1_prox": 0.6, f"{side}_hand_f1_dist": 0.2 if side == "right" else 0.0}
    for joint, value in contact_q.items():
        data.qpos[probe.jnt_qposadr[_id(probe, mujoco.mjtObj.mjOBJ_JOINT, joint)]] = value
    mujoco.mj_kinematics(probe, data)
    pad_rot = data.site_xmat[pad.pad_site].reshape(3, 3).copy()
    # box face on the pad surface over one taxel, smaller than the taxel
    half = np.array([0.8 * pad.half_size[0], 0.8 * pad.half_size[1], 0.01])
    centre = data.site_xpos[pad.pad_site] + pad_rot @ (pad.positions[taxel] + [0, 0, half[2]])
    spec = cell.cell_spec()
    box = spec.worldbody.add_body(name="probe_box", pos=centre, quat=rot_to_quat(pad_rot))
    box.add_geom(name="probe_box_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=half)
    model = spec.compile()
    data = _at_home(model)
    _hand_ctrl(model, data, side, "f1_prox", 0.9)
    if side == "left":
        _hand_ctrl(model, data, side, "f1_dist", 0.0)
    _step_with_feedforward(model, data, 0.5)
    hand = cell.hand_device(model, side)
    pad = hand.pad("f1")
    readings = data.sensordata[list(pad.sensor_adr)]
    box_geom = _id(model, mujoco.mjtObj.mjOBJ_GEOM, "probe_box_geom")
    normal = 0.0
    for i, c in enumerate(data.contact[:data.ncon]):
        if box_geom in (c.geom1, c.geom2):
            f = np.zeros(6)
            mujoco.mj_contactForce(model, data, i, f)
            normal += f[0]
    assert readings.sum() > TOUCH_MIN_N
    assert readings.sum() == pytest.approx(normal, rel=TOUCH_SUM_REL_TOL)
    assert int(np.argmax(readings)) == taxel
    assert readings[taxel] == pytest.approx(readings.sum(), rel=TOUCH_SUM_REL_TOL)
    for other in hand.pads:
        if other.name != "f1":
            assert data.sensordata[list(other.sensor_adr)].sum() == 0.0


def _pad_geom(model: mujoco.MjModel, pad: cell.TactilePad) -> int:
    """The one collision geom of the distal link that carries ``pad``."""
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == pad.body]
    assert len(geoms) == 1, [model.geom(g).name for g in geoms]
    return geoms[0]


def _pad_rot(model: mujoco.MjModel, site: int) -> np.ndarray:
    """(3, 3) rotation of a site in its body's frame."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.site_quat[site])
    return rot.reshape(3, 3)


def _face_in_pad(model: mujoco.MjModel, pad: cell.TactilePad) -> tuple[np.ndarray, np.ndarray]:
    """(3,) lower and upper corners of the distal link's box in the pad frame, m (upper z: the pad face)."""
    g = _pad_geom(model, pad)
    assert model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.geom_quat[g])
    corners = np.array(list(itertools.product((-1, 1), repeat=3))) * model.geom_size[g]
    body = model.geom_pos[g] + corners @ rot.reshape(3, 3).T
    pad_rot = _pad_rot(model, pad.pad_site)
    in_pad = (body - model.site_pos[pad.pad_site]) @ pad_rot
    return in_pad.min(axis=0), in_pad.max(axis=0)


def _taxel_boxes(model: mujoco.MjModel, pad: cell.TactilePad) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) lower and upper corners of the taxel boxes in the pad frame, m, row-major."""
    pad_rot = _pad_rot(model, pad.pad_site)
    lo, hi = [], []
    for s in pad.site_ids:
        assert model.site_type[s] == mujoco.mjtGeom.mjGEOM_BOX
        half = np.abs(pad_rot.T @ _pad_rot(model, s)) @ model.site_size[s]
        centre = (model.site_pos[s] - model.site_pos[pad.pad_site]) @ pad_rot
        lo.append(centre - half)
        hi.append(centre + half)
    return np.array(lo), np.array(hi)


def test_taxels_tile_the_pad_face_without_overlapping(model):
    """Per pad: identical boxes (the one half_size of hand_device), no two overlapping, no gaps
    between them, together covering the distal link's whole inner face past every edge, deep
    enough into the link and out of it, centred on the face."""
    for side in cell.SIDES:
        for pad in cell.hand_device(model, side).pads:
            where = f"{side} {pad.name}"
            lo, hi = _taxel_boxes(model, pad)
            np.testing.assert_allclose(hi - lo, np.tile(2 * pad.half_size, (len(lo), 1)), atol=1e-12)
            np.testing.assert_allclose((lo + hi) / 2, pad.positions, atol=1e-12)
            for i, j in itertools.combinations(range(len(lo)), 2):
                overlap = np.minimum(hi[i], hi[j]) - np.maximum(lo[i], lo[j])
                assert np.any(overlap <= 1e-9), (where, pad.site_ids[i], pad.site_ids[j], overlap)
            # no gaps: the disjoint footprints add up to their bounding rectangle
            area = np.prod((hi - lo)[:, :2], axis=1).sum()
            box_lo, box_hi = lo.min(axis=0), hi.max(axis=0)
            assert area == pytest.approx(np.prod((box_hi - box_lo)[:2]), rel=1e-9), where
            face_lo, face_hi = _face_in_pad(model, pad)
            assert face_hi[2] == pytest.approx(0.0, abs=1e-9), where  # the pad frame is on the face
            assert np.all(box_lo[:2] <= face_lo[:2] - TAXEL_MARGIN_MIN_M), (where, box_lo, face_lo)
            assert np.all(box_hi[:2] >= face_hi[:2] + TAXEL_MARGIN_MIN_M), (where, box_hi, face_hi)
            assert np.all(lo[:, 2] <= -TAXEL_DEPTH_MIN_M) and np.all(hi[:, 2] >= TAXEL_DEPTH_MIN_M), where
            # not through the link: a contact on its back face stays off the pad
            assert np.all(lo[:, 2] > face_lo[2] + TAXEL_MARGIN_MIN_M), where


#: where the cylinder (axis along the pad's width) touches the pad: (along, across, kind). ``along``
#: is the fraction of the face's length from the distal joint to the tip; "face" cases touch with
#: the cylinder's side at that line, "over_tip" with the cylinder beyond the tip, on the tip edge;
#: ``across`` shifts it along its axis, as a fraction of the pad's half width (0: centred).
CYL_CASES = (
    (0.0, 0.0, "face"),  # on the edge at the distal joint
    (0.2, 0.0, "face"),
    (0.5, 0.0, "face"),
    (0.8, 0.0, "face"),
    (1.0, 0.0, "face"),  # on the tip edge
    (1.0, 0.0, "over_tip"),  # beyond the tip, on the tip edge
    (0.5, 0.5, "face"),  # shifted along its axis: its end on the pad, halfway to a side
)


def _press_cylinders(case: tuple[float, float, str]) -> list[dict]:
    """Press one cylinder across each pad of both hands at once, as ``case`` places it.

    Each cylinder (mocap, fixed) collides with its pad's geom only (an explicit contact pair with
    the pad's contact parameters), so the proximal link cannot shield the pad's joint end and no
    other finger shares the load. The hands start open at home with each cylinder touching its
    pad; then every finger's references close ``CYL_PRESS_RAD`` further and the fingers press for
    ``CYL_PRESS_S``. Returns per pad: side, finger, taxel sum, the pad geom's contact normal
    force (mj_contactForce) and the contact points in the pad frame.
    """
    along, across, kind = case
    probe = cell.build_cell()
    spec = cell.cell_spec()
    pads = [pad for side in cell.SIDES for pad in cell.hand_device(probe, side).pads]
    for k, pad in enumerate(pads):
        g = _pad_geom(probe, pad)
        slide, spin, roll = probe.geom_friction[g]
        body = spec.worldbody.add_body(name=f"press_cyl_{k}", mocap=True, pos=[0, 0, -1 - k])
        body.add_geom(name=f"press_cyl_{k}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                      size=[CYL_RADIUS_M, CYL_HALF_LENGTH_M, 0], contype=0, conaffinity=0)
        spec.add_pair(geomname1=f"press_cyl_{k}", geomname2=probe.geom(g).name,
                      condim=int(probe.geom_condim[g]), friction=[slide, slide, spin, roll, roll],
                      solref=probe.geom_solref[g].tolist(), solimp=probe.geom_solimp[g].tolist())
    model = spec.compile()
    pads = [(side, pad) for side in cell.SIDES for pad in cell.hand_device(model, side).pads]
    data = _at_home(model)
    for k, (_, pad) in enumerate(pads):
        face_lo, face_hi = _face_in_pad(model, pad)
        x = face_lo[0] + along * (face_hi[0] - face_lo[0])
        y = across * face_hi[1] + (CYL_HALF_LENGTH_M - face_hi[1] if across else 0.0)
        if kind == "over_tip":
            reach = 0.3 * CYL_RADIUS_M
            centre = [face_hi[0] + reach, y, math.sqrt(CYL_RADIUS_M**2 - reach**2)]
        else:
            centre = [x, y, CYL_RADIUS_M]
        rot = data.site_xmat[pad.pad_site].reshape(3, 3)
        axes = np.column_stack([rot[:, 0], rot[:, 2], -rot[:, 1]])  # the cylinder's axis along the pad's y
        mocap = model.body_mocapid[_id(model, mujoco.mjtObj.mjOBJ_BODY, f"press_cyl_{k}")]
        data.mocap_pos[mocap] = data.site_xpos[pad.pad_site] + rot @ centre
        data.mocap_quat[mocap] = rot_to_quat(axes)
    for side in cell.SIDES:
        hand = cell.hand_device(model, side)
        for a, joint in zip(hand.actuator_ids, hand.actuator_joints, strict=True):
            if joint.endswith(("_prox", "_dist")):
                data.ctrl[a] = CYL_PRESS_RAD
    _step_with_feedforward(model, data, CYL_PRESS_S)
    mujoco.mj_forward(model, data)
    out = []
    for k, (side, pad) in enumerate(pads):
        cyl = _id(model, mujoco.mjtObj.mjOBJ_GEOM, f"press_cyl_{k}")
        g = _pad_geom(model, pad)
        rot = data.site_xmat[pad.pad_site].reshape(3, 3)
        normal, points, f = 0.0, [], np.zeros(6)
        for i, c in enumerate(data.contact[:data.ncon]):
            if {int(c.geom1), int(c.geom2)} == {cyl, g}:
                mujoco.mj_contactForce(model, data, i, f)
                normal += f[0]
                points.append((c.pos - data.site_xpos[pad.pad_site]) @ rot)
        out.append(dict(side=side, finger=pad.name, taxels=float(data.sensordata[list(pad.sensor_adr)].sum()),
                        normal=normal, points=np.array(points).reshape(-1, 3), face=_face_in_pad(model, pad)))
    return out


@pytest.mark.parametrize("case", CYL_CASES, ids=[f"{k}-{a:g}-{c:g}" for a, c, k in CYL_CASES])
def test_cylinder_pressed_across_a_pad_reads_its_contact_force(case):
    """A cylinder lying across a flat pad (the cylindrical power grasp) touches it along a line, which
    MuJoCo represents by contact points at the ends of the line: the pad's sides. The taxels must
    cover those, and the pad's joint and tip edges, on every pad of both hands, wherever along the
    pad the cylinder lies, and count each contact once."""
    along, across, kind = case
    for r in _press_cylinders(case):
        where = (r["side"], r["finger"], r["points"].round(4).tolist())
        (face_lo, face_hi), pts = r["face"], r["points"]
        assert r["normal"] > CYL_TOUCH_MIN_N, where
        assert r["taxels"] == pytest.approx(r["normal"], rel=CYL_SUM_REL_TOL), where
        # the case touches the edges it is about
        if kind == "face" and 0.0 < along < 1.0:  # lying on the face: MuJoCo's points at its sides
            assert np.any(np.abs(pts[:, 1]) > face_hi[1] - EDGE_NEAR_M), where
        if along == 1.0:
            assert np.any(pts[:, 0] > face_hi[0] - EDGE_NEAR_M), where
        if along == 0.0:
            assert np.any(pts[:, 0] < face_lo[0] + JOINT_EDGE_NEAR_M), where


# ------------------------------------------------------------------ camera


def test_camera_intrinsics_and_view(model):
    width, height, fx, fy, cx, cy = cell.numeric(model, "head_rgbd_intrinsics")
    cam = _id(model, mujoco.mjtObj.mjOBJ_CAMERA, "head_rgbd")
    assert (width, height) == (640, 480)
    assert model.cam_fovy[cam] == pytest.approx(CAMERA_FOVY_DEG)
    assert fy == pytest.approx((height / 2) / math.tan(math.radians(model.cam_fovy[cam]) / 2), rel=1e-5)
    assert fx == pytest.approx(fy)
    assert (cx, cy) == pytest.approx(((width - 1) / 2, (height - 1) / 2))
    data = _at_home(model)
    pos, rot = data.cam_xpos[cam], data.cam_xmat[cam].reshape(3, 3)
    x0, x1, y0, y1 = cell.numeric(model, "table_reach")
    z = cell.numeric(model, "table_top")[4]
    for x, y in itertools.product((x0, x1), (y0, y1)):
        p = rot.T @ (np.array([x, y, z]) - pos)  # MuJoCo camera: x right, y up, looking along -z
        assert p[2] < 0
        u, v = cx + fx * p[0] / -p[2], cy - fy * p[1] / -p[2]
        assert 0 <= u < width and 0 <= v < height, (x, y, u, v)


def test_nothing_blocks_the_camera_view_of_table_reach_at_home(model):
    """Rays from the camera to a grid over table_reach hit the table top first (arms at home)."""
    data = _at_home(model)
    cam = _id(model, mujoco.mjtObj.mjOBJ_CAMERA, "head_rgbd")
    table = _id(model, mujoco.mjtObj.mjOBJ_GEOM, "table_top")
    x0, x1, y0, y1 = cell.numeric(model, "table_reach")
    z = cell.numeric(model, "table_top")[4]
    geomid = np.zeros(1, dtype=np.int32)
    for x, y in itertools.product(np.linspace(x0, x1, 5), np.linspace(y0, y1, 5)):
        d = np.array([x, y, z]) - data.cam_xpos[cam]
        dist = mujoco.mj_ray(model, data, data.cam_xpos[cam], d / np.linalg.norm(d), None, 1, -1, geomid)
        assert geomid[0] == table and dist == pytest.approx(np.linalg.norm(d), abs=1e-6), (x, y)


# ------------------------------------------------------------------ scenarios


def test_build_cell_adds_scenario_objects():
    from common import scenario

    sc = scenario.load_scenario("grasp_cylinder", seed=0)
    model = cell.build_cell(scenario=sc)
    objects = [model.body(b).name for b in range(model.nbody) if model.body(b).name.startswith("obj_")]
    assert objects
    for name in objects:
        body = _id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        assert model.body_jntnum[body] == 1
        assert model.jnt_type[model.body_jntadr[body]] == mujoco.mjtJoint.mjJNT_FREE
    for side in cell.SIDES:  # the devices still resolve with objects in the model
        cell.arm_device(model, side)
        cell.hand_device(model, side)


def test_home_touches_no_scenario_object():
    from common import scenario

    for name in scenario.list_scenarios():
        model = cell.build_cell(scenario=scenario.load_scenario(name, seed=0))
        data = _at_home(model)
        robot = {b for b in range(model.nbody) if model.body(b).name.startswith(("right_", "left_"))}
        touching = [(model.geom(c.geom1).name, model.geom(c.geom2).name) for c in data.contact[:data.ncon]
                    if {int(model.geom_bodyid[c.geom1]), int(model.geom_bodyid[c.geom2])} & robot]
        assert touching == [], name
