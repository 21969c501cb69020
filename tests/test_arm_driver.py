"""The arm driver's logic with scripted hardware states, MuJoCo statics and the sim's World (no bus)."""

from __future__ import annotations

import threading
import time

import mujoco
import numpy as np
import pytest

import services.arm.driver as driver_mod
from common.cell import arm_device, build_cell
from common.messages import (
    ArmHwState,
    JointTrajectoryCommand,
    JointVelocityCommand,
    TareRequest,
    TwistCommand,
)
from services.arm.driver import ArmDriver
from services.arm.kinematics import LIMIT_MARGIN_RAD, ArmKinematics
from tests.arm_poses import arm_bodies, arm_contacts, best_direction, reachable_pose

PERIOD_NS = 2_000_000
WEIGHT_TOL_N = 0.5  # |F| after the weight compensation, hand free, static
WEIGHT_TORQUE_TOL_NM = 0.05
WRENCH_TOL_N = 1e-3  # a known external wrench is recovered to this (static, exact model)
WRENCH_TOL_NM = 1e-4
QACC_TOL = 1e-6  # rad/s^2: the static test poses really are static
WAYPOINT_TOL_RAD = 2e-3  # a trajectory passes each waypoint this close
VELOCITY_SLACK = 1.0 + 1e-9
REST_TICKS = 200  # 0.4 s for the arm to come to rest in the physics sim
CLOSED_LOOP_DIRECTION_TOL_DEG = 1.0  # twist in the physics sim, from rest, over 0.3 s


@pytest.fixture(scope="module")
def torso():
    return build_cell()


@pytest.fixture(scope="module")
def kin_right():
    return ArmKinematics.from_cell("right")


@pytest.fixture
def driver(kin_right):
    return ArmDriver(kin_right)


def hw_state(q, tick=0, qd=None, force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0), side="right",
             period_ns=PERIOD_NS) -> ArmHwState:
    return ArmHwState(stamp_ns=tick * period_ns, tick=tick, side=side, q=tuple(map(float, q)),
                      qd=tuple(map(float, qd if qd is not None else np.zeros(7))),
                      force=tuple(map(float, force)), torque=tuple(map(float, torque)))


def weight_reading(driver: ArmDriver, q) -> tuple[np.ndarray, np.ndarray]:
    """The raw FT reading of the free hand at rest (hand weight only), for scripted states."""
    return driver.kin.hand_weight_wrench(driver.kin.frames(q))


def mid_q(kin) -> np.ndarray:
    q = 0.5 * (kin.lower + kin.upper)
    q[1], q[3], q[5] = 0.4, 0.8, 0.5  # bent, away from the stretched-arm singularity
    return q


# ------------------------------------------------------------------ wrench


def static_reading(model, data, dev, q, ext_body=None, ext_force=None, ext_point=None):
    """Hold the arm at ``q`` (all joints, qacc = 0) in MuJoCo and read the wrist FT sensor.

    An optional external force (N, world) on body ``ext_body`` at ``ext_point`` (m, world) is what the
    environment exerts on the hand.  Returns the raw reading in the ArmHwState convention: the load
    the hand exerts on the sensor (MuJoCo's sensor gives the reaction on the hand: negated).
    """
    data.qpos[:] = model.qpos0
    data.qpos[list(dev.qpos_adr)] = q
    data.qvel[:] = 0.0
    data.xfrc_applied[:] = 0.0
    data.qfrc_applied[:] = 0.0
    mujoco.mj_forward(model, data)
    ext_q = np.zeros(model.nv)
    if ext_body is not None:
        com = data.xipos[ext_body]
        data.xfrc_applied[ext_body, :3] = ext_force
        data.xfrc_applied[ext_body, 3:] = np.cross(ext_point - com, ext_force)
        mujoco.mj_applyFT(model, data, ext_force, np.zeros(3), ext_point, ext_body, ext_q)
    data.qfrc_applied[:] = data.qfrc_bias - ext_q - data.qfrc_passive - data.qfrc_actuator
    mujoco.mj_forward(model, data)
    # this arm and its hand are static (the other arm may rest on something: its own business)
    dofs = arm_bodies(model, dev.side)[model.dof_bodyid]
    assert np.abs(data.qacc[dofs]).max() < QACC_TOL
    force = -data.sensordata[dev.ft_force_adr:dev.ft_force_adr + 3]
    torque = -data.sensordata[dev.ft_torque_adr:dev.ft_torque_adr + 3]
    return force.copy(), torque.copy()


def free_poses(model, kin, dev, rng, count, tries=5000):
    """Random configurations of the arm in which nothing touches the arm or its hand."""
    data = mujoco.MjData(model)
    bodies = arm_bodies(model, kin.side)
    found = 0
    for _ in range(tries):
        q = rng.uniform(kin.lower, kin.upper)
        data.qpos[:] = model.qpos0
        data.qpos[list(dev.qpos_adr)] = q
        mujoco.mj_forward(model, data)
        if arm_contacts(model, data, bodies) == 0:
            found += 1
            yield q
            if found == count:
                return
    raise AssertionError(f"only {found} of {count} contact-free poses of the {kin.side} arm in {tries} tries")


@pytest.mark.parametrize("side", ["right", "left"])
def test_weight_compensation_at_random_static_poses(torso, side):
    kin = ArmKinematics.from_cell(side)
    dev = arm_device(torso, side)
    driver = ArmDriver(kin)
    data = mujoco.MjData(torso)
    weight = kin.hand_load.mass_kg * np.linalg.norm(kin.gravity)
    for tick, q in enumerate(free_poses(torso, kin, dev, np.random.default_rng(10), 15)):
        force, torque = static_reading(torso, data, dev, q)
        assert np.linalg.norm(force) == pytest.approx(weight, rel=1e-6)  # the raw reading is the weight
        st = driver.on_hw_state(hw_state(q, tick, force=force, torque=torque, side=side))
        assert np.linalg.norm(st.wrench[:3]) < WEIGHT_TOL_N
        assert np.linalg.norm(st.wrench[3:]) < WEIGHT_TORQUE_TOL_NM
        assert np.linalg.norm(st.wrench_base[:3]) < WEIGHT_TOL_N


def test_external_wrench_in_the_hand_frame(torso, kin_right, driver):
    """A known push on the palm comes out in the hand frame, torque about the hand frame origin."""
    dev = arm_device(torso, "right")
    palm = mujoco.mj_name2id(torso, mujoco.mjtObj.mjOBJ_BODY, dev.hand_parent_body)
    data = mujoco.MjData(torso)
    rng = np.random.default_rng(11)
    for tick, q in enumerate(free_poses(torso, kin_right, dev, rng, 8)):
        pos, rot = kin_right.hand_pose(q)
        f_hand = rng.normal(size=3) * 5.0
        offset_hand = rng.normal(size=3) * 0.03
        force, torque = static_reading(torso, data, dev, q, palm, rot @ f_hand, pos + rot @ offset_hand)
        st = driver.on_hw_state(hw_state(q, tick, force=force, torque=torque))
        np.testing.assert_allclose(st.wrench[:3], f_hand, atol=WRENCH_TOL_N)
        np.testing.assert_allclose(st.wrench[3:], np.cross(offset_hand, f_hand), atol=WRENCH_TOL_NM)
        np.testing.assert_allclose(st.wrench_base[:3], rot @ f_hand, atol=WRENCH_TOL_N)


def test_pressing_along_hand_z_gives_negative_fz(torso, kin_right, driver):
    """Eq. 3.2/3.5 sign: the hand pushed along its +z onto a surface feels the surface push back, Fz < 0."""
    dev = arm_device(torso, "right")
    palm = mujoco.mj_name2id(torso, mujoco.mjtObj.mjOBJ_BODY, dev.hand_parent_body)
    data = mujoco.MjData(torso)
    q = next(free_poses(torso, kin_right, dev, np.random.default_rng(12), 1))
    pos, rot = kin_right.hand_pose(q)
    surface_push = -5.0 * rot[:, 2]  # the surface pushes back against the hand's approach direction
    force, torque = static_reading(torso, data, dev, q, palm, surface_push, pos)
    st = driver.on_hw_state(hw_state(q, force=force, torque=torque))
    assert st.wrench[2] == pytest.approx(-5.0, abs=WRENCH_TOL_N)


def test_tare_zeroes_the_wrench_and_reset_restores_it(kin_right, driver):
    q = mid_q(kin_right)
    assert not driver.tare().ok  # no state yet
    weight_f, weight_t = weight_reading(driver, q)
    load = np.array([0.0, 0.0, 3.0])  # e.g. an object held
    st = driver.on_hw_state(hw_state(q, 0, force=weight_f + load, torque=weight_t))
    assert np.linalg.norm(st.wrench[:3]) == pytest.approx(3.0, abs=1e-9)
    reply = driver.tare(TareRequest())
    assert reply.ok and np.linalg.norm(reply.offset[:3]) == pytest.approx(3.0, abs=1e-9)
    st = driver.on_hw_state(hw_state(q, 1, force=weight_f + load, torque=weight_t))
    assert np.linalg.norm(st.wrench) < 1e-9
    assert driver.tare(TareRequest(reset=True)).offset == (0.0,) * 6
    st = driver.on_hw_state(hw_state(q, 2, force=weight_f + load, torque=weight_t))
    assert np.linalg.norm(st.wrench[:3]) == pytest.approx(3.0, abs=1e-9)


# ------------------------------------------------------------------ streaming commands and the watchdog


def twist_cmd(twist, frame="base", tick=0, source=""):
    return TwistCommand(stamp_ns=tick * PERIOD_NS, tick=tick, twist=tuple(map(float, twist)), frame=frame,
                        source=source)


def test_twist_command_gives_the_dls_velocity(kin_right, driver):
    q = mid_q(kin_right)
    driver.on_hw_state(hw_state(q, 0))
    twist = np.array([0.0, 0.0, -0.05, 0.0, 0.0, 0.0])
    assert driver.set_twist(twist_cmd(twist))
    cmd = driver.command(0)
    assert cmd.tick == 0 and cmd.side == "right"
    np.testing.assert_allclose(kin_right.jacobian(q) @ np.array(cmd.qd), twist, atol=1e-9)
    assert driver.on_hw_state(hw_state(q, 1)).mode == "twist"


def test_watchdog_stops_a_stale_stream_once(kin_right, driver):
    q = mid_q(kin_right)
    driver.on_hw_state(hw_state(q, 0))
    driver.set_twist(twist_cmd([0.02, 0, 0, 0, 0, 0]))
    moving_ticks, events = [], []
    for tick in range(60):  # 120 ms of sim time, no new command after t = 0
        driver.on_hw_state(hw_state(q, tick))
        if np.linalg.norm(driver.command(tick).qd) > 0:
            moving_ticks.append(tick)
        events += driver.pop_events()
    watchdog_ns = driver.config.watchdog_ns
    assert max(moving_ticks) == watchdog_ns // PERIOD_NS  # moving while the command is <= 50 ms old
    assert [e.kind for e in events] == ["watchdog"]
    assert events[0].stamp_ns == (watchdog_ns // PERIOD_NS + 1) * PERIOD_NS
    assert driver.mode == "idle"
    # a fresh command moves the arm again, and re-arms the watchdog
    driver.set_twist(twist_cmd([0.02, 0, 0, 0, 0, 0], tick=60))
    driver.on_hw_state(hw_state(q, 60))
    assert np.linalg.norm(driver.command(60).qd) > 0


def test_sim_time_going_back_stops_the_motion(kin_right, driver):
    """A restarted sim restarts the clock: the stream's watchdog deadline would never come, so stop."""
    q = mid_q(kin_right)
    driver.on_hw_state(hw_state(q, 500))
    driver.set_twist(twist_cmd([0.02, 0, 0, 0, 0, 0], tick=500))
    assert np.linalg.norm(driver.command(500).qd) > 0
    driver.on_hw_state(hw_state(q, 0))
    assert driver.command(0).qd == (0.0,) * 7
    events = driver.pop_events()
    assert [e.kind for e in events] == ["watchdog"] and "went back" in events[0].message


def test_streaming_keeps_the_arm_moving(kin_right, driver):
    q = mid_q(kin_right)
    for tick in range(100):
        driver.on_hw_state(hw_state(q, tick))
        if tick % 10 == 0:  # every 20 ms, well inside the watchdog
            driver.set_joint_velocity(JointVelocityCommand(stamp_ns=tick * PERIOD_NS, tick=tick,
                                                           qd=(0.1,) + (0.0,) * 6))
        assert driver.command(tick).qd[0] == pytest.approx(0.1)
    assert driver.pop_events() == []


def test_a_guarded_twist_stops_in_the_drivers_own_tick(kin_right, driver):
    """The force guard stops the arm at the first state whose force reaches it, with no new command;
    the commander's late guarded twists are dropped until it sends an unguarded one."""
    q = mid_q(kin_right)
    weight_f, weight_t = weight_reading(driver, q)
    down = [0, 0, -0.01, 0, 0, 0]

    def state(tick, push_n):
        force = weight_f + np.array([0, 0, push_n])
        return driver.on_hw_state(hw_state(q, tick, force=force, torque=weight_t))

    state(0, 0.0)
    assert driver.set_twist(TwistCommand(stamp_ns=0, tick=0, twist=tuple(map(float, down)), stop_force_n=2.0))
    assert state(1, 1.9).mode == "twist" and np.linalg.norm(driver.command(1).qd) > 0
    assert state(2, 2.1).mode == "idle"
    assert driver.command(2).qd == (0.0,) * 7
    events = driver.pop_events()
    assert [e.kind for e in events] == ["guard"] and "2.1 N" in events[0].message
    # the commander, a round trip behind, still sends the guarded twist: the arm stays stopped
    # (even once the force has relaxed below the threshold)
    assert driver.set_twist(TwistCommand(stamp_ns=3 * PERIOD_NS, tick=3, twist=tuple(map(float, down)),
                                         stop_force_n=2.0))
    assert state(3, 1.5).mode == "idle" and driver.command(3).qd == (0.0,) * 7
    # an unguarded twist (here the stop it sends once it has seen the force) re-arms the guarded ones
    assert driver.set_twist(twist_cmd([0] * 6, tick=4))
    assert driver.set_twist(TwistCommand(stamp_ns=4 * PERIOD_NS, tick=4, twist=tuple(map(float, down)),
                                         stop_force_n=2.0))
    assert state(5, 1.5).mode == "twist" and np.linalg.norm(driver.command(5).qd) > 0
    assert driver.pop_events() == []


@pytest.mark.parametrize("guard, words", [(-1.0, ["TwistCommand.stop_force_n = -1.0", ">= 0"]),
                                          (float("nan"), ["TwistCommand.stop_force_n", "nan"])])
def test_a_bad_force_guard_is_refused(kin_right, driver, guard, words):
    start_moving(driver, mid_q(kin_right))
    assert not driver.set_twist(TwistCommand(stamp_ns=0, tick=0, twist=(0.0,) * 6, stop_force_n=guard))
    events = driver.pop_events()
    assert [e.kind for e in events] == ["refused"]
    assert all(w in events[0].message for w in words), events[0].message
    assert driver.mode == "idle"


# ------------------------------------------------------------------ refusals


def start_moving(driver, q):
    driver.on_hw_state(hw_state(q, 0))
    assert driver.set_twist(twist_cmd([0.02, 0, 0, 0, 0, 0]))
    assert np.linalg.norm(driver.command(0).qd) > 0


@pytest.mark.parametrize("twist, frame, words", [
    ([float("nan"), 0, 0, 0, 0, 0], "base", ["TwistCommand.twist[0]", "nan"]),
    ([0, 0, float("inf"), 0, 0, 0], "base", ["TwistCommand.twist[2]", "inf"]),
    ([0.6, 0, 0, 0, 0, 0], "base", ["linear speed 0.6 m/s", "0.5"]),
    ([0, 0, 0, 0, 1.6, 0], "base", ["angular speed 1.6 rad/s", "1.5"]),
    ([0, 0, 0, 0, 0], "base", ["TwistCommand.twist", "5 values, expected 6"]),
    ([0, 0, 0, 0, 0, 0], "tool", ["TwistCommand.frame", "'tool'"]),
])
def test_bad_twist_is_refused_and_the_arm_holds(kin_right, driver, twist, frame, words):
    q = mid_q(kin_right)
    weight_f, weight_t = weight_reading(driver, q)
    driver.on_hw_state(hw_state(q, 0, force=weight_f + [0, 0, 1.0], torque=weight_t))
    driver.tare()
    start_moving(driver, q)
    driver.pop_events()
    cmd = TwistCommand(stamp_ns=0, tick=0, twist=tuple(twist), frame=frame)
    assert not driver.set_twist(cmd)
    events = driver.pop_events()
    assert [e.kind for e in events] == ["refused"]
    for word in words:
        assert word in events[0].message
    st = driver.on_hw_state(hw_state(q, 1, force=weight_f + [0, 0, 1.0], torque=weight_t))
    assert driver.command(1).qd == (0.0,) * 7
    assert st.mode == "idle"
    assert np.linalg.norm(st.wrench) < 1e-9  # the tare is untouched


def test_joint_velocity_limits_refuse_and_scale(kin_right, driver):
    q = mid_q(kin_right)
    driver.on_hw_state(hw_state(q, 0))
    limit = kin_right.velocity_limit
    too_fast = np.zeros(7)
    too_fast[2] = 1.6 * limit[2]
    assert not driver.set_joint_velocity(JointVelocityCommand(stamp_ns=0, tick=0, qd=tuple(too_fast)))
    (event,) = driver.pop_events()
    assert event.kind == "refused" and "qd[2]" in event.message and "right_j3" in event.message
    assert driver.command(0).qd == (0.0,) * 7
    fast = np.zeros(7)
    fast[2], fast[0] = 1.2 * limit[2], 0.6 * limit[0]
    assert driver.set_joint_velocity(JointVelocityCommand(stamp_ns=0, tick=0, qd=tuple(fast)))
    qd = np.array(driver.command(0).qd)
    np.testing.assert_allclose(qd, fast / 1.2)
    assert driver.on_hw_state(hw_state(q, 1)).limited
    nan = np.zeros(7)
    nan[4] = float("nan")
    assert not driver.set_joint_velocity(JointVelocityCommand(stamp_ns=0, tick=0, qd=tuple(nan)))
    assert "qd[4]" in driver.pop_events()[-1].message


def test_joint_velocity_stops_at_a_position_limit(kin_right, driver):
    q = mid_q(kin_right)
    q[3] = kin_right.upper[3] - LIMIT_MARGIN_RAD / 3
    driver.on_hw_state(hw_state(q, 0))
    qd = np.zeros(7)
    qd[3], qd[0] = 0.5, 0.1
    driver.set_joint_velocity(JointVelocityCommand(stamp_ns=0, tick=0, qd=tuple(qd)))
    out = np.array(driver.command(0).qd)
    assert out[3] == 0.0 and out[0] == pytest.approx(0.1)
    assert driver.on_hw_state(hw_state(q, 1)).limited
    events = driver.pop_events()
    assert [e.kind for e in events] == ["limit"] and "right_j4" in events[0].message


def test_waypoint_outside_the_range_is_refused(kin_right, driver):
    q = mid_q(kin_right)
    driver.on_hw_state(hw_state(q, 0))
    bad = q.copy()
    bad[1] = kin_right.upper[1] + 0.1
    cmd = JointTrajectoryCommand(stamp_ns=0, tick=0, waypoints=(tuple(q), tuple(bad)))
    assert not driver.set_trajectory(cmd)
    (event,) = driver.pop_events()
    assert event.kind == "refused" and "waypoints[1][1]" in event.message and "right_j2" in event.message
    assert driver.mode == "idle"
    neg = JointTrajectoryCommand(stamp_ns=0, tick=0, waypoints=(tuple(q),), max_velocity=(-1.0,) * 7)
    assert not driver.set_trajectory(neg)
    assert "max_velocity[0]" in driver.pop_events()[0].message


def test_bad_hardware_state_is_rejected_with_a_clear_error(kin_right, driver):
    q = mid_q(kin_right)
    with pytest.raises(ValueError, match="side"):
        driver.on_hw_state(hw_state(q, side="left"))
    with pytest.raises(ValueError, match=r"ArmHwState.q: 6 values"):
        driver.on_hw_state(hw_state(q[:6]))
    nan_q = q.copy()
    nan_q[2] = float("nan")
    with pytest.raises(ValueError, match=r"ArmHwState.q\[2\]"):
        driver.on_hw_state(hw_state(nan_q))


# ------------------------------------------------------------------ trajectories


def run_ideal_plant(driver, q0, ticks):
    """The arm as a perfect velocity servo: q += qd * dt each tick.  Returns (q, qd) histories."""
    q = np.array(q0, dtype=float)
    qs, qds = [q.copy()], []
    for tick in range(ticks):
        driver.on_hw_state(hw_state(q, tick))
        qd = np.array(driver.command(tick).qd)
        qds.append(qd)
        q = q + qd * PERIOD_NS * 1e-9
        qs.append(q.copy())
        if driver.mode == "idle":
            break
    return np.array(qs), np.array(qds)


def test_trajectory_reaches_its_waypoints_within_limits(kin_right, driver):
    q0 = mid_q(kin_right)
    wp1 = q0 + np.array([0.3, -0.2, 0.4, 0.3, -0.5, 0.2, 0.6])
    wp2 = q0 + np.array([-0.1, 0.1, -0.2, 0.1, 0.3, -0.3, -0.2])
    vmax = 0.5 * kin_right.velocity_limit
    cmd = JointTrajectoryCommand(stamp_ns=0, tick=0, waypoints=(tuple(wp1), tuple(wp2)),
                                 max_velocity=tuple(vmax), source="test")
    assert driver.set_trajectory(cmd)
    qs, qds = run_ideal_plant(driver, q0, 5000)
    events = driver.pop_events()
    assert [e.kind for e in events] == ["trajectory_done"], events
    assert "reached" in events[0].message
    assert np.min(np.max(np.abs(qs - wp1), axis=1)) < WAYPOINT_TOL_RAD  # passes the first waypoint
    assert np.max(np.abs(qs[-1] - wp2)) < driver.config.settle_tol_rad
    assert np.all(np.abs(qds) <= vmax * VELOCITY_SLACK + 1e-6)
    acc = np.diff(qds, axis=0) / (PERIOD_NS * 1e-9)
    acc_limit = driver.config.accel_per_velocity * kin_right.velocity_limit
    assert np.all(np.abs(acc) <= acc_limit * 1.05 + 1e-6)
    assert driver.mode == "idle"


def run_world_trajectory(world, driver, goal, max_ticks=4000):
    """Drive the World's right arm to ``goal`` with a trajectory; returns the last ArmState and events."""
    st = driver.on_hw_state(world.arm_hw_state("right"))
    assert driver.set_trajectory(JointTrajectoryCommand(stamp_ns=st.stamp_ns, tick=st.tick,
                                                        waypoints=(tuple(goal),)))
    for _ in range(max_ticks):
        world.apply_arm(driver.command(world.tick))
        world.step_tick()
        st = driver.on_hw_state(world.arm_hw_state("right"))
        if driver.mode == "idle":
            break
    return st, driver.pop_events()


def hold(world, driver, ticks):
    """Step the World with the driver idle (zero velocity: the servos hold); returns the last ArmState."""
    for _ in range(ticks):
        world.apply_arm(driver.command(world.tick))
        world.step_tick()
        st = driver.on_hw_state(world.arm_hw_state("right"))
    return st


@pytest.fixture
def world(torso):
    world_mod = pytest.importorskip("services.sim.world")
    return world_mod.World(model=torso, control_period_ns=PERIOD_NS)


def test_trajectory_in_the_real_sim_world(torso, world, kin_right):
    """Closed loop with the sim's World (MuJoCo physics, position servos): the waypoint is reached."""
    driver = ArmDriver(kin_right)
    goal = reachable_pose(torso, kin_right)
    st, events = run_world_trajectory(world, driver, goal)
    assert [e.kind for e in events] == ["trajectory_done"] and "reached" in events[0].message, events
    assert np.max(np.abs(np.array(st.q) - goal)) < driver.config.settle_tol_rad
    assert np.max(np.abs(st.qd)) < driver.config.settle_velocity_rad_s
    st = hold(world, driver, REST_TICKS)  # once still, only the weight is left, compensated
    assert np.linalg.norm(st.wrench[:3]) < WEIGHT_TOL_N
    assert np.linalg.norm(st.wrench[3:]) < WEIGHT_TORQUE_TOL_NM


def test_twist_moves_the_hand_in_the_real_sim_world(torso, world, kin_right):
    driver = ArmDriver(kin_right)
    q = reachable_pose(torso, kin_right)
    run_world_trajectory(world, driver, q)  # away from the (maybe singular) home pose
    st = hold(world, driver, REST_TICKS)
    p0 = np.array(st.ee_pose[:3])
    velocity = 0.02 * best_direction(kin_right, q)
    ticks = 150
    for _ in range(ticks):  # 0.3 s
        driver.set_twist(twist_cmd(np.concatenate([velocity, np.zeros(3)]), tick=world.tick))
        world.apply_arm(driver.command(world.tick))
        world.step_tick()
        st = driver.on_hw_state(world.arm_hw_state("right"))
    moved = np.array(st.ee_pose[:3]) - p0
    angle = np.degrees(np.arccos(moved @ velocity / (np.linalg.norm(moved) * np.linalg.norm(velocity))))
    assert angle < CLOSED_LOOP_DIRECTION_TOL_DEG
    expected = np.linalg.norm(velocity) * ticks * PERIOD_NS * 1e-9
    assert np.linalg.norm(moved) == pytest.approx(expected, rel=0.05)


def test_commands_on_two_threads_apply_in_the_order_they_were_checked(kin_right, driver, monkeypatch):
    """Zenoh runs each key's subscriber on its own thread: a twist of tick 10 whose build is under way
    when the trajectory of tick 11 comes must not replace that trajectory once it is built."""
    q = mid_q(kin_right)
    driver.on_hw_state(hw_state(q, 10))
    target = q.copy()
    target[0] += 0.1
    traj = JointTrajectoryCommand(stamp_ns=11 * PERIOD_NS, tick=11, waypoints=(tuple(target),), source="exec")
    in_twist, go_on = threading.Event(), threading.Event()
    real_floats = driver_mod._floats

    def slow_floats(values, n, field):  # the twist's build stops half way, until told to go on
        if field == "TwistCommand.twist":
            in_twist.set()
            go_on.wait(5.0)
        return real_floats(values, n, field)

    monkeypatch.setattr(driver_mod, "_floats", slow_floats)
    twist = threading.Thread(target=driver.set_twist, args=(twist_cmd([0.0] * 6, tick=10, source="exec"),))
    twist.start()
    assert in_twist.wait(5.0)
    trajectory = threading.Thread(target=driver.set_trajectory, args=(traj,))
    trajectory.start()
    time.sleep(0.2)  # without the lock, the trajectory is taken meanwhile and the twist then replaces it
    go_on.set()
    twist.join(5.0)
    trajectory.join(5.0)
    assert driver.on_hw_state(hw_state(q, 11)).mode == "trajectory"


def test_a_late_command_does_not_override_a_newer_one(kin_right, driver):
    """A twist of tick 10 that arrives after the same source's trajectory of tick 11 (a held tick's late
    command, after the barrier gave up on it) is dropped and reported; the trajectory runs."""
    q = mid_q(kin_right)
    driver.on_hw_state(hw_state(q, 10))
    target = q.copy()
    target[0] += 0.1
    traj = JointTrajectoryCommand(stamp_ns=11 * PERIOD_NS, tick=11, waypoints=(tuple(target),), source="exec")
    assert driver.set_trajectory(traj)
    assert not driver.set_twist(twist_cmd([0.0] * 6, tick=10, source="exec"))
    assert driver.on_hw_state(hw_state(q, 11)).mode == "trajectory"
    events = driver.pop_events()
    assert [e.kind for e in events] == ["stale"]
    assert "tick 10" in events[0].message and "'exec'" in events[0].message
    # another source's command of that tick is its own newest: taken
    assert driver.set_twist(twist_cmd([0.0] * 6, tick=10, source="other"))
    # a restarted sim (its ticks from 0 again) forgets the old ticks: the source's new commands are taken
    driver.on_hw_state(hw_state(q, 0))
    assert driver.set_twist(twist_cmd([0.0] * 6, tick=1, source="exec"))
