"""The blind exploration strategy of Sec. 3.4.3 (Fig. 3.26a): ``approach_vector`` with ``strategy:
exploration`` in the in-process cell's box.

The primitive knows the box (its inside and floor height, as a person would measure it) and feels with the
wrist and the fingertips; only the test reads the truth, to move objects out of the box and to judge the
approach.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

import services.sim  # noqa: F401  (MUJOCO_GL=egl before MuJoCo picks a backend)
from common.geometry import down_rotation, quat_to_rot, yaw_of
from common.scenario import load_scenario
from services.executor.harness import InProcessCell
from services.executor.primitive import CommonParams, make_params
from services.executor.primitives.perception import FINGERTIP_M
from services.executor.primitives.strategies import (
    FINGER_REACH_M,
    ApproachVector,
    ApproachVectorParams,
    hand_region,
)
from services.tools.box_inputs import box_inputs

SIDE = "right"
SEED = 1
#: The approach lands this close to the touched object's origin, in the table plane (m): the grasp's
#: alignment corrects a few cm (the chapter's error condition is up to 5 cm on each axis).
APPROACH_TOL_M = 0.04
#: Where the test puts the objects it takes out of the box: on the table, off to the side (base frame, m).
AWAY_Y_M = -0.45
TIMEOUT_S = 200.0


def _cell_with(*keep: str) -> InProcessCell:
    """The empty_box cell with every object but those of the kinds ``keep`` moved out of the box onto the
    table."""
    cell = InProcessCell("empty_box", seed=SEED)
    m, d = cell.world.model, cell.world.data
    for i, ob in enumerate(cell.world.truth().objects):
        if any(kind in ob.name for kind in keep):
            continue
        adr = m.jnt_qposadr[m.body_jntadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, ob.name)]]
        d.qpos[adr:adr + 3] = [0.3 + 0.1 * i, AWAY_Y_M, 0.8]
    mujoco.mj_forward(m, d)
    cell.settle(0.5)
    return cell


def _parts_xy(cell: InProcessCell, kind: str) -> np.ndarray:
    """(n, 2) the xy of the centres of the geoms of object ``kind`` (truth, the test's only)."""
    m, d = cell.world.model, cell.world.data
    name = next(o.name for o in cell.world.truth().objects if kind in o.name)
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
    return np.array([d.geom_xpos[g][:2] for g in range(m.ngeom) if m.geom_bodyid[g] == body])


def _explore(cell: InProcessCell, **extra) -> tuple:
    inputs = box_inputs(SEED, cell.tick_of(SIDE).arm.ee_pose[3:])
    box = load_scenario("empty_box", SEED).box
    floor = box.pose[2] + box.wall
    values = {"strategy": "exploration", "bounds_min": inputs["box_min"], "bounds_max": inputs["box_max"],
              "top_m": inputs["over_z"], "floor_z_m": floor, **extra}
    prim = ApproachVector(make_params(ApproachVectorParams, values), CommonParams(timeout_s=TIMEOUT_S),
                          cell.embodiment(SIDE))
    return cell.run(SIDE, prim).outcome, inputs, prim


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["tennis_ball", "toy_hammer"])
def test_exploration_touches_an_object_and_approaches_over_it(kind):
    cell = _cell_with(kind)
    out, inputs, prim = _explore(cell)
    assert out.event == "found", out.message
    hand = np.array(out.outputs["approach"])
    # the hand's xy over the object (the nearest of its parts: a hammer is long), or, for an object by a wall,
    # over the nearest point where the open hand fits (the sweep's region); its fingertips at the given
    # height over the walls
    lo, hi = hand_region(inputs["box_min"], inputs["box_max"], down_rotation(yaw_of(hand[3:])), prim.margin)
    parts = np.clip(_parts_xy(cell, kind), lo, hi)
    off = float(np.min(np.linalg.norm(parts - hand[:2], axis=1)))
    assert off < APPROACH_TOL_M, (hand[:3], parts)
    assert hand[2] == pytest.approx(inputs["over_z"] + FINGERTIP_M["barrett"] + 0.015)
    # the hand rose back over the walls before the outcome
    assert cell.tick_of(SIDE).arm.ee_pose[2] > inputs["over_z"] + FINGERTIP_M["barrett"] - 0.01
    assert out.outputs["explored_m"] > 0.0 and out.outputs["strategy"] == "exploration"


def _nearest_kind(cell: InProcessCell, kinds, approach, prim) -> tuple[str, float]:
    """The kind of ``kinds`` with a part nearest the ``approach`` pose's xy, and that distance (m): as in
    the test above, a part by a wall counts where the open hand fits nearest it."""
    inputs = box_inputs(SEED, cell.tick_of(SIDE).arm.ee_pose[3:])
    lo, hi = hand_region(inputs["box_min"], inputs["box_max"], down_rotation(yaw_of(approach[3:])),
                         prim.margin)
    gaps = {k: float(np.min(np.linalg.norm(np.clip(_parts_xy(cell, k), lo, hi) - np.asarray(approach[:2]),
                                           axis=1))) for k in kinds}
    kind = min(gaps, key=gaps.get)
    return kind, gaps[kind]


@pytest.mark.slow
def test_exploration_passes_by_where_a_grasp_failed():
    """The sweep that feels an object where the last grasp failed goes on past it to another one (over the
    bus a still sponge was felt and missed 30 looks running while three objects stayed in the box, Dec. 24);
    the next test: with no other, it comes back to it."""
    kinds = ("tennis_ball", "toy_hammer")
    cell = _cell_with(*kinds)
    first, _, prim = _explore(cell)
    assert first.event == "found", first.message
    a = tuple(first.outputs["approach"][:3])
    kind_a, gap = _nearest_kind(cell, kinds, first.outputs["approach"], prim)
    assert gap < APPROACH_TOL_M
    second, _, prim = _explore(cell, avoid_position=a)
    assert second.event == "found", second.message
    b = tuple(second.outputs["approach"][:3])
    kind_b, gap = _nearest_kind(cell, kinds, second.outputs["approach"], prim)
    assert kind_b != kind_a and gap < APPROACH_TOL_M, (kind_a, a, kind_b, b)
    assert prim.measurements["passed"] >= 1.0
    assert [tuple(q) for q in second.outputs["avoided"]] == [a]


@pytest.mark.slow
def test_exploration_takes_a_failed_place_last_when_it_feels_no_other():
    cell = _cell_with("tennis_ball")
    first, _, _ = _explore(cell)
    assert first.event == "found", first.message
    again, _, prim = _explore(cell, avoid_position=tuple(first.outputs["approach"][:3]))
    assert again.event == "found" and "taken last" in again.message, again.message
    assert prim.measurements["passed"] >= 1.0
    # over the same ball, the hand as the first time or turned a quarter turn (drawn: a retry that differs)
    assert _nearest_kind(cell, ("tennis_ball",), again.outputs["approach"], prim)[1] < APPROACH_TOL_M
    turn = (yaw_of(again.outputs["approach"][3:]) - yaw_of(first.outputs["approach"][3:])) % math.pi
    assert min(turn, abs(turn - math.pi / 2), math.pi - turn) < 1e-3, turn


#: The avoid radius (m) under which the two objects' every contact lies near a failed place.
WIDE_AVOID_RADIUS_M = 0.07


@pytest.mark.slow
def test_exploration_that_passes_by_every_object_takes_the_one_that_failed_longest_ago():
    """Every object felt lies where a grasp failed: the sweep takes the one whose latest failure is the
    oldest, not the first it felt (over the bus a sponge by a wall, felt first, was taken 8 looks running
    while two other objects were passed by, Dec. 24).  Compact objects: a long one is felt farther than
    ``avoid_radius_m`` from where its grasp began along another row."""
    kinds = ("tennis_ball", "rubber_duck")
    cell = _cell_with(*kinds)
    first, _, prim = _explore(cell)
    a = tuple(first.outputs["approach"][:3])
    second, _, _ = _explore(cell, avoid_position=a)
    b = tuple(second.outputs["approach"][:3])
    kind_a = _nearest_kind(cell, kinds, first.outputs["approach"], prim)[0]
    kind_b = _nearest_kind(cell, kinds, second.outputs["approach"], prim)[0]
    assert kind_a != kind_b, (a, b)
    for older, newer, kind in ((a, b, kind_a), (b, a, kind_b)):
        # every contact within the radius of a failure: a landing after a hop meets the duck's head farther
        # than avoid_radius_m from where its grasp began, and a landing on an object away from every failed
        # place finds it (as a sweep's contact there does)
        out, _, prim = _explore(cell, avoid_earlier=[older], avoid_position=newer,
                                avoid_radius_m=WIDE_AVOID_RADIUS_M)
        assert out.event == "found" and "taken last" in out.message, out.message
        got, gap = _nearest_kind(cell, kinds, out.outputs["approach"], prim)
        assert got == kind and gap < APPROACH_TOL_M, (older, newer, out.outputs["approach"])
        assert prim.measurements["passed"] >= 2.0


@pytest.mark.slow
def test_exploration_of_an_empty_box_sweeps_all_of_it_then_none_left():
    cell = _cell_with()
    out, inputs, _ = _explore(cell)
    assert out.event == "none_left", out.message
    # rows across the box's inside shrunk by the fingertips' reach: their length and the steps between them
    lo, hi = np.array(inputs["box_min"][:2]), np.array(inputs["box_max"][:2])
    reach = max(FINGER_REACH_M["barrett"]) + 0.01
    swept = (hi - lo) - 2 * reach
    assert out.outputs["explored_m"] > 2 * swept[0] + swept[1], out.outputs
    assert cell.tick_of(SIDE).arm.ee_pose[2] > inputs["over_z"] + FINGERTIP_M["barrett"] - 0.01


def _sweeping(extra=lambda inputs: {}) -> tuple:
    """An exploration of the empty_box cell's box, made but not run, its draws seeded with 0: (its
    ``_Exploration``, the primitive, the cell's tick, the box's inputs); ``extra(inputs)``: more params."""
    from services.executor.primitives.strategies import _Exploration

    cell = InProcessCell("empty_box", seed=SEED)
    tick = cell.tick_of(SIDE)
    inputs = box_inputs(SEED, tick.arm.ee_pose[3:])
    values = {"strategy": "exploration", "bounds_min": inputs["box_min"], "bounds_max": inputs["box_max"],
              "top_m": inputs["over_z"], "floor_z_m": inputs["floor_z"], **extra(inputs)}
    prim = ApproachVector(make_params(ApproachVectorParams, values), CommonParams(timeout_s=TIMEOUT_S),
                          cell.embodiment(SIDE))
    prim.rng, prim.draw_seed = np.random.default_rng(0), 0
    return _Exploration(prim, tick), prim, tick, inputs


def _middle_over_floor(inputs) -> tuple[float, float, float]:
    """The middle of the box's inside, 15 cm over its floor (m): where a hand is after a failed grasp."""
    x, y = ((a + b) / 2 for a, b in zip(inputs["box_min"][:2], inputs["box_max"][:2], strict=True))
    return (x, y, inputs["floor_z"] + 0.15)


def test_exploration_approaches_no_nearer_the_walls_than_its_sweep():
    """A contact by a wall, and the lead past it, can put the point over the wall's top: the approach keeps
    the open hand inside the region, as the sweep does (a fingertip on a wall's top hooks the wall)."""
    ex, prim, tick, inputs = _sweeping()
    inside = (ex.lo + ex.hi) / 2
    for point in ([ex.hi[0] + 0.03, ex.hi[1] + 0.02], [ex.lo[0] - 0.05, inside[1]], inside.tolist()):
        ex.found = (np.array([*point, inputs["floor_z"] + 0.03]), "a test contact")
        hand = np.array(ex._result(tick).outputs["approach"][:2])
        assert (hand >= ex.lo - 1e-9).all() and (hand <= ex.hi + 1e-9).all(), (point, hand)
        assert np.allclose(hand, np.clip(point, ex.lo, ex.hi), atol=1e-9)  # the nearest such point


#: Exact geometry: the felt point is computed, not measured (m).
FELT_TOL_M = 1e-9


def _pressed_at(tick, contact_base, force_base):
    """``tick`` with the wrist wrench of ``force_base`` (3,) N applied at ``contact_base`` (3,) m from the
    hand frame's origin, both in the base frame (the sensor reads the hand frame: T = r x F)."""
    rot = quat_to_rot(tick.arm.ee_pose[3:])
    r, f = rot.T @ np.asarray(contact_base), rot.T @ np.asarray(force_base)
    arm = dataclasses.replace(tick.arm, wrench=(*f, *np.cross(r, f)))
    return dataclasses.replace(tick, arm=arm)


def test_a_wrist_contact_is_placed_where_its_line_of_action_is_at_the_fingers_height():
    """A sweep along +x: the leading finger's tip, 3.5 cm to the side, meets an object's rounded top and is
    pushed back, up and sideways (as a lying soup can pushed F2 over the bus, Dec. 25).  Across the move,
    the felt point is the contact's; the line's point nearest the wrist is centimetres off.  A flat line
    (a push straight back) is placed by that nearest point, which is then right across the move."""
    from services.executor.primitives.perception import FINGERTIP_M
    from services.executor.primitives.strategies import FELT_ABOVE_TIP_M, _across, _felt_on_fingers, _lever

    cell = InProcessCell("empty", seed=SEED)
    tick = cell.tick_of(SIDE)
    below = FINGERTIP_M["barrett"] - FELT_ABOVE_TIP_M
    along = np.array([1.0, 0.0, 0.0])
    contact = np.array([0.055, 0.035, -below])
    up_and_aside = _pressed_at(tick, contact, (-2.4, -1.0, 2.3))
    felt = _across(_felt_on_fingers(up_and_aside, below), along)
    assert np.allclose(felt, [0.0, 0.035, 0.0], atol=FELT_TOL_M), felt
    nearest = _across(_lever(up_and_aside), along)
    assert abs(nearest[1] - 0.035) > 0.02, nearest  # why the nearest point is not used
    flat = _pressed_at(tick, contact, (-3.0, -0.2, 0.3))
    assert np.allclose(_felt_on_fingers(flat, below), _lever(flat), atol=FELT_TOL_M)
    straight_back = _pressed_at(tick, contact, (-3.0, 0.0, 0.0))
    assert np.allclose(_across(_felt_on_fingers(straight_back, below), along), [0.0, 0.035, 0.0],
                       atol=FELT_TOL_M)


def test_an_object_felt_past_a_wall_is_placed_inside_the_box():
    """A sweep toward -x whose leading finger feels something near the wall: the fingertips' reach and the
    lead added to the hand's position would put the object past the wall's inner face, where nothing can
    be; it is placed at the region's side (over the bus such a point, 1.8 cm past the -x wall, was pushed
    from over the wall's top and the run ended)."""
    from types import SimpleNamespace

    from services.executor.primitive import Outcome

    ex, prim, tick, inputs = _sweeping()
    ex.leg, ex.child = "sweep", SimpleNamespace(direction=np.array([-1.0, 0.0, 0.0]))
    here = np.array([ex.lo[0] + 0.01, 0.0, inputs["floor_z"] + 0.16])
    felt = Outcome("contact", "wrist", outputs={"sensor": "wrist", "contact_point": tuple(here)})
    point = ex._object_point(tick, here, felt)
    assert here[0] - prim.margin[0] - prim.params.lead_m < inputs["box_min"][0]  # the sum is past the wall
    assert point[0] == pytest.approx(inputs["box_min"][0], abs=FELT_TOL_M)
    middle = np.array([(ex.lo[0] + ex.hi[0]) / 2, 0.0, here[2]])
    at_middle = dataclasses.replace(felt, outputs={"sensor": "wrist", "contact_point": tuple(middle)})
    inside = ex._object_point(tick, middle, at_middle)
    assert inputs["box_min"][0] < inside[0] < middle[0]  # ahead of the hand, inside: as it was


def test_a_retry_where_a_grasp_failed_turns_the_hand_a_quarter_turn_half_the_time():
    """An object felt where the last grasp failed (the look's memory) is approached with the sweep's yaw or
    a quarter turn from it, drawn: a retry closes the fingers across what the first grasp closed along (a
    soup can lying along the closing line, its ends under the fingertips three times running over the bus).
    The turned hand fits where it is put; an object felt anywhere else keeps the sweep's yaw."""
    ex, prim, tick, inputs = _sweeping(lambda inputs: {"avoid_position": _middle_over_floor(inputs)})
    middle = _middle_over_floor(inputs)
    turns = {"there": set(), "elsewhere": set()}
    for seed in range(8):
        for where, xy in (("there", middle[:2]), ("elsewhere", (ex.hi[0], ex.hi[1]))):
            prim.rng, prim.draw_seed = np.random.default_rng(seed), seed
            ex.found = (np.array([*xy, inputs["floor_z"] + 0.03]), "a test contact")
            out = ex._result(tick)
            assert out.event == "found", out.message
            approach = out.outputs["approach"]
            turn = round(math.degrees(yaw_of(approach[3:]) - ex.yaw)) % 180
            turns[where].add(turn)
            lo, hi = hand_region(inputs["box_min"], inputs["box_max"], quat_to_rot(approach[3:]), prim.margin)
            assert (np.asarray(approach[:2]) >= lo - FELT_TOL_M).all(), (approach, lo)
            assert (np.asarray(approach[:2]) <= hi + FELT_TOL_M).all(), (approach, hi)
    assert turns == {"there": {0, 90}, "elsewhere": {0}}, turns


def test_an_object_approached_where_a_grasp_failed_is_passed_by_though_felt_beyond_the_radius():
    """By a wall the approach is the felt point clipped into the hand's region, and that is where the
    grasp began (``avoid_position``): the same object felt again 3.6 cm past it, out of ``avoid_radius_m``,
    is still passed by (a tennis ball rolled against the +x wall was taken again over the same clipped
    point, Dec. 25); an object felt as far from the place, but approached elsewhere, is not."""
    from services.executor.primitive import Outcome

    ex, prim, tick, inputs = _sweeping()
    middle = (ex.lo + ex.hi) / 2
    z = inputs["floor_z"] + 0.03
    clipped = (float(ex.hi[0]), float(middle[1]), z)
    ex.avoided = [clipped]
    radius = prim.params.avoid_radius_m
    felt = Outcome("contact", "wrist", outputs={"sensor": "wrist"})
    beyond = np.array([ex.hi[0] + radius + 0.006, middle[1], z])  # past the region's side
    assert math.dist(beyond[:2], clipped[:2]) > radius
    assert ex._pass_by(beyond, felt, "sweeping")
    inside = np.array([ex.hi[0] - radius - 0.005, middle[1], z])  # as far, the other way: approached there
    assert not ex._pass_by(inside, felt, "sweeping")
    assert prim.measurements["passed"] == 1.0


def _at(tick, xyz):
    """``tick`` with the hand at ``xyz`` (3,) m, base frame, its orientation kept."""
    return dataclasses.replace(tick, arm=dataclasses.replace(tick.arm, ee_pose=(*xyz, *tick.arm.ee_pose[3:])))


def _leg_done(ex, tick, xyz, event="no_contact", point=None):
    """End the running leg at ``xyz`` with ``event`` (a contact at ``point`` (3,) m, a fingertip's pad)."""
    from services.executor.primitive import Outcome

    outputs = {} if point is None else {"sensor": "tactile:f2", "contact_point": tuple(point)}
    ex.child.start(_at(tick, xyz))  # as the leg does once under way: its direction and conditions
    return ex._next(_at(tick, xyz), Outcome(event, "a test leg", outputs=outputs))


def test_an_object_passed_by_is_hopped_over_and_the_row_goes_on_past_it():
    """A sweep along +x feels an object where a grasp failed: the hand backs off, rises to the approach
    height, goes HOP_M on along the row, lands at the sweep height and sweeps on to the row's end (the row
    used to end there: over the bus a soup can and a hammer in the middle hid a sponge and a ball by the +x
    wall from every sweep, Dec. 25).  Landing on an object hops again (at the row's end, onto the next
    row); a step that meets one hops onto its row and on along it."""
    from services.executor.primitives.strategies import BACK_OFF_M, HOP_M

    ex, prim, tick, inputs = _sweeping()
    middle = (ex.lo + ex.hi) / 2
    sweep_z = inputs["floor_z"] + ex.tip + prim.params.sweep_height_m
    row_y = float(ex.rows[0])
    here = np.array([middle[0] - 0.05, row_y, sweep_z])
    ex.avoided = [(middle[0], row_y, sweep_z)]
    ex._begin("sweep", _at(tick, here), (1.0, 0.0, 0.0), ex.hi[0] - here[0])
    pad = np.array([middle[0], row_y, inputs["floor_z"] + 0.03])
    _leg_done(ex, tick, here, "contact", pad)
    assert ex.leg == "back" and prim.measurements["passed"] == 1.0
    # legs that meet nothing go at the transit speed, and feel nothing but a collision
    transit, guarded = prim.params.transit_speed_m_s, prim.params.explore_speed_m_s
    assert transit > guarded
    assert ex.child.params.velocity_m_s == transit and ex.child.params.force_threshold_n == 50.0
    backed = here - [BACK_OFF_M, 0.0, 0.0]
    _leg_done(ex, tick, backed)
    assert ex.leg == "hop_up" and ex.child.params.velocity_m_s == transit
    assert ex.child.params.max_distance_m == pytest.approx(ex.top_hand_z - sweep_z)
    top = np.array([*backed[:2], ex.top_hand_z])
    _leg_done(ex, tick, top)
    assert ex.leg == "hop_over" and np.allclose(ex.child.params.direction, [1.0, 0.0, 0.0])
    assert ex.child.params.max_distance_m == pytest.approx(HOP_M)
    over = top + [HOP_M, 0.0, 0.0]
    _leg_done(ex, tick, over)
    assert ex.leg == "land" and np.allclose(ex.child.params.direction, [0.0, 0.0, -1.0])
    assert ex.child.params.velocity_m_s == guarded  # landing may meet an object
    assert ex.child.params.max_distance_m == pytest.approx(ex.top_hand_z - sweep_z)
    again = np.array([*over[:2], inputs["floor_z"] + ex.tip + 0.03])
    _leg_done(ex, tick, again, "contact", [*over[:2], inputs["floor_z"] + 0.03])  # the same object's top
    assert ex.leg == "hop_up" and ex.found is None
    assert np.allclose(ex.hop_to, over[:2] + [HOP_M, 0.0])
    landed = np.array([*ex.hop_to, sweep_z])
    _leg_done(ex, tick, landed)
    assert ex.leg == "land"  # risen over where it lands: no hop_over
    _leg_done(ex, tick, landed)
    assert ex.leg == "sweep" and np.allclose(ex.child.params.direction, [1.0, 0.0, 0.0])
    assert ex.child.params.max_distance_m == pytest.approx(ex.hi[0] - landed[0])
    # landing on an object passed by at the row's end: over onto the next row, to sweep it the other way
    end = np.array([ex.hi[0], row_y, sweep_z])
    ex.avoided.append((ex.hi[0], row_y, sweep_z))
    ex._begin("land", _at(tick, end), (0.0, 0.0, -1.0), 0.1)
    _leg_done(ex, tick, [*end[:2], inputs["floor_z"] + ex.tip + 0.03], "contact",
              [*end[:2], inputs["floor_z"] + 0.03])
    assert ex.leg == "hop_up" and ex.found is None and ex.row == 1
    assert np.allclose(ex.hop_to, [ex.hi[0], ex.rows[1]])
    _leg_done(ex, tick, [ex.hi[0], ex.rows[1], sweep_z])  # risen and landed on row 1 (no hop_over here)
    _leg_done(ex, tick, [ex.hi[0], ex.rows[1], sweep_z])
    assert ex.leg == "sweep" and np.allclose(ex.child.params.direction, [-1.0, 0.0, 0.0])
    assert prim.measurements["hops"] == 3.0
    # a step onto row 1 that meets an object passed by: hop onto row 1, land on it, hop along row 1
    ex2, prim2, _, _ = _sweeping()
    ex2.row, ex2.sweep_dir = 1, 1.0
    at = np.array([ex2.hi[0], float(ex2.rows[0]) + 0.01, sweep_z])
    ex2.avoided = [(ex2.hi[0], float(ex2.rows[1]) + 0.01, sweep_z)]
    ex2._begin("step", _at(tick, at), (0.0, 1.0, 0.0), ex2.rows[1] - at[1])
    _leg_done(ex2, tick, at, "contact", [ex2.hi[0], float(ex2.rows[1]), inputs["floor_z"] + 0.03])
    _leg_done(ex2, tick, at - [0.0, BACK_OFF_M, 0.0])
    assert ex2.leg == "hop_up" and np.allclose(ex2.hop_to, [ex2.hi[0], ex2.rows[1]])
    on_row = np.array([ex2.hi[0], float(ex2.rows[1]), sweep_z])
    _leg_done(ex2, tick, [*at[:2], ex2.top_hand_z])
    assert ex2.leg == "hop_over" and np.allclose(ex2.child.params.direction, [0.0, 1.0, 0.0])
    _leg_done(ex2, tick, [*on_row[:2], ex2.top_hand_z])
    assert ex2.leg == "land"
    _leg_done(ex2, tick, [*on_row[:2], inputs["floor_z"] + ex2.tip + 0.03], "contact",
              [*on_row[:2], inputs["floor_z"] + 0.03])
    assert ex2.leg == "hop_up" and ex2.sweep_dir == -1.0  # along row 1, the way it sweeps
    assert np.allclose(ex2.hop_to, on_row[:2] - [HOP_M, 0.0])


def test_an_object_felt_beyond_where_the_open_hand_fits_is_pushed_toward_the_middle_first():
    """With push_cornered, a point more than CORNERED_M beyond the sweep's region (a sponge in a corner)
    is ``cornered``: the hook's pressing finger over it, the hand's x and the push toward the region's
    middle; a point within it, or nearer than that beyond it, is ``found`` as before."""
    from services.executor.primitives.perception import HOOK_FINGER_M, PUSH_CLEARANCE_M
    from services.executor.primitives.strategies import CORNERED_M

    ex, prim, tick, inputs = _sweeping(lambda inputs: {"push_cornered": True})
    middle = (ex.lo + ex.hi) / 2
    x_off, depth = HOOK_FINGER_M["barrett"]
    corner = [ex.hi[0] + 0.02, ex.lo[1] - 0.03]
    for point, event in ((corner, "cornered"), ([ex.hi[0] + CORNERED_M - 0.002, middle[1]], "found"),
                         (middle.tolist(), "found")):
        ex.found = (np.array([*point, inputs["floor_z"] + 0.03]), "a test contact")
        out = ex._result(tick)
        assert out.event == event, (point, out.message)
        hand = np.array(out.outputs["approach"][:2])
        assert np.allclose(hand, np.clip(point, ex.lo, ex.hi), atol=1e-9)  # the grasp's approach, as before
    ex.found = (np.array([*corner, inputs["floor_z"] + 0.03]), "a test contact")
    out = ex._result(tick).outputs
    push = np.array(out["push_approach"])
    rot = quat_to_rot(push[3:])
    toward = (middle - corner) / np.linalg.norm(middle - corner)
    assert np.allclose(rot[:2, 0], toward, atol=1e-9) and rot[2, 2] == pytest.approx(-1.0)
    finger = push[:3] + rot @ [x_off, 0.0, 0.0] - [0.0, 0.0, depth + PUSH_CLEARANCE_M]
    assert np.allclose(finger, [*corner, inputs["over_z"]], atol=1e-9)  # over the point, at the walls' top
    target = np.array(out["push_target"])
    assert np.allclose(target - push[:3], [*(0.08 * toward), 0.0], atol=1e-9)
    assert out["push_above"][2] == pytest.approx(push[2] + prim.params.above_m)


def test_the_look_after_a_push_goes_over_where_the_pressing_finger_left_the_object_once():
    """``pushed_to`` (the slide's end pose): the look is ``found`` at once, over the hook's pressing finger
    there, at the hand's yaw, without moving (a sweep's rows pushed a sponge 6.5 cm off a wall back against
    it, Dec. 25); it outputs the pose as ``pushed_seen``, and a look given the same pose as seen sweeps."""
    from services.executor.primitives.perception import HOOK_FINGER_M

    ex, prim, tick, inputs = _sweeping(lambda inputs: {"push_cornered": True})
    middle = (ex.lo + ex.hi) / 2
    corner = [ex.hi[0] + 0.02, ex.lo[1] - 0.03]
    ex.found = (np.array([*corner, inputs["floor_z"] + 0.03]), "a test contact")
    cornered = ex._result(tick).outputs
    end = (*cornered["push_target"], *cornered["push_approach"][3:])  # the slide ended at its target
    finger = np.array(end[:3]) + quat_to_rot(end[3:]) @ [HOOK_FINGER_M["barrett"][0], 0.0, 0.0]
    toward = (middle - corner) / np.linalg.norm(middle - corner)
    assert np.allclose(finger[:2], np.array(corner) + 0.08 * toward, atol=FELT_TOL_M)  # the push's length on

    _, after, tick, _ = _sweeping(lambda inputs: {"push_cornered": True, "pushed_to": end})
    after.initialise(tick)
    out = after.update(tick)
    assert out.event == "found" and after.exploration is None, out.message
    approach = np.array(out.outputs["approach"])
    assert np.allclose(approach[:2], np.clip(finger[:2], ex.lo, ex.hi), atol=FELT_TOL_M), (approach, finger)
    assert yaw_of(approach[3:]) == pytest.approx(ex.yaw, abs=1e-9)
    assert out.outputs["pushed_seen"] == pytest.approx(end)

    seen = out.outputs["pushed_seen"]
    _, again, tick, _ = _sweeping(lambda inputs: {"pushed_to": end, "pushed_seen": seen})
    assert again.initialise(tick) is not None and again.exploration is not None and again.outcome is None
    ex_out = again.update(tick)
    assert not hasattr(ex_out, "event")  # the first leg's commands: the descent into the box has begun


def test_a_landing_on_another_object_finds_it_at_the_fingertip_toward_its_felt_line():
    """Landing after a hop, a finger's distal link meets an object's top (over the bus a standing soup can
    and a duck's head met 19 landings of one look, each taken for the object passed by, and hopped over
    again: the look took the can last).  The wrist's line of action points toward the finger, though its
    length is off by centimetres: the felt point is that open fingertip (OPEN_FINGERTIPS_M), and an object
    there away from every failed place is found, not hopped over."""
    from services.executor.primitives.strategies import OPEN_FINGERTIPS_M

    ex, prim, tick, inputs = _sweeping()
    middle = (ex.lo + ex.hi) / 2
    high = np.array([middle[0], middle[1], inputs["floor_z"] + ex.tip + 0.09])
    ex.avoided = [(ex.lo[0], ex.rows[0], high[2])]
    ex._begin("land", _at(tick, high), (0.0, 0.0, -1.0), 0.1)
    rot = quat_to_rot(tick.arm.ee_pose[3:])
    thumb = rot @ np.array([*OPEN_FINGERTIPS_M["barrett"][2], ex.tip])  # f3, from the hand frame's origin
    # pushed up at twice the thumb's distance from the axis, along its direction: the line's length off
    pressed = _pressed_at(_at(tick, high), np.array([2 * thumb[0], 2 * thumb[1], thumb[2]]), (0.0, 0.0, 4.0))
    ex.child.start(pressed)
    from services.executor.primitive import Outcome

    ex._next(pressed, Outcome("contact", "a test landing", outputs={"sensor": "wrist"}))
    assert ex.leg == "retreat" and ex.found is not None, ex.leg
    point, what = ex.found
    tip = high[:2] + (rot @ np.array([*OPEN_FINGERTIPS_M["barrett"][2], 0.0]))[:2]
    assert np.allclose(point[:2], tip, atol=FELT_TOL_M), (point, tip)
    assert "landing" in what


def test_the_open_fingertips_table_is_where_the_models_put_the_distal_links():
    """OPEN_FINGERTIPS_M against the MJCF models, hand open (all joints 0): each distal link's centre in the
    hand frame, x and y, within FINGERTIP_TABLE_TOL_M."""
    from services.executor.primitives.strategies import OPEN_FINGERTIPS_M

    cell = InProcessCell("empty_box", seed=SEED)  # the torso: Barrett right, SDH2 left
    m, d = cell.world.model, cell.world.data
    for side, kind in (("right", "barrett"), ("left", "sdh2")):
        tick = cell.tick_of(side)
        assert not np.any(tick.hand.q), tick.hand.q
        p, rot = np.array(tick.arm.ee_pose[:3]), quat_to_rot(tick.arm.ee_pose[3:])
        links = sorted(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(m.ngeom)
                       if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "").startswith(f"{side}_f")
                       and "dist" in mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g))
        assert len(links) == len(OPEN_FINGERTIPS_M[kind]), links
        for name, want in zip(links, OPEN_FINGERTIPS_M[kind], strict=True):
            g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
            got = (rot.T @ (d.geom_xpos[g] - p))[:2]
            assert np.allclose(got, want, atol=FINGERTIP_TABLE_TOL_M), (name, got, want)


#: The table's tolerance against the models (m): a distal link is 1.4-1.6 cm thick.
FINGERTIP_TABLE_TOL_M = 0.002
