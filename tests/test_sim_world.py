"""services/sim/world.py: device I/O, integration of velocity commands, watchdog, determinism, truth.

Fast unit tests on the small fixture cell (tests/fixtures/mini_cell.xml, one arm and a 2-finger hand that
follow the naming convention), and the same checks on the real torso from ``common.cell``.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from common.messages import ArmHwCommand, HandHwCommand
from services.sim.world import ARM_DOF, CommandError, World

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "mini_cell.xml"
GRAVITY = 9.81

REF_TOL_RAD = 1e-12  # the integrated reference is exact arithmetic
TRACK_TOL_RAD = 2e-3  # joint vs. reference after a short move (servo transient)
LIMIT_TOL_RAD = 1e-3  # a joint may overshoot its range by the servo's compliance only
FORCE_TOL_N = 0.05  # static wrist force vs. the load's weight
HAND_TOL_RAD = 0.02  # a free finger settles on its reference
EFFORT_TOL_NM = 1e-6  # actuator force never exceeds the effort limit


def fixture_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(FIXTURE))


@pytest.fixture
def world() -> World:
    return World(fixture_model())


def arm_cmd(world: World, qd, side: str = "right") -> ArmHwCommand:
    return ArmHwCommand(stamp_ns=world.stamp_ns, tick=world.tick, side=side, qd=tuple(float(v) for v in qd))


def drive(world: World, qd, ticks: int, side: str = "right") -> None:
    """Send the same joint velocity every tick, like a driver at the control rate."""
    for _ in range(ticks):
        world.apply_arm(arm_cmd(world, qd, side))
        world.step_tick()


def subtree_mass(model: mujoco.MjModel, body: str) -> float:
    return float(model.body_subtreemass[model.body(body).id])


# ------------------------------------------------------------------ devices and timing


def test_devices_found_by_the_naming_convention(world):
    assert world.arms == ("right",)
    assert world.hands == ("right",)
    assert world.cameras == ("head_rgbd",)
    hand = world.hand_io("right")
    assert hand.joint_names == ("right_hand_f1", "right_hand_f2")
    assert hand.act_names == ("right_hand_f1_act", "right_hand_f2_act")
    assert [(p.name, p.shape) for p in hand.pads] == [("f1", (3, 4)), ("f2", (3, 4))]
    m = world.model
    # row-major: taxel k of a pad is the sensor named tx_{k // cols}_{k % cols}
    for pad in hand.pads:
        for k, adr in enumerate(pad.sensor_adr):
            name = f"right_{pad.name}_tx_{k // pad.shape[1]}_{k % pad.shape[1]}"
            assert m.sensor_adr[m.sensor(name).id] == adr


def test_tick_runs_whole_physics_steps(world):
    assert world.physics_dt_ns == 1_000_000 and world.substeps == 2
    t0 = world.data.time
    for _ in range(5):
        world.step_tick()
    assert world.tick == 5
    assert world.stamp_ns == 5 * world.control_period_ns
    assert world.data.time == pytest.approx(t0 + 5 * 0.002, abs=1e-12)
    assert world.arm_hw_state("right").stamp_ns == world.stamp_ns


def test_period_must_be_whole_physics_steps():
    with pytest.raises(ValueError, match="whole multiple"):
        World(fixture_model(), control_period_ns=2_500_000)


def test_arm_starts_at_home_and_holds_still(world):
    home = world.arm_io("right").home_q
    np.testing.assert_allclose(world.arm_hw_state("right").q, home, atol=REF_TOL_RAD)
    for _ in range(250):  # half a second without any command
        world.step_tick()
    st = world.arm_hw_state("right")
    np.testing.assert_allclose(st.q, home, atol=TRACK_TOL_RAD)
    assert np.max(np.abs(st.qd)) < 1e-3


def test_wrist_ft_reads_the_hand_load_pressing_on_the_sensor(world):
    """Static, free hand: the load on the sensor is its weight, -m g along world z (message convention)."""
    for _ in range(50):
        world.step_tick()
    st = world.arm_hw_state("right")
    rot = world.data.site_xmat[world.model.site("right_ft_site").id].reshape(3, 3)
    weight = subtree_mass(world.model, "right_ft_body") * GRAVITY
    np.testing.assert_allclose(rot @ np.array(st.force), [0, 0, -weight], atol=FORCE_TOL_N)


# ------------------------------------------------------------------ arm commands


def test_joint_velocity_is_integrated_into_the_reference(world):
    qd = np.array([0.3, -0.2, 0.1, 0.25, -0.4, 0.5, 0.6])
    home = world.arm_io("right").home_q
    ticks = 100  # 0.2 s
    drive(world, qd, ticks)
    t = ticks * world.control_period_ns * 1e-9
    np.testing.assert_allclose(world.arm_reference("right"), home + qd * t, atol=REF_TOL_RAD)
    st = world.arm_hw_state("right")
    np.testing.assert_allclose(st.q, home + qd * t, atol=TRACK_TOL_RAD)
    np.testing.assert_allclose(st.qd, qd, atol=0.02)


def test_reference_is_clipped_to_the_joint_range(world):
    arm = world.arm_io("right")
    qd = np.zeros(ARM_DOF)
    qd[1] = arm.vel_limits[1]
    ticks = int((arm.q_max[1] - arm.home_q[1]) / qd[1] / 0.002) + 100
    drive(world, qd, ticks)
    assert world.arm_reference("right")[1] == arm.q_max[1]
    assert world.arm_hw_state("right").q[1] <= arm.q_max[1] + LIMIT_TOL_RAD


def test_velocity_beyond_the_limit_is_clipped(world):
    arm = world.arm_io("right")
    qd = 10 * arm.vel_limits
    assert world.apply_arm(arm_cmd(world, qd)) is True
    world.step_tick()
    moved = world.arm_reference("right") - arm.home_q
    np.testing.assert_allclose(moved, arm.vel_limits * 0.002, atol=REF_TOL_RAD)
    assert world.apply_arm(arm_cmd(world, 0.5 * arm.vel_limits)) is False


def test_watchdog_stops_an_arm_without_commands(world):
    qd = np.full(ARM_DOF, 0.2)
    home = world.arm_io("right").home_q
    world.apply_arm(arm_cmd(world, qd))  # one command, then silence
    for _ in range(50):  # 100 ms
        world.step_tick()
    assert world.watchdog_tripped["right"]
    moved = world.arm_reference("right") - home
    # it moved for the 50 ms of grace (plus the step that found it stale), no further
    assert np.all(moved > qd * 0.049) and np.all(moved <= qd * 0.0511)
    ref = world.arm_reference("right")
    world.step_tick()
    np.testing.assert_array_equal(world.arm_reference("right"), ref)
    world.apply_arm(arm_cmd(world, qd))  # a new command re-arms it
    assert not world.watchdog_tripped["right"]


@pytest.mark.parametrize("cmd, match", [
    (ArmHwCommand(0, 0, "left", (0.0,) * 7), "no arm 'left'"),
    (ArmHwCommand(0, 0, "right", (0.0,) * 6), "6 values, expected 7"),
    (ArmHwCommand(0, 0, "right", (0.0,) * 6 + (float("nan"),)), "non-finite"),
])
def test_bad_arm_commands_are_refused_and_change_nothing(world, cmd, match):
    drive(world, np.full(ARM_DOF, 0.1), 3)
    ref = world.arm_reference("right")
    with pytest.raises(CommandError, match=match):
        world.apply_arm(cmd)
    world.step_tick()
    np.testing.assert_allclose(world.arm_reference("right"), ref + 0.1 * 0.002, atol=REF_TOL_RAD)


# ------------------------------------------------------------------ hand commands


def hand_cmd(q_ref, effort=()) -> HandHwCommand:
    return HandHwCommand(stamp_ns=0, tick=0, side="right", q_ref=tuple(q_ref), effort_limit=tuple(effort))


def test_hand_goes_to_its_position_reference(world):
    world.apply_hand(hand_cmd([0.3, 0.2]))  # apart: the fingertips do not meet
    for _ in range(250):
        world.step_tick()
    st = world.hand_hw_state("right")
    np.testing.assert_allclose(st.q, [0.3, 0.2], atol=HAND_TOL_RAD)
    assert len(st.effort) == len(st.q) == len(st.qd) == 2


def test_hand_effort_limit_caps_the_actuator_force_and_zero_restores_it(world):
    m = world.model
    aid = m.actuator("right_hand_f1_act").id
    default = m.actuator_forcerange[aid].copy()
    world.apply_hand(hand_cmd([1.2, 1.2], [0.05, 0.05]))
    peak = 0.0
    for _ in range(20):
        world.step_tick()
        peak = max(peak, np.max(np.abs(world.hand_hw_state("right").effort)))
    assert peak <= 0.05 + EFFORT_TOL_NM
    assert peak > 0.04  # the step asked for more: the limit, not the reference, decided
    world.apply_hand(hand_cmd([1.2, 1.2], [0.0, 0.0]))
    np.testing.assert_array_equal(m.actuator_forcerange[aid], default)


def test_hand_reference_is_clipped_to_the_control_range(world):
    world.apply_hand(hand_cmd([5.0, -5.0]))
    hand = world.hand_io("right")
    np.testing.assert_allclose(world.data.ctrl[hand.act_ids], [1.2, 0.0])


@pytest.mark.parametrize("cmd, match", [
    (hand_cmd([0.1]), "1 values, expected 2"),
    (hand_cmd([0.1, 0.1], [1.0]), "effort_limit has 1 values"),
    (hand_cmd([0.1, float("inf")]), "non-finite"),
    (hand_cmd([0.1, 0.1], [1.0, -1.0]), ">= 0"),
    (HandHwCommand(0, 0, "left", (0.1, 0.1), ()), "no hand 'left'"),
])
def test_bad_hand_commands_are_refused(world, cmd, match):
    before = world.data.ctrl.copy()
    with pytest.raises(CommandError, match=match):
        world.apply_hand(cmd)
    np.testing.assert_array_equal(world.data.ctrl, before)


def grasp_fixture() -> mujoco.MjModel:
    """The fixture with a fixed block between the fingertips (at the home pose), level with the taxels."""
    probe = World(fixture_model())
    d = probe.data
    palm = probe.model.site("right_hand_frame").id
    centre = d.site_xpos[palm] + d.site_xmat[palm].reshape(3, 3) @ np.array([0.0, 0.0, 0.06])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, d.site_xmat[palm])
    spec = mujoco.MjSpec.from_file(str(FIXTURE))
    block = spec.worldbody.add_body(name="block", pos=centre, quat=quat)
    block.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.02, 0.012, 0.012])
    return spec.compile()


def test_taxels_feel_a_grasped_block():
    world = World(grasp_fixture())
    st = world.hand_hw_state("right")
    assert all(sum(t) == 0 for t in st.taxels)
    world.apply_hand(hand_cmd([1.2, 1.2], [0.3, 0.3]))
    for _ in range(150):
        world.step_tick()
    st = world.hand_hw_state("right")
    pressed = [sum(t) for t in st.taxels]
    assert all(p > 0.1 for p in pressed), pressed
    assert all(min(t) >= 0 for t in st.taxels)


# ------------------------------------------------------------------ determinism, reset, truth


def run_script(world: World) -> np.ndarray:
    """A fixed command script; returns the whole trajectory of (qpos, qvel, sensordata)."""
    rows = []
    for k in range(60):
        world.apply_arm(arm_cmd(world, 0.3 * np.sin(0.1 * k + np.arange(ARM_DOF))))
        if k % 20 == 0:
            world.apply_hand(hand_cmd([0.02 * k, 0.01 * k], [0.5, 0.0]))
        world.step_tick()
        rows.append(np.concatenate([world.data.qpos, world.data.qvel, world.data.sensordata]))
    return np.array(rows)


def test_same_commands_from_the_same_reset_are_bit_identical():
    a, b = World(fixture_model()), World(fixture_model())
    first = run_script(a)
    np.testing.assert_array_equal(first, run_script(b))
    a.reset()
    np.testing.assert_array_equal(first, run_script(a))


def test_reset_restores_home_and_model_defaults_and_keeps_the_clock(world):
    m = world.model
    default = m.actuator_forcerange.copy()
    run_script(world)
    stamp = world.stamp_ns
    world.reset(seed=4)
    assert world.seed == 4
    assert world.stamp_ns == stamp  # the cell's clock never goes back
    np.testing.assert_array_equal(m.actuator_forcerange, default)
    np.testing.assert_allclose(world.arm_hw_state("right").q, world.arm_io("right").home_q, atol=REF_TOL_RAD)
    assert not any(world.watchdog_tripped.values())


def test_truth_gives_the_free_objects(world):
    for _ in range(10):
        world.step_tick()
    truth = world.truth()
    assert [o.name for o in truth.objects] == ["obj_cube"]
    body = world.model.body("obj_cube").id
    np.testing.assert_array_equal(truth.objects[0].pose[:3], world.data.xpos[body])
    np.testing.assert_array_equal(truth.objects[0].pose[3:], world.data.xquat[body])
    assert truth.caps == () and truth.stamp_ns == world.stamp_ns


# ------------------------------------------------------------------ the real torso


@pytest.fixture(scope="module")
def torso() -> World:
    pytest.importorskip("common.cell")
    return World(cell="torso", scenario="empty")


def test_torso_has_both_arms_at_home(torso):
    from common.cell import arm_device

    assert torso.arms == ("right", "left")
    for side in torso.arms:
        dev = arm_device(torso.model, side)
        np.testing.assert_allclose(torso.arm_hw_state(side).q, dev.home_q, atol=REF_TOL_RAD)
        np.testing.assert_array_equal(torso.arm_io(side).vel_limits, dev.vel_limits)


def test_torso_velocity_command_and_static_wrist_load():
    pytest.importorskip("common.cell")
    from common.cell import arm_device

    world = World(cell="torso", scenario="empty")
    qd = np.array([0.1, -0.1, 0.1, 0.1, -0.1, 0.1, 0.2])
    drive(world, np.zeros(ARM_DOF), 50, "left")  # settle
    for _ in range(100):
        world.apply_arm(arm_cmd(world, qd, "right"))
        world.apply_arm(arm_cmd(world, np.zeros(ARM_DOF), "left"))
        world.step_tick()
    right = arm_device(world.model, "right")
    np.testing.assert_allclose(world.arm_hw_state("right").q, right.home_q + qd * 0.2, atol=TRACK_TOL_RAD)
    left = arm_device(world.model, "left")
    st = world.arm_hw_state("left")
    rot = world.data.site_xmat[left.ft_site].reshape(3, 3)
    np.testing.assert_allclose(rot @ np.array(st.force), [0, 0, -left.load_mass * GRAVITY], atol=FORCE_TOL_N)


def test_torso_watchdog_stops_one_arm_and_leaves_the_other_moving():
    """The arms' references are one vector stepped at once: one arm's watchdog zeroes its part only."""
    world = World(cell="torso", scenario="empty")
    qd = np.full(ARM_DOF, 0.1)
    world.apply_arm(arm_cmd(world, qd, "left"))  # one command, then silence
    homes = {s: world.arm_reference(s) for s in ("right", "left")}
    ticks = 60  # 120 ms: past the 50 ms watchdog
    drive(world, qd, ticks, "right")
    assert world.watchdog_tripped["left"] and not world.watchdog_tripped["right"]
    t = ticks * world.control_period_ns * 1e-9
    np.testing.assert_allclose(world.arm_reference("right"), homes["right"] + qd * t, atol=REF_TOL_RAD)
    moved_left = world.arm_reference("left") - homes["left"]
    assert np.all(moved_left > qd * 0.049) and np.all(moved_left <= qd * 0.0511)
    world.reset()  # home again, velocities zero
    world.step_tick()
    np.testing.assert_array_equal(world.arm_reference("right"), homes["right"])


def test_scenario_objects_are_drawn_from_the_seed():
    pytest.importorskip("common.scenario")
    a = World(cell="torso", scenario="clear_table", seed=1)
    b = World(cell="torso", scenario="clear_table", seed=1)
    c = World(cell="torso", scenario="clear_table", seed=2)
    names = [o.name for o in a.truth().objects]
    assert len(names) >= 2 and all(n.startswith("obj_") for n in names)
    assert a.truth().objects == b.truth().objects
    assert [o.pose for o in a.truth().objects] != [o.pose for o in c.truth().objects]
    assert a.caps is None and a.truth().caps == ()


def test_unknown_scenario_names_the_valid_ones_and_keeps_the_world():
    pytest.importorskip("common.scenario")
    world = World(cell="torso", scenario="grasp_cylinder")
    model = world.model
    with pytest.raises(ValueError, match="unknown scenario 'nope'.*grasp_cylinder"):
        world.reset("nope")
    assert world.model is model and world.scenario == "grasp_cylinder"
    world.reset("empty", 5)
    assert world.truth().objects == () and world.scenario == "empty" and world.seed == 5


def test_a_cap_unscrewed_past_its_turns_comes_free():
    pytest.importorskip("common.caps")
    world = World(cell="torso", scenario="bottle_1")
    assert [c.name for c in world.truth().caps] == ["cap_bottle_1"]
    assert {"obj_bottle_1", "cap_bottle_1"} <= {o.name for o in world.truth().objects}
    cap = world.caps.caps[0]
    for _ in range(10):
        world.step_tick()
    assert world.pop_freed_caps() == [] and not world.truth().caps[0].free
    # turn the cap the way a hand would, past the turns of its thread
    world.data.qpos[cap.hinge_qpos] = cap.free_angle_rad + 0.01
    world.step_tick()
    assert world.pop_freed_caps() == ["cap_bottle_1"] and world.pop_freed_caps() == []
    assert world.truth().caps[0].free
    world.reset()
    assert not world.truth().caps[0].free  # screwed back on


def test_torso_hands_take_position_references(torso):
    m = torso.model
    torso.reset()
    assert torso.hands == ("right", "left")
    targets, starts = {}, {}
    for side in torso.hands:
        hand = torso.hand_io(side)
        assert [p.name for p in hand.pads] == ["f1", "f2", "f3"]
        assert all(p.shape[0] * p.shape[1] >= 12 for p in hand.pads)
        lo, hi = m.actuator_ctrlrange[hand.act_ids].T
        starts[side] = torso.data.ctrl[hand.act_ids].copy()
        targets[side] = np.minimum(starts[side] + 0.2 * (hi - lo), hi)
        torso.apply_hand(HandHwCommand(0, 0, side, tuple(targets[side]), ()))
    for _ in range(250):
        torso.step_tick()
    for side in torso.hands:
        hand = torso.hand_io(side)
        q = dict(zip(hand.joint_names, torso.hand_hw_state(side).q, strict=True))
        driven = np.array([q[m.joint(m.actuator_trnid[a, 0]).name] for a in hand.act_ids])
        # every actuated joint went most of the way (the servo's stiffness decides the rest)
        way = (driven - starts[side]) / (targets[side] - starts[side])
        assert np.all(way > 0.5), (side, driven, targets[side])
    torso.reset()
