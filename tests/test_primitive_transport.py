"""Transport (Sec. 3.3.2) against the real simulated cell: Eq. 3.3 with its limits, waypoints, obstacles,
the force threshold, and the joint-space planner for far targets and local minima.

The primitive reads only its ticks; the tests judge it by the sim's own hand site (the truth).
"""

from __future__ import annotations

import threading

import mujoco
import numpy as np
import pytest

from common.cell import cell_spec
from common.geometry import quat_to_rot, rotation_error
from services.arm.kinematics import ArmKinematics
from services.executor import planning
from services.executor.harness import InProcessCell
from services.executor.primitive import ParamError, Registry
from services.executor.primitives.transport import Transport
from services.sim.world import World

#: The hand frame ends within the success tolerance (m) plus what the arm's servo drifts after stopping.
POSITION_TOL_M = 0.0065
ORIENTATION_TOL_RAD = 0.035
#: A measured speed may exceed its limit by this fraction (the arm servo's overshoot).
SPEED_OVERSHOOT = 0.05
#: Slack on a speed bound for the per-tick finite differences (m/s).
SPEED_NOISE_M_S = 0.002
#: The hand passes a waypoint within its tolerance plus this (m).
WAYPOINT_TOL_M = 0.004
#: After the primitive's end the arm is still within this joint speed (rad/s).
STOPPED_RAD_S = 2e-3

SIDES = ("right", "left")


def _registry() -> Registry:
    reg = Registry()
    reg.register(Transport)
    return reg


def _hand_truth(cell: InProcessCell, side: str) -> tuple[np.ndarray, np.ndarray]:
    """The sim's hand site: position (3,) m and rotation (3, 3), base frame."""
    m, d = cell.world.model, cell.world.data
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{side}_hand_frame")
    return d.site_xpos[sid].copy(), d.site_xmat[sid].reshape(3, 3).copy()


class Recorder:
    """Per-tick truth of the hand during a run: positions (n, 3) m."""

    def __init__(self, cell: InProcessCell, side: str):
        self.cell, self.side, self.positions = cell, side, []

    def __call__(self, tick) -> None:
        self.positions.append(_hand_truth(self.cell, self.side)[0])

    def speeds(self) -> np.ndarray:
        p = np.array(self.positions)
        return np.linalg.norm(np.diff(p, axis=0), axis=1) / self.cell.period_s


def _offset_target(cell: InProcessCell, side: str, delta) -> list[float]:
    pose = np.array(cell.tick_of(side).arm.ee_pose)
    pose[:3] += np.asarray(delta, dtype=float)
    return pose.tolist()


def _toward_centre(side: str) -> float:
    """+1 if +y moves ``side``'s hand toward the torso's midline."""
    return 1.0 if side == "right" else -1.0


def _run(cell: InProcessCell, side: str, values: dict, recorder: Recorder | None = None):
    prim = _registry().create("transport", values, cell.embodiment(side))
    run = cell.run(side, prim, on_tick=recorder)
    return prim, run


def _assert_at(cell: InProcessCell, side: str, target: list[float]) -> None:
    pos, rot = _hand_truth(cell, side)
    assert np.linalg.norm(pos - np.array(target[:3])) < POSITION_TOL_M
    angle = np.linalg.norm(rotation_error(quat_to_rot(target[3:]), rot))
    assert angle < ORIENTATION_TOL_RAD


# ------------------------------------------------------------------ on-line control (Eq. 3.3)


@pytest.mark.parametrize("side", SIDES)
def test_reaches_a_target_15_cm_away_on_line(side):
    cell = InProcessCell("empty")
    target = _offset_target(cell, side, (0.0, 0.15 * _toward_centre(side), 0.0))
    prim, run = _run(cell, side, {"target": target, "planning_distance_limit_m": 0.5, "timeout_s": 10.0})
    assert run.outcome.event == "success", run.outcome
    assert set(run.phases) == {"online"}  # no planner below the distance limit
    assert run.outcome.measurements["position_error_m"] < prim.params.position_tolerance_m
    _assert_at(cell, side, target)
    cell.settle(0.3)
    assert np.max(np.abs(cell.tick_of(side).arm.qd)) < STOPPED_RAD_S


#: An on-line leg's hand stays within this of the straight line from its start to its end (m).
STRAIGHT_TOL_M = 0.005


def test_a_leg_asked_on_line_goes_straight_however_long():
    """A 20 cm lift (the carry out of a box, up to over the grasp) by the on-line controller, not planned;
    the target after it is planned as usual."""
    cell = InProcessCell("empty")
    start = np.array(cell.tick_of("right").arm.ee_pose[:3])
    up = _offset_target(cell, "right", (0.0, 0.0, 0.2))
    far = _offset_target(cell, "right", (-0.1, 0.25, 0.17))
    rec = Recorder(cell, "right")
    prim, run = _run(cell, "right", {"target": far, "waypoints": [up], "online_legs": 1, "timeout_s": 20.0},
                     rec)
    assert run.outcome.event == "success", run.outcome
    # the plan is made in the tick the lift ends (the harness waits for the planner, as a lockstep cell)
    assert run.phases[0] == "online" and "executing" in run.phases and prim.measurements["plans"] == 1
    lift = np.array(rec.positions[:run.phases.index("executing")])
    d = (np.array(up[:3]) - start) / np.linalg.norm(np.array(up[:3]) - start)
    off_line = (lift - start) - np.outer((lift - start) @ d, d)
    assert np.max(np.linalg.norm(off_line, axis=1)) < STRAIGHT_TOL_M
    assert float((lift[-1] - start) @ d) > 0.2 - prim.params.waypoint_tolerance_m - WAYPOINT_TOL_M
    _assert_at(cell, "right", far)
    cell = InProcessCell("empty")  # the same lift by default: planned
    prim, run = _run(cell, "right", {"target": up, "timeout_s": 20.0})
    assert run.outcome.event == "success", run.outcome
    assert run.phases[0] == "executing" and prim.measurements["plans"] == 1


def test_the_approach_vector_is_the_target_when_no_target_is_given():
    cell = InProcessCell("empty")
    approach = _offset_target(cell, "right", (-0.03, 0.03, -0.03))
    _, run = _run(cell, "right", {"approach": approach, "planning_distance_limit_m": 0.5, "timeout_s": 10.0})
    assert run.outcome.event == "success", run.outcome
    _assert_at(cell, "right", approach)


@pytest.mark.parametrize("side", SIDES)
def test_velocity_limit_caps_the_hand_speed(side):
    limit = 0.05
    cell = InProcessCell("empty")
    target = _offset_target(cell, side, (0.0, 0.15 * _toward_centre(side), 0.0))
    rec = Recorder(cell, side)
    _, run = _run(cell, side, {"target": target, "velocity_limits": [limit] * 3 + [0.5] * 3,
                               "timeout_s": 10.0}, rec)
    assert run.outcome.event == "success", run.outcome
    speeds = rec.speeds()
    assert speeds.max() <= limit * (1 + SPEED_OVERSHOOT)
    assert np.median(speeds[len(speeds) // 4: len(speeds) // 2]) > 0.9 * limit  # it did travel at the limit
    _assert_at(cell, side, target)


def test_acceleration_limit_ramps_the_speed():
    v_lim, a_lim = 0.1, 0.1  # m/s, m/s^2: the ramp takes 1 s
    cell = InProcessCell("empty")
    target = _offset_target(cell, "right", (0.0, 0.2, 0.0))
    rec = Recorder(cell, "right")
    _, run = _run(cell, "right", {"target": target, "velocity_limits": [v_lim] * 3 + [0.5] * 3,
                                  "acceleration_limits": [a_lim] * 3 + [1.0] * 3, "timeout_s": 15.0}, rec)
    assert run.outcome.event == "success", run.outcome
    speeds = rec.speeds()
    t = np.arange(1, len(speeds) + 1) * cell.period_s
    # speed never above what the acceleration limit allows since the start
    assert np.all(speeds <= a_lim * t * (1 + SPEED_OVERSHOOT) + SPEED_NOISE_M_S)
    half = int(round(0.5 / cell.period_s))
    assert speeds[half] < 0.6 * v_lim  # still ramping half way through the ramp ...
    assert speeds.max() > 0.9 * v_lim  # ... and it does get to the limit
    assert speeds.max() <= v_lim * (1 + SPEED_OVERSHOOT)
    _assert_at(cell, "right", target)


def test_passes_through_the_waypoints_in_order():
    cell = InProcessCell("empty")
    start = np.array(cell.tick_of("right").arm.ee_pose)
    wp1 = _offset_target(cell, "right", (-0.08, 0.0, 0.0))
    wp2 = _offset_target(cell, "right", (-0.08, 0.1, -0.05))
    target = _offset_target(cell, "right", (0.0, 0.1, -0.05))
    rec = Recorder(cell, "right")
    prim, run = _run(cell, "right", {"target": target, "waypoints": [wp1, wp2],
                                     "planning_distance_limit_m": 0.5, "timeout_s": 15.0}, rec)
    assert run.outcome.event == "success", run.outcome
    p = np.array(rec.positions)
    tol = prim.params.waypoint_tolerance_m + WAYPOINT_TOL_M
    first = [int(np.flatnonzero(np.linalg.norm(p - np.array(w[:3]), axis=1) < tol)[0]) for w in (wp1, wp2)]
    assert first[0] < first[1] < len(p) - 1
    # the detour is real: the straight line start -> target never goes 8 cm back in x
    assert p[:, 0].min() < start[0] - 0.07
    _assert_at(cell, "right", target)


# ------------------------------------------------------------------ obstacles


def _world_with(obstacle_geoms: list[dict]) -> World:
    """The empty cell plus static geoms (``add_geom`` keyword dicts): real obstacles for the hand."""
    spec = cell_spec("torso")
    for g in obstacle_geoms:
        spec.worldbody.add_geom(**g)
    return World(spec.compile(), control_period_ns=2_000_000)


def _cell_with(obstacle_geoms: list[dict]) -> InProcessCell:
    cell = InProcessCell("empty")
    cell.world = _world_with(obstacle_geoms)
    cell.step()
    return cell


class ContactWatch:
    """Counts ticks on which the sim has a contact between ``geom`` and anything of the arm."""

    def __init__(self, cell: InProcessCell, side: str, geom: str):
        m = cell.world.model
        self.cell = cell
        self.geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, geom)
        mount = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{side}_mount")
        self.arm = {g for g in range(m.ngeom) if _descends(m, int(m.geom_bodyid[g]), mount)}
        self.touches = 0
        self.rec = Recorder(cell, side)

    def __call__(self, tick) -> None:
        self.rec(tick)
        d = self.cell.world.data
        for c in d.contact[:d.ncon]:
            pair = {int(c.geom1), int(c.geom2)}
            if self.geom in pair and pair & self.arm and c.dist < 0:
                self.touches += 1
                return


def _descends(m, body: int, root: int) -> bool:
    while body > 0 and body != root:
        body = int(m.body_parentid[body])
    return body == root


@pytest.mark.slow
def test_potential_field_goes_around_a_sphere_keeping_the_orientation():
    centre, radius = np.array([0.66, -0.15, 0.96]), 0.03  # 6 cm off the straight line, at hand height
    cell = _cell_with([{"name": "ball_obstacle", "type": mujoco.mjtGeom.mjGEOM_SPHERE,
                        "size": [radius, 0, 0], "pos": centre.tolist()}])
    target = _offset_target(cell, "right", (0.0, 0.4, 0.0))
    watch = ContactWatch(cell, "right", "ball_obstacle")
    rot0 = _hand_truth(cell, "right")[1]
    rots = []
    prim, run = _run(cell, "right", {
        "target": target, "obstacles": [{"type": "sphere", "center": centre.tolist(), "radius": radius}],
        "planning_distance_limit_m": 1.0, "use_planner": False, "max_linear_m_s": 0.1, "timeout_s": 20.0},
        lambda t: (watch(t), rots.append(_hand_truth(cell, "right")[1])))
    assert run.outcome.event == "success", run.outcome
    assert watch.touches == 0
    p = np.array(watch.rec.positions)
    sphere_centres = p + rot0[:, 2] * prim.params.hand_center_offset_m
    clearance = np.linalg.norm(sphere_centres - centre, axis=1) - radius - prim.params.hand_radius_m
    assert clearance.min() > -0.01  # the hand's sphere (nearly) never entered the obstacle's
    assert (p[0, 0] - p[:, 0]).max() > 0.05  # it went around in -x, not through
    tilt = max(np.linalg.norm(rotation_error(r, rot0)) for r in rots)
    assert tilt < ORIENTATION_TOL_RAD  # the field kept the orientation
    _assert_at(cell, "right", target)


def test_local_minimum_at_a_box_is_recovered_by_the_planner():
    box = {"type": "box", "center": [0.6, -0.2, 0.9], "half_size": [0.05, 0.05, 0.15]}
    cell = _cell_with([{"name": "box_obstacle", "type": mujoco.mjtGeom.mjGEOM_BOX,
                        "size": box["half_size"], "pos": box["center"]}])
    target = _offset_target(cell, "right", (0.0, 0.4, 0.0))  # 20 cm beyond the box
    watch = ContactWatch(cell, "right", "box_obstacle")
    prim, run = _run(cell, "right", {"target": target, "obstacles": [box], "planning_distance_limit_m": 1.0,
                                     "stall_time_s": 0.5, "timeout_s": 30.0}, watch)
    assert run.outcome.event == "success", run.outcome
    assert "online" in run.phases and "executing" in run.phases  # field first, stuck, then the plan
    assert run.phases.index("online") < run.phases.index("planning")
    assert watch.touches == 0  # the hand never entered the box
    assert prim.planner_backend in ("ompl-bkpiece1", "rrt-connect")  # a sampler, not the straight line
    _assert_at(cell, "right", target)


def test_a_box_in_the_way_without_the_planner_is_a_failure():
    box = {"type": "box", "center": [0.6, -0.2, 0.9], "half_size": [0.05, 0.05, 0.15]}
    cell = InProcessCell("empty")  # a declared obstacle only: the field must stop before it
    target = _offset_target(cell, "right", (0.0, 0.3, 0.0))
    _, run = _run(cell, "right", {"target": target, "obstacles": [box], "planning_distance_limit_m": 1.0,
                                  "use_planner": False, "stall_time_s": 0.5, "timeout_s": 20.0})
    assert run.outcome.event == "failure" and "local minimum" in run.outcome.message, run.outcome


# ------------------------------------------------------------------ force threshold


@pytest.mark.parametrize("side", SIDES)
def test_pushing_into_the_table_ends_in_collision(side):
    cell = InProcessCell("empty")
    target = _offset_target(cell, side, (0.0, 0.0, -0.5))  # 25 cm below the table top
    prim, run = _run(cell, side, {"target": target, "planning_distance_limit_m": 1.0,
                                  "velocity_limits": [0.05] * 6, "timeout_s": 15.0})
    assert run.outcome.event == "collision", run.outcome
    force = run.outcome.measurements["force_n"]
    assert force >= prim.params.force_threshold_n
    forces = [np.linalg.norm(t.arm.wrench[:3]) for t in run.ticks[:-1]]
    assert max(forces) < prim.params.force_threshold_n  # it stopped at the first tick above
    assert run.outcome.outputs["contact_pose"][2] < target[2] + 0.5 - 0.05  # it got down to the table
    cell.settle(0.2)
    assert np.max(np.abs(cell.tick_of(side).arm.qd)) < STOPPED_RAD_S


# ------------------------------------------------------------------ planning


@pytest.mark.parametrize("side", SIDES)
def test_a_far_target_is_reached_through_the_planner(side):
    cell = InProcessCell("empty")
    target = _offset_target(cell, side, (-0.1, 0.25 * _toward_centre(side), -0.03))
    prim, run = _run(cell, side, {"target": target, "timeout_s": 20.0})
    assert run.outcome.event == "success", run.outcome
    assert run.phases[0] == "executing"  # planned at the start: the path is there by the first update
    assert prim.measurements["plans"] == 1
    assert any(c.trajectory is not None for c in run.commands)
    _assert_at(cell, side, target)


def test_an_unreachable_target_fails_with_the_reason():
    cell = InProcessCell("empty")
    target = _offset_target(cell, "right", (0.0, 0.0, -0.5))  # inside the table
    _, run = _run(cell, "right", {"target": target, "timeout_s": 20.0})
    assert run.outcome.event == "failure", run.outcome
    assert "inverse kinematics" in run.outcome.message
    assert run.outcome.measurements["unreachable"] == 1.0


def test_a_goal_inside_an_obstacle_is_unreachable_and_the_error_names_what_is_in_the_way():
    kin = ArmKinematics.from_cell("right")
    q0 = np.array(InProcessCell("empty").tick_of("right").arm.q)
    pos, rot = kin.hand_pose(q0)
    goal = pos + np.array([0.0, 0.0, -0.25])  # the palm inside a slab, its fingers through it
    slab = planning.parse_obstacles([{"type": "box", "center": goal.tolist(), "half_size": [0.1, 0.1, 0.03]}])
    planner = planning.JointPlanner(kin, slab, backend="rrt-connect")
    with pytest.raises(planning.UnreachableError, match=r"every solution found collides \(\d+ of \d+: "
                                                        r"right_\w+ on plan_obstacle_0\)"):
        planner.plan(q0, goal, rot)


def test_rrt_connect_fallback_finds_a_collision_free_path():
    kin = ArmKinematics.from_cell("right")
    obstacles = planning.parse_obstacles([{"type": "box", "center": [0.6, -0.2, 0.9],
                                           "half_size": [0.05, 0.05, 0.15]}])
    planner = planning.JointPlanner(kin, obstacles, backend="rrt-connect", seed=3)
    cell = InProcessCell("empty")
    q0 = np.array(cell.tick_of("right").arm.q)
    pos, rot = kin.hand_pose(q0)
    goal = pos + np.array([0.0, 0.3, 0.0])
    plan = planner.plan(q0, goal, rot)
    assert plan.backend == "rrt-connect" and len(plan.waypoints) >= 2  # the straight segment is blocked
    path = [q0] + [np.array(w) for w in plan.waypoints]
    assert not planner.collision.segment_free(q0, path[-1])
    assert all(planner.collision.segment_free(a, b) for a, b in zip(path[:-1], path[1:], strict=True))
    end_pos, end_rot = kin.hand_pose(path[-1])
    assert np.linalg.norm(end_pos - goal) < planning.IK_POS_TOL_M
    lo, hi = planning.plan_bounds(kin)
    assert all(np.all((w >= lo) & (w <= hi)) for w in path[1:])


@pytest.mark.parametrize("backend", ["auto", "rrt-connect"])
def test_a_planning_cancelled_midway_gives_up(backend):
    kin = ArmKinematics.from_cell("right")
    box = planning.parse_obstacles([{"type": "box", "center": [0.6, -0.2, 0.9],
                                     "half_size": [0.05, 0.05, 0.15]}])
    cancel = threading.Event()
    planner = planning.JointPlanner(kin, box, backend=backend, cancel=cancel)
    check = planner.collision.in_collision
    calls = []

    def cancelling_check(q):  # the executor's cancel, arriving after the sampler has started
        calls.append(1)
        if len(calls) == 300:
            cancel.set()
        return check(q)

    planner.collision.in_collision = cancelling_check
    q0 = np.array(InProcessCell("empty").tick_of("right").arm.q)
    pos, rot = kin.hand_pose(q0)
    with pytest.raises(planning.PlanningError, match="cancelled"):
        planner.plan(q0, pos + np.array([0.0, 0.3, 0.0]), rot)
    assert len(calls) >= 300


def test_obstacle_distances():
    box = planning.parse_obstacle({"type": "box", "center": [0, 0, 0], "half_size": [0.1, 0.2, 0.3],
                                   "quat": [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]}, "b")
    d, n = box.distance(np.array([0.5, 0.0, 0.0]))  # box x half-size 0.2 m along base x after 90 deg yaw
    assert d == pytest.approx(0.3) and n == pytest.approx([1.0, 0.0, 0.0])
    d, n = box.distance(np.array([0.0, 0.05, 0.0]))  # inside, nearest face is the base-y one
    assert d == pytest.approx(-0.05) and n == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)
    cloud = planning.parse_obstacle({"type": "points", "points": [[1, 0, 0], [0, 2, 0]], "radius": 0.1}, "c")
    d, n = cloud.distance(np.zeros(3))
    assert d == pytest.approx(0.9) and n == pytest.approx([-1.0, 0.0, 0.0])


# ------------------------------------------------------------------ bad input


def test_bad_parameters_are_named():
    reg = _registry()
    with pytest.raises(ParamError, match=r"obstacles\[0\].type = 'cone'"):
        reg.create("transport", {"obstacles": [{"type": "cone"}]}, None)
    with pytest.raises(ParamError, match=r"obstacles\[0\].radius = -1"):
        reg.create("transport", {"obstacles": [{"type": "sphere", "center": [0, 0, 0], "radius": -1}]}, None)
    with pytest.raises(ParamError, match=r"waypoints\[1\].*7 values"):
        reg.create("transport", {"waypoints": [[0, 0, 1, 1, 0, 0, 0], [0, 0, 1]]}, None)
    with pytest.raises(ParamError, match="target.*not a finite number"):
        reg.create("transport", {"target": [0, 0, float("nan"), 1, 0, 0, 0]}, None)
    with pytest.raises(ParamError, match="zero quaternion"):
        reg.create("transport", {"target": [0, 0, 1, 0, 0, 0, 0]}, None)
    with pytest.raises(ParamError, match=r"velocity_limits.*expected 6 values"):
        reg.create("transport", {"velocity_limits": [0.1] * 3}, None)


def test_no_target_and_fixed_axes_fail_before_moving():
    cell = InProcessCell("empty")
    _, run = _run(cell, "right", {"timeout_s": 1.0})
    assert run.outcome.event == "failure" and "no target" in run.outcome.message
    target = _offset_target(cell, "right", (0.0, 0.1, 0.0))
    # y fixed by a zero limit (the mug's constraint) while the target is 10 cm away in y
    _, run = _run(cell, "right", {"target": target, "velocity_limits": [0.1, 0.0, 0.1, 0.5, 0.5, 0.5],
                                  "timeout_s": 5.0})
    assert run.outcome.event == "failure" and "along vy" in run.outcome.message, run.outcome
    assert len(run.ticks) == 1


def test_a_non_finite_arm_state_stops_it_with_the_field_named():
    import dataclasses

    cell = InProcessCell("empty")
    target = _offset_target(cell, "right", (0.0, 0.1, 0.0))
    prim = _registry().create("transport", {"target": target, "planning_distance_limit_m": 1.0},
                              cell.embodiment("right"))
    tick = cell.tick_of("right")
    prim.initialise(tick)
    assert prim.update(tick).twist is not None
    nan_wrench = (float("nan"),) + tick.arm.wrench[1:]
    bad = dataclasses.replace(tick, arm=dataclasses.replace(tick.arm, wrench=nan_wrench))
    outcome = prim.update(bad)
    assert outcome.event == "failure" and "ArmState.wrench is not finite" in outcome.message


@pytest.mark.slow  # ~61 s of wall time here: `make test` kept under 15 min
def test_a_plan_out_of_a_local_minimum_keeps_the_velocity_limit():
    """With limits the field runs the leg; stuck at a box, the plan goes with joint bounds that keep them."""
    limit = 0.04
    box = {"type": "box", "center": [0.6, -0.2, 0.9], "half_size": [0.05, 0.05, 0.15]}
    cell = InProcessCell("empty")
    target = _offset_target(cell, "right", (0.0, 0.3, 0.0))
    rec = Recorder(cell, "right")
    prim, run = _run(cell, "right", {"target": target, "obstacles": [box], "stall_time_s": 0.5,
                                     "velocity_limits": [limit] * 3 + [0.4] * 3, "timeout_s": 60.0}, rec)
    assert run.outcome.event == "success", run.outcome
    assert run.phases[0] == "online" and "executing" in run.phases
    sent = [c for c in run.commands if c.trajectory is not None]
    assert sent and sent[0].trajectory_max_velocity  # the path went with its joint bounds
    axes = np.abs(np.diff(np.array(rec.positions), axis=0)) / cell.period_s  # (n, 3) per base axis
    assert axes.max() <= limit * (1 + SPEED_OVERSHOOT) + SPEED_NOISE_M_S, f"max {axes.max():.4f} m/s"
    assert axes.max() > 0.5 * limit  # the bound is not a crawl
    _assert_at(cell, "right", target)


# ------------------------------------------------------------------ a carry (HOLDING)


LOST_LEG_M = 0.25  # the carry leg during which the hand lets go (m)
LET_GO_S = 0.2  # the hand opens this far into the leg (s)
LOST_WITHIN_S = 0.6  # object_lost this soon after: the fingers part (~0.2 s), then HOLD_LOST_S (0.3 s)


@pytest.mark.slow  # ~87 s of wall time here: `make test` kept under 15 min
def test_a_carry_that_loses_its_object_ends_in_object_lost():
    from common.messages import HandCommand
    from services.executor.primitive import CommonParams, make_params
    from services.executor.primitives.grasp import Grasp, GraspParams
    from tests.test_primitive_grasp import approach

    cell = InProcessCell("grasp_cylinder")
    approach(cell, "grasp_cylinder", "right", 0.0, 0.0)
    grasp = Grasp(make_params(GraspParams, {"pregrasp_size": 1.0}), CommonParams(timeout_s=60.0),
                  cell.embodiment("right"))
    assert cell.run("right", grasp).outcome.event == "success"
    z0 = cell.world.truth().objects[0].pose[2]
    _, run = _run(cell, "right", {"target": _offset_target(cell, "right", [0, 0, 0.05]), "holding": True})
    assert run.outcome.event == "success", run.outcome.message  # held all the way up
    assert cell.world.truth().objects[0].pose[2] - z0 > 0.04
    # the next leg: the hand lets go (a slip, in effect): the carry stops soon after
    ticks = []

    def let_go(tick) -> None:
        ticks.append(tick)
        if len(ticks) == int(LET_GO_S / cell.period_s):
            cell.hand_command("right", HandCommand(stamp_ns=0, tick=0, mode="aperture", aperture=1.0))

    far = _offset_target(cell, "right", [0, 0, LOST_LEG_M])
    _, run = _run(cell, "right", {"target": far, "holding": True}, let_go)
    assert run.outcome.event == "object_lost", run.outcome.message
    assert "no longer held" in run.outcome.message
    after_s = len(ticks) * cell.period_s - LET_GO_S  # sim time from the let-go to the outcome
    assert after_s < LOST_WITHIN_S, f"object_lost {after_s:.2f} s after the hand opened"
    assert cell.world.truth().objects[0].pose[2] - z0 < 0.01, "the cylinder fell back to the table"


def test_ik_brings_a_wandered_arm_back_toward_its_rest_posture():
    """From joints 1-2 rad off the rest posture (where an empty_box run's right arm ended), the IK of a
    pose near the hand's own takes a solution near the rest posture; nearest-to-the-start alone keeps the
    wandered configuration."""
    kin = ArmKinematics.from_cell("right")
    home = kin.rest_q
    off = np.array([0.12, 1.2, 0.18, 0.4, -1.2, -0.11, -1.0])
    wandered = np.clip(home + off, kin.lower + 0.1, kin.upper - 0.1)
    f = kin.frames(wandered)
    target = f.hand_pos + np.array([0.0, 0.0, 0.05])
    collision = planning.CollisionModel("right", (), 0.0)
    near_start = planning.solve_ik(kin, target, f.hand_rot, wandered, collision)
    pulled = planning.solve_ik(kin, target, f.hand_rot, wandered, collision, rest=home)
    for q in (near_start, pulled):
        g = kin.frames(q)
        assert np.linalg.norm(g.hand_pos - target) < planning.IK_POS_TOL_M
    assert np.max(np.abs(near_start - wandered)) < 0.5
    assert np.max(np.abs(pulled - home)) < np.max(np.abs(near_start - home)) - 0.5


#: a right-arm state from a grasp trace (speaker, seed of Dec. 21): its F3 0.2 mm from the left arm's wrist
F3_AT_THE_LEFT_WRIST_Q = [-0.632327, 0.20424, 0.389078, 1.695151, 1.238714, -1.078383, 0.313994]
#: a right-arm state over the speaker with the elbow 1.9 cm from the left arm, the hand 7 cm from it
ELBOW_NEAR_THE_LEFT_ARM_Q = [0.053139, 1.050727, -1.644339, 1.218249, 1.14625, -1.725525, 0.605882]


def _distance(collision, q, geom_a: str, geom_b: str, within_m: float = 0.05) -> float:
    m, d = collision.model, collision.data
    d.qpos[collision.qpos_adr] = q
    mujoco.mj_kinematics(m, d)
    ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in (geom_a, geom_b)]
    return mujoco.mj_geomDistance(m, d, ids[0], ids[1], within_m, None)


def test_the_clearance_reaches_the_other_arm():
    """A margin set on the compiled model was missed by the pair pruning: this state passed a 3 cm
    clearance. Compiled into the spec, the clearance counts for every pair."""
    tight = planning.CollisionModel("right", (), 0.0)
    gap = _distance(tight, F3_AT_THE_LEFT_WRIST_Q, "right_f3_dist_geom", "left_link5_wrist")
    assert 0.0 < gap < 0.01
    assert planning.CollisionModel("right", (), 0.01).in_collision(F3_AT_THE_LEFT_WRIST_Q)
    # the other arm keeps OTHER_ARM_CLEARANCE_M whatever the clearance asked (the driver's tracking moved
    # a fingertip 1.5 cm off a path 1.2 cm clear of that wrist): 1.5 cm from it collides even at 0 ...
    kin = ArmKinematics.from_cell("right")
    q = np.array(F3_AT_THE_LEFT_WRIST_Q) + 0.07 * (kin.rest_q - np.array(F3_AT_THE_LEFT_WRIST_Q))
    gap = _distance(tight, q, "right_f3_dist_geom", "left_link5_wrist")
    assert 0.01 < gap < planning.OTHER_ARM_CLEARANCE_M
    assert tight.in_collision(q) and set(tight.last_hit) == {"right_f3_dist_geom", "left_link5_wrist"}
    # ... where the table keeps the clearance asked: the arm at rest is free at 0
    assert not tight.in_collision(kin.rest_q)
    # and the links nearer the base, which the tracking error moves less, keep the clearance asked: an
    # elbow 1.9 cm from the left arm (the hand 7 cm from it), over the speaker, is free at 1 cm
    asked = planning.CollisionModel("right", (), 0.01)
    assert not asked.in_collision(ELBOW_NEAR_THE_LEFT_ARM_Q)
    m, d = asked.model, asked.data
    d.qpos[asked.qpos_adr] = ELBOW_NEAR_THE_LEFT_ARM_Q
    mujoco.mj_kinematics(m, d)
    others = np.flatnonzero(asked.other_arm_geoms)
    links = np.flatnonzero(asked.arm_geoms & ~asked.hand_geoms)
    nearest = min(mujoco.mj_geomDistance(m, d, a, o, 0.2, None) for a in links for o in others)
    assert 0.01 < nearest < planning.OTHER_ARM_CLEARANCE_M


def test_a_start_within_the_clearance_may_leave_it_but_keeps_it_elsewhere():
    """A hand just over the table (after a grasp) is within the clearance of it: the plan may start there,
    only a touch of that pair counts; every other pair keeps the clearance."""
    kin = ArmKinematics.from_cell("right")
    planner = planning.JointPlanner(kin, (), 0.01, backend="rrt-connect", seed=1)
    collision = planner.collision
    q = np.array(F3_AT_THE_LEFT_WRIST_Q)
    assert collision.in_collision(q)
    collision.relax_at(q)
    assert not collision.in_collision(q)  # the start's own pairs: only a touch counts
    names = {tuple(mujoco.mj_id2name(collision.model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in pair)
             for pair in collision.relaxed}
    assert ("right_f3_dist_geom", "left_link5_wrist") in names
    # a pair that was not near at the start still counts at the clearance: lowering the hand from over
    # the table, the first state within 1 cm of it (and free at 0) collides
    high = kin.rest_q
    f = kin.frames(high)
    collision.relax_at(high)
    assert not collision.relaxed
    touch_only = planning.CollisionModel("right", (), 0.0)
    near = None
    for z in np.arange(f.hand_pos[2], f.hand_pos[2] - 0.5, -0.005):
        qz = planning.solve_ik(kin, np.array([f.hand_pos[0], f.hand_pos[1], z]), f.hand_rot, high, touch_only)
        if collision.in_collision(qz):
            near = qz
            break
    assert near is not None and not touch_only.in_collision(near)
    assert "table" in " ".join(collision.last_hit), collision.last_hit
    # a start that touches is refused, naming what it touches
    inside = None
    for z in np.arange(f.hand_pos[2], f.hand_pos[2] - 0.6, -0.005):
        qz = planning.solve_ik(kin, np.array([f.hand_pos[0], f.hand_pos[1], z]), f.hand_rot, high)
        if touch_only.in_collision(qz):
            inside = qz
            break
    assert inside is not None
    with pytest.raises(planning.PlanningError, match="already touches: .*table_top"):
        planner.plan(inside, f.hand_pos, f.hand_rot)
    # and a plan from the state near the left wrist (refused before: "already within the clearance")
    # takes the hand back to its rest pose
    plan = planner.plan(q, f.hand_pos, f.hand_rot)
    end = kin.frames(np.array(plan.waypoints[-1]))
    assert np.linalg.norm(end.hand_pos - f.hand_pos) < planning.IK_POS_TOL_M


def test_the_plan_takes_one_tick_of_the_run_whatever_its_wall_time():
    """The harness waits at each tick for the work the primitive started off it (the planner), as a
    lockstep executor holds the cell: the run does not depend on how fast the machine plans."""
    cell = InProcessCell("empty")
    target = _offset_target(cell, "right", (0.0, 0.2, -0.05))
    _, run = _run(cell, "right", {"target": target, "planning_distance_limit_m": 0.01})
    assert run.outcome.event == "success", run.outcome
    assert "executing" in run.phases  # the leg was planned
    planning = [ph for ph in run.phases if ph == "planning"]
    # planned at the start, with the arm at rest: the path is there by the first update (free-running, the
    # planner's wall time would be tens of ticks of the run)
    assert len(planning) <= 1, f"{len(planning)} ticks of planning: {run.phases[:10]}"
