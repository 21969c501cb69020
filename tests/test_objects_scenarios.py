"""Objects, bottles with screw caps, the box and the scenarios, in the real cell (``build_cell``).

Every physics test runs the compiled torso cell with the scenario's objects, the arms held at
their home configuration as the simulator holds them, and ``CapMechanism.step`` called after each
physics step as the simulator calls it.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from common.caps import CapMechanism, cap_instances
from common.cell import SIDES, arm_device, build_cell
from common.scenario import (
    BOX_BODY,
    DROP_GAP_M,
    OBJECTS_DIR,
    Placement,
    Scenario,
    add_objects,
    cell_table,
    draw_scenario,
    geom_hull,
    list_scenarios,
    load_scenario,
    object_bodies,
    object_info,
    object_kinds,
    read_scenario_file,
    validate_scenario_doc,
)

GRASP_OBJECTS = ("cylinder", "ball", "tape", "wood_block", "spray_can", "stapler", "speaker", "weight",
                 "mug", "juice_brick")
BOX_OBJECTS = ("soup_can", "sponge", "toy_hammer", "rubber_duck", "tennis_ball")
BOTTLES = tuple(f"bottle_{i}" for i in range(1, 9))

# --- tolerances and test quantities, with units
SETTLE_S = 1.5  # s of simulation before "at rest" is judged
REST_SPEED_MPS = 1e-3  # m/s, fastest point of an object at rest
ON_TABLE_TOL_M = 2e-3  # m, object origin (its bottom) above/below the table top
UPRIGHT_TOL_RAD = math.radians(3.0)  # tilt of an object resting on the table
DRIFT_TOL_M = 5e-3  # m, horizontal drift of an object resting on the table
POSE_TOL_M = 1e-9  # m, geometric checks of drawn poses
GRASPABLE_WIDTH_M = 0.12  # m, the narrow side of a grasp object fits a Barrett-size hand
CAP_SEATED_TOL_M = 5e-4  # m, rise of a screwed cap at rest
STUCK_ANGLE_TOL_RAD = 0.01  # rad, turn of a cap under a torque below its friction
THREAD_TOL_M = 2e-4  # m, rise vs pitch * angle / 2 pi while the cap is screwed
PULL_FORCE_N = 7.0  # N, the unscrew primitive's PULL_FORCE_LIMIT
PULL_RISE_TOL_M = 1e-3  # m, how far a screwed cap may give under PULL_FORCE_N
HOLD_S = 0.5  # s, duration of the below-friction and pull tests
DRIVE_TORQUE_FACTOR = 1.5  # driving torque / thread friction
DRIVE_TIMEOUT_S = 10.0  # s
LIFT_EXTRA_N = 0.05  # N above the cap's weight
LIFT_S = 0.2  # s
LIFT_MIN_M = 0.02  # m, a free cap rises at least this far under the lift force
FREE_REST_S = 0.3  # s, a freed cap left alone this long stays on the neck
ON_NECK_TOL_M = 1e-3  # m, a freed cap at rest: axial rise within pitch*turns +- this, lateral offset


# ------------------------------------------------------------------ helpers


def _hold_robot(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """Arms at home with their position references there; every other joint actuator holds its joint."""
    for a in range(model.nu):
        if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT:
            data.ctrl[a] = data.qpos[model.jnt_qposadr[model.actuator_trnid[a, 0]]]
    for side in SIDES:
        arm = arm_device(model, side)
        data.qpos[list(arm.qpos_adr)] = arm.home_q
        data.ctrl[list(arm.actuator_ids)] = arm.home_q
    mujoco.mj_forward(model, data)


def _cell(scenario: Scenario) -> tuple[mujoco.MjModel, mujoco.MjData, CapMechanism]:
    model = build_cell("torso", scenario)
    data = mujoco.MjData(model)
    _hold_robot(model, data)
    return model, data, CapMechanism(model)


def _step(model, data, caps: CapMechanism, seconds: float, wrench=None) -> None:
    """Step ``seconds``; ``wrench(data)`` is called before each step to set ``xfrc_applied``."""
    for _ in range(int(round(seconds / model.opt.timestep))):
        if wrench is not None:
            wrench(data)
        mujoco.mj_step(model, data)
        caps.step(model, data)


def _body(model, name: str) -> int:
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)


def _point_speed(model, data, body: int, reach_m: float) -> float:
    """Upper bound of the speed of any point within ``reach_m`` of the body's centre of mass, m/s."""
    vel = np.zeros(6)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, body, vel, 0)
    return float(np.linalg.norm(vel[3:]) + np.linalg.norm(vel[:3]) * reach_m)


def _tilt(data, body: int) -> float:
    return math.acos(min(1.0, float(data.xmat[body].reshape(3, 3)[2, 2])))


def _in_rect(x: float, y: float, rect, margin: float) -> bool:
    x0, x1, y0, y1 = rect
    return x0 + margin - POSE_TOL_M <= x <= x1 - margin + POSE_TOL_M and \
        y0 + margin - POSE_TOL_M <= y <= y1 - margin + POSE_TOL_M


def _box_local(scenario: Scenario, x: float, y: float) -> tuple[float, float]:
    bx, by = scenario.box.pose[:2]
    yaw = 2.0 * math.atan2(scenario.box.pose[6], scenario.box.pose[3])
    c, s = math.cos(yaw), math.sin(yaw)
    return c * (x - bx) + s * (y - by), -s * (x - bx) + c * (y - by)


def _rect_dist(x, y, centre, half) -> float:
    return math.hypot(max(abs(x - centre[0]) - half[0], 0.0), max(abs(y - centre[1]) - half[1], 0.0))


# ------------------------------------------------------------------ objects


def test_the_object_sets_are_complete():
    kinds = set(object_kinds())
    assert set(GRASP_OBJECTS) <= kinds and set(BOX_OBJECTS) <= kinds and set(BOTTLES) <= kinds


@pytest.mark.parametrize("kind", object_kinds())
def test_object_loads_with_mass_inertia_and_its_origin_at_its_bottom(kind):
    model = mujoco.MjSpec.from_file(str(OBJECTS_DIR / f"{kind}.xml")).compile()
    free = [b for b in range(1, model.nbody) if model.body_jntnum[b] == 1
            and model.jnt_type[model.body_jntadr[b]] == mujoco.mjtJoint.mjJNT_FREE]
    assert free, f"{kind} has no free body"
    for b in range(1, model.nbody):
        assert model.body_mass[b] > 0, f"{kind}: body {model.body(b).name} has no mass"
        assert np.all(model.body_inertia[b] > 0), f"{kind}: body {model.body(b).name} has no inertia"
    info = object_info(kind)
    assert abs(info.bottom) < POSE_TOL_M + 1e-6, f"{kind}: lowest point {info.bottom} m, not at its origin"
    assert info.mass > 0 and info.height > 0 and info.radius > 0


@pytest.mark.parametrize("kind", GRASP_OBJECTS + BOX_OBJECTS)
def test_grasp_and_box_objects_fit_a_barrett_size_hand(kind):
    model = mujoco.MjSpec.from_file(str(OBJECTS_DIR / f"{kind}.xml")).compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    # the narrowest horizontal width over yaws, from the geoms' hulls
    pts = np.vstack([geom_hull(model, data, g)[0] for g in range(model.ngeom)])
    grow = max(geom_hull(model, data, g)[1] for g in range(model.ngeom))
    widths = []
    for yaw in np.linspace(0, math.pi, 36, endpoint=False):
        proj = pts[:, 0] * math.cos(yaw) + pts[:, 1] * math.sin(yaw)
        widths.append(proj.max() - proj.min() + 2 * grow)
    assert min(widths) <= GRASPABLE_WIDTH_M, f"{kind}: narrowest width {min(widths):.3f} m"


def test_bottles_span_the_cap_sizes_pitches_and_turns_of_the_test_bench():
    scenario = Scenario("bottles", 0, tuple(Placement(b, b, (0.4 * i, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
                                            for i, b in enumerate(BOTTLES)))
    spec = mujoco.MjSpec()
    add_objects(spec, scenario)
    model = spec.compile()
    caps = CapMechanism(model)
    assert sorted(c.instance for c in caps.caps) == sorted(BOTTLES)
    diameters = []
    for c in caps.caps:
        first = model.body_geomadr[c.cap_body]
        geoms = range(first, first + model.body_geomnum[c.cap_body])
        cylinders = [g for g in geoms if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER]
        diameter = 2 * max(model.geom_size[g, 0] for g in cylinders)
        diameters.append(diameter)
        assert 0.025 - 1e-9 <= diameter <= 0.060 + 1e-9, f"{c.name}: cap diameter {diameter} m"
        assert 0.002 - 1e-9 <= c.pitch_m <= 0.005 + 1e-9, f"{c.name}: pitch {c.pitch_m} m"
        assert 1.0 <= c.turns <= 3.0, f"{c.name}: {c.turns} turns"
        assert c.friction_nm > 0
    assert len({round(d, 4) for d in diameters}) == len(BOTTLES)
    assert len({(round(c.pitch_m, 4), c.turns) for c in caps.caps}) == len(BOTTLES)


# ------------------------------------------------------------------ scenarios: files and drawing


def test_every_scenario_the_brief_names_exists():
    names = set(list_scenarios())
    expected = {"empty", "empty_box", "pick_place", "clear_table"} | {f"grasp_{k}" for k in GRASP_OBJECTS} \
        | set(BOTTLES)
    assert expected <= names, expected - names
    for name in names:
        assert read_scenario_file(name)["description"]


@pytest.mark.parametrize("name", ["grasp_speaker", "bottle_3", "empty_box", "pick_place", "clear_table"])
def test_same_seed_same_scenario_other_seed_different(name):
    a, b, c = load_scenario(name, 7), load_scenario(name, 7), load_scenario(name, 8)
    assert a == b
    assert [p.pose for p in a.placements] != [p.pose for p in c.placements]
    qa = build_cell("torso", a).qpos0
    assert np.array_equal(qa, build_cell("torso", b).qpos0)


def test_empty_has_nothing():
    scenario = load_scenario("empty", 0)
    assert scenario.placements == () and scenario.box is None
    assert object_bodies(build_cell("torso", scenario)) == []


@pytest.mark.parametrize("name", list_scenarios())
def test_drawn_poses_respect_their_constraints(name):
    table = cell_table()
    for seed in range(5):
        scenario = load_scenario(name, seed)
        c = scenario.clearance
        on_table = []
        for inst, kind, pose in scenario.placements:
            info = object_info(kind)
            x, y, z = pose[:3]
            assert abs(math.sqrt(sum(q * q for q in pose[3:])) - 1.0) < 1e-9
            region = scenario.region(inst)
            if region == "box":  # dropped in and settled: inside, possibly tilted or stacked
                lx, ly = _box_local(scenario, x, y)
                ix, iy, iz = scenario.box.inner_size
                floor = scenario.box.pose[2] + scenario.box.wall
                assert _in_rect(lx, ly, (-ix / 2, ix / 2, -iy / 2, iy / 2), 0.0), f"{inst} outside the box"
                assert floor - ON_TABLE_TOL_M <= z <= floor + iz, f"{inst} not in the box"
            else:
                assert pose[4] == 0.0 and pose[5] == 0.0, f"{inst}: not upright"
                assert _in_rect(x, y, table.region(region), info.radius), f"{inst} outside {region}"
                assert abs(z - (table.z + DROP_GAP_M)) < POSE_TOL_M
                on_table.append((inst, x, y, info.radius))
        for i, (a, xa, ya, ra) in enumerate(on_table):
            for b, xb, yb, rb in on_table[i + 1:]:
                assert math.hypot(xa - xb, ya - yb) >= ra + rb + c - POSE_TOL_M, f"{a} overlaps {b}"
        fixtures = []
        if scenario.box is not None:
            w = scenario.box.wall
            half = (scenario.box.inner_size[0] / 2 + w, scenario.box.inner_size[1] / 2 + w)
            assert scenario.box.pose[3] == 1.0  # the files' boxes are axis-aligned
            assert _in_rect(scenario.box.pose[0], scenario.box.pose[1], table.reach, 0.0)
            for sx in (-1, 1):
                for sy in (-1, 1):
                    assert _in_rect(scenario.box.pose[0] + sx * half[0], scenario.box.pose[1] + sy * half[1],
                                    table.reach, 0.0)
            fixtures.append((scenario.box.pose[:2], half))
        if scenario.target_area is not None:
            ta = scenario.target_area
            half = (ta.size[0] / 2, ta.size[1] / 2)
            assert _in_rect(ta.center[0] - half[0], ta.center[1] - half[1], table.reach, 0.0)
            assert _in_rect(ta.center[0] + half[0], ta.center[1] + half[1], table.reach, 0.0)
            fixtures.append((ta.center[:2], half))
        for inst, x, y, r in on_table:
            for centre, half in fixtures:
                assert _rect_dist(x, y, centre, half) >= r + c - POSE_TOL_M, f"{inst} on a fixture"


# ------------------------------------------------------------------ scenarios: physics


SETTLE_CASES = [(n, 0) for n in list_scenarios()] + [("empty_box", s) for s in (1, 2, 3)] + \
    [("clear_table", 1)]


@pytest.mark.parametrize(("name", "seed"), SETTLE_CASES)
def test_objects_come_to_rest_where_they_were_put(name, seed):
    scenario = load_scenario(name, seed)
    model, data, caps = _cell(scenario)
    assert sorted(object_bodies(model)) == sorted(
        [f"obj_{p.instance}" for p in scenario.placements] + [f"cap_{b}" for b in cap_instances(model)])
    _step(model, data, caps, SETTLE_S)
    table = cell_table()
    for inst, kind, pose in scenario.placements:
        info = object_info(kind)
        body = _body(model, f"obj_{inst}")
        speed = _point_speed(model, data, body, math.hypot(info.radius, info.height))
        assert speed < REST_SPEED_MPS, f"{inst} still moving at {speed * 1e3:.2f} mm/s"
        x, y, z = data.xpos[body]
        if scenario.region(inst) == "box":
            lx, ly = _box_local(scenario, x, y)
            ix, iy, iz = scenario.box.inner_size
            floor = scenario.box.pose[2] + scenario.box.wall
            assert _in_rect(lx, ly, (-ix / 2, ix / 2, -iy / 2, iy / 2), 0.0), f"{inst} left the box"
            assert floor - ON_TABLE_TOL_M <= data.xipos[body][2] <= floor + iz, f"{inst} not in the box"
        else:
            assert abs(z - table.z) < ON_TABLE_TOL_M, f"{inst} at z {z:.4f}, table at {table.z}"
            assert _tilt(data, body) < UPRIGHT_TOL_RAD, f"{inst} tipped"
            assert math.hypot(x - pose[0], y - pose[1]) < DRIFT_TOL_M, f"{inst} slid"
    for truth in caps.truth(data):
        assert not truth.free and abs(truth.rise_m) < CAP_SEATED_TOL_M, truth
        cap = _body(model, truth.name)
        assert _point_speed(model, data, cap, 0.05) < REST_SPEED_MPS


def test_box_is_fixed_with_walls_and_floor():
    scenario = load_scenario("empty_box", 0)
    model, data, caps = _cell(scenario)
    box = _body(model, BOX_BODY)
    assert box > 0 and model.body_weldid[box] == 0  # fixed to the world
    assert model.body_geomnum[box] == 5
    _step(model, data, caps, 0.1)
    assert np.allclose(data.xpos[box], scenario.box.pose[:3])


def test_what_lies_on_the_box_floor_slides_on_the_floors_friction_not_its_own():
    """A sponge (1.0) and a tennis ball (0.9) on the box floor (0.6): their contacts with it take the floor's
    friction, not the larger of the two (MuJoCo's rule without a priority), so that a fingertip pad (1.0)
    pressing on a sponge's top can slide it; the ball keeps a rolling friction and stays put."""
    scenario = load_scenario("empty_box", 0)
    model, data, caps = _cell(scenario)
    _step(model, data, caps, SETTLE_S)
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{BOX_BODY}_floor")
    seen = {}
    for c in data.contact[:data.ncon]:
        if floor in (c.geom1, c.geom2):
            other = c.geom2 if c.geom1 == floor else c.geom1
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[other])
            seen[name] = (c.friction.copy(), c.dim, model.geom_friction[other][0])
    for kind in ("sponge", "tennis_ball"):
        friction, dim, own = next(v for k, v in seen.items() if kind in k)
        assert own > model.geom_friction[floor][0], (kind, own)  # the test's point: its own is larger
        assert friction[0] == pytest.approx(model.geom_friction[floor][0]), (kind, friction)
        assert dim == 6 and friction[3] > 0.0, (kind, dim, friction)  # rolling friction: a ball stops
    ball = _body(model, next(k for k in seen if "tennis_ball" in k))
    assert _point_speed(model, data, ball, 0.0335) < REST_SPEED_MPS


HELD_PUSH_N = 5.0  # sideways push on a bottle, N (a hand's nudge)
HELD_TOL_M = 0.002  # a held bottle gives no more than this to the push (the weld is compliant)
FREE_MIN_M = 0.01  # a free one is pushed at least this far


@pytest.mark.parametrize("name, held", [("held_bottle_2", True), ("bottle_2", False)])
def test_a_held_object_stays_where_it_stands_a_free_one_is_pushed(name, held):
    scenario = load_scenario(name, 0)
    assert scenario.held == (("bottle_2",) if held else ())
    model, data, caps = _cell(scenario)
    _step(model, data, caps, 0.2)
    body = _body(model, "obj_bottle_2")
    before = data.xpos[body].copy()

    def push(d):
        d.xfrc_applied[body] = (HELD_PUSH_N, 0.0, 0.0, 0.0, 0.0, 0.0)

    _step(model, data, caps, 0.5, push)
    moved = float(np.linalg.norm(data.xpos[body] - before))
    assert (moved < HELD_TOL_M) if held else (moved > FREE_MIN_M), f"{name}: moved {moved:.4f} m"


HELD_BACK_TOL_M = 5e-4  # a held bottle is back this near where it stood, a second after a push ends
PUSHES_N = (20.0, 40.0, 20.0)  # an unscrew's dragging twists (its fingers pinch at 5 N each, the arm pulls)


def test_a_held_object_comes_back_after_each_push():
    """The fixture is elastic: pushes do not add up (the default weld against the table's friction left 1.3
    and then 3.4 mm more, and over the bus an unscrew's twists dragged bottles 10-31 mm, Dec. 24)."""
    scenario = load_scenario("held_bottle_6", 12345)
    model, data, caps = _cell(scenario)
    _step(model, data, caps, 1.0)
    body = _body(model, "obj_bottle_6")
    home = data.xpos[body].copy()
    for force in PUSHES_N:
        def push(d, f=force):
            d.xfrc_applied[body] = (f, 0.0, 0.0, 0.0, 0.0, 0.0)

        _step(model, data, caps, 1.0, push)
        data.xfrc_applied[body] = 0.0
        _step(model, data, caps, 1.0)
        back = float(np.linalg.norm(data.xpos[body] - home))
        assert back < HELD_BACK_TOL_M, f"{back * 1e3:.2f} mm off after a {force} N push"


def test_held_names_an_object_of_the_scenario():
    scenario = load_scenario("bottle_2", 0)
    bad = Scenario(name="x", seed=0, placements=scenario.placements, held=("no_such",))
    spec = mujoco.MjSpec()
    with pytest.raises(ValueError, match="held object 'no_such' is not one of the scenario's objects"):
        add_objects(spec, bad)


# ------------------------------------------------------------------ screw caps


def _bottle_cell(bottle: str):
    model, data, caps = _cell(load_scenario(bottle, 0))
    _step(model, data, caps, 0.1)
    return model, data, caps, caps.cap(bottle)


def _twist(cap, torque_nm: float, force_n: float = 0.0):
    """Equal and opposite wrenches on cap and bottle about/along the bottle axis (world z here):
    what the unscrewing hand and the holding hand apply."""
    def apply(data):
        data.xfrc_applied[cap.cap_body] = (0.0, 0.0, force_n, 0.0, 0.0, torque_nm)
        data.xfrc_applied[cap.bottle_body] = (0.0, 0.0, -force_n, 0.0, 0.0, -torque_nm)
    return apply


@pytest.mark.parametrize("bottle", BOTTLES)
def test_cap_does_not_turn_below_its_friction_nor_give_to_a_pull(bottle):
    model, data, caps, cap = _bottle_cell(bottle)
    angle0 = data.qpos[cap.hinge_qpos]
    _step(model, data, caps, HOLD_S, _twist(cap, 0.5 * cap.friction_nm))
    truth = caps.truth(data)[0]
    assert abs(truth.angle_rad - angle0) < STUCK_ANGLE_TOL_RAD and not truth.free
    _step(model, data, caps, HOLD_S, _twist(cap, 0.0, PULL_FORCE_N))
    truth = caps.truth(data)[0]
    assert truth.rise_m < PULL_RISE_TOL_M and not truth.free, truth


@pytest.mark.parametrize("bottle", BOTTLES)
def test_cap_unscrews_rising_with_its_thread_and_comes_free(bottle):
    model, data, caps, cap = _bottle_cell(bottle)
    drive = _twist(cap, DRIVE_TORQUE_FACTOR * cap.friction_nm)
    freed = ()
    for _ in range(int(DRIVE_TIMEOUT_S / model.opt.timestep)):
        drive(data)
        mujoco.mj_step(model, data)
        truth = caps.truth(data)[0]
        assert abs(truth.rise_m - cap.pitch_m * truth.angle_rad / (2 * math.pi)) < THREAD_TOL_M, truth
        freed = caps.step(model, data)
        if freed:
            break
        assert not truth.free and truth.angle_rad < cap.free_angle_rad
    assert freed == (cap.name,)
    truth = caps.truth(data)[0]
    assert truth.free and truth.angle_rad >= cap.free_angle_rad
    assert abs(truth.rise_m - cap.pitch_m * cap.turns) < THREAD_TOL_M
    assert caps.step(model, data) == ()  # reported once

    # left alone, the free cap rests on the neck ...
    data.xfrc_applied[:] = 0.0
    _step(model, data, caps, FREE_REST_S)
    truth = caps.truth(data)[0]
    assert abs(truth.rise_m - cap.pitch_m * cap.turns) < ON_NECK_TOL_M, truth
    rel = data.xmat[cap.bottle_body].reshape(3, 3).T @ (data.xpos[cap.cap_body] - data.xpos[cap.bottle_body])
    assert math.hypot(rel[0], rel[1]) < ON_NECK_TOL_M
    # ... and a force just above its weight lifts it away
    weight = model.body_mass[cap.cap_body] * float(np.linalg.norm(model.opt.gravity))
    rise_free = truth.rise_m
    _step(model, data, caps, LIFT_S, _twist(cap, 0.0, weight + LIFT_EXTRA_N))
    assert caps.truth(data)[0].rise_m > rise_free + LIFT_MIN_M


def test_reset_screws_the_caps_back_on():
    model, data, caps, cap = _bottle_cell("bottle_4")
    drive = _twist(cap, DRIVE_TORQUE_FACTOR * cap.friction_nm)
    for _ in range(int(DRIVE_TIMEOUT_S / model.opt.timestep)):
        drive(data)
        mujoco.mj_step(model, data)
        if caps.step(model, data):
            break
    assert caps.truth(data)[0].free
    mujoco.mj_resetData(model, data)
    mujoco.mj_forward(model, data)
    truth = caps.truth(data)[0]
    assert not truth.free and truth.angle_rad == 0.0 and abs(truth.rise_m) < POSE_TOL_M


def test_a_model_without_bottles_has_no_caps():
    model = build_cell("torso", load_scenario("grasp_mug", 0))
    caps = CapMechanism(model)
    data = mujoco.MjData(model)
    assert caps.caps == () and caps.truth(data) == () and caps.step(model, data) == ()


# ------------------------------------------------------------------ bad input


def test_unknown_scenario_lists_the_valid_ones():
    with pytest.raises(ValueError, match="grasp_ball"):
        load_scenario("no_such_scenario", 0)


@pytest.mark.parametrize("seed", [-1, 1.5, True, "3", None])
def test_bad_seed_is_refused(seed):
    with pytest.raises(ValueError, match="seed"):
        load_scenario("empty", seed)


@pytest.mark.parametrize(("doc", "match"), [
    ({"objects": []}, "description"),
    ({"description": "x", "objects": [{"kind": "no_such_thing"}]}, "cylinder"),
    ({"description": "x", "objects": [{"kind": "mug", "region": "floor"}]}, "objects/0/region"),
    ({"description": "x", "objects": [{"kind": "mug", "region": "box"}]}, "no box"),
    ({"description": "x", "objects": [{"kind": "mug"}, {"kind": "mug"}]}, "used twice"),
    ({"description": "x", "objects": [{"kind": "mug", "yaw": float("nan")}]}, "objects/0/yaw"),
    ({"description": "x", "objects": [{"kind": "mug", "name": "Bad Name"}]}, "objects/0/name"),
    ({"description": "x", "objects": [], "box": {"inner_size": [0.3, -0.2, 0.1], "wall": 0.01}},
     "box/inner_size"),
    ({"description": "x", "objects": [], "clearance": float("inf")}, "clearance"),
    ([1, 2], "object"),
])
def test_malformed_scenario_documents_are_refused_naming_the_field(doc, match):
    with pytest.raises(ValueError, match=match):
        validate_scenario_doc(doc)


def test_objects_that_do_not_fit_are_refused():
    crowd = {"description": "x", "objects": [{"kind": "mug", "name": f"mug{i}"} for i in range(40)]}
    with pytest.raises(ValueError, match="no free place"):
        draw_scenario(crowd, "crowd", 0, cell_table())
    big_box = {"description": "x", "objects": [], "box": {"inner_size": [2.0, 0.2, 0.1], "wall": 0.01}}
    with pytest.raises(ValueError, match="does not fit"):
        draw_scenario(big_box, "big_box", 0, cell_table())


@pytest.mark.parametrize(("placement", "match"), [
    (Placement("a", "mug", (0.5, 0.0, float("nan"), 1.0, 0.0, 0.0, 0.0)), "finite"),
    (Placement("a", "mug", (0.5, 0.0, 0.8, 2.0, 0.0, 0.0, 0.0)), "unit"),
    (Placement("a", "mug", (0.5, 0.0, 0.8)), "7 finite"),
    (Placement("a", "teapot", (0.5, 0.0, 0.8, 1.0, 0.0, 0.0, 0.0)), "unknown object kind"),
    (Placement("A b", "mug", (0.5, 0.0, 0.8, 1.0, 0.0, 0.0, 0.0)), "instance name"),
])
def test_bad_placements_are_refused(placement, match):
    with pytest.raises(ValueError, match=match):
        add_objects(mujoco.MjSpec(), Scenario("bad", 0, (placement,)))


def test_duplicate_instances_are_refused():
    p = Placement("a", "mug", (0.5, 0.0, 0.8, 1.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="unique"):
        add_objects(mujoco.MjSpec(), Scenario("dup", 0, (p, p)))


def test_incomplete_cap_mechanism_is_named():
    spec = mujoco.MjSpec()
    spec.add_numeric(name="lid/cap_turns", data=[1.0])
    with pytest.raises(ValueError, match="lid/nut_hinge"):
        CapMechanism(spec.compile())


def test_unknown_kind_lists_the_kinds():
    with pytest.raises(ValueError, match="wood_block"):
        object_info("teapot")


def test_cell_with_objects_round_trips_through_xml():
    spec = mujoco.MjSpec()
    add_objects(spec, load_scenario("bottle_2", 0))
    add_objects(spec, load_scenario("empty_box", 0))
    model = spec.compile()
    again = mujoco.MjModel.from_xml_string(spec.to_xml())
    names = [model.body(i).name for i in range(model.nbody)]
    assert names == [again.body(i).name for i in range(again.nbody)]
    assert np.allclose(model.qpos0, again.qpos0)
    assert CapMechanism(again).caps[0].name == "cap_bottle_2"
