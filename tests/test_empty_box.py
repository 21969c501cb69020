"""Emptying a box (Sec. 3.4.3, Fig. 3.24, the 'vision' strategy): ``plans/empty_box.yaml`` walked in process.

The plan, its primitives and the real perception pipeline on the in-process world's rendered head camera
(``services.perception.local.LocalPerception``) run on the right arm (``torso/right``); only the test reads
the truth, to judge whether the box is empty.  The fast tests check what ``detect_objects`` adds for a box:
retries that differ, the approach whose open fingers fit inside the box, the fingertips over the walls.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import math

import mujoco
import numpy as np
import pytest

import services.sim  # noqa: F401  (MUJOCO_GL=egl before MuJoCo picks a backend)
from common import tasks
from common.geometry import down_rotation, quat_to_rot, rot_to_quat
from common.messages import DetectReply, ObjectCluster
from services.broker.runner import NodeResult, PlanRun
from services.executor import vocabulary
from services.executor.harness import InProcessCell
from services.executor.primitive import ParamError
from services.executor.primitives.perception import (
    ACROSS_SLIDE_M,
    ACROSS_TURN_RAD,
    AVOID_RADIUS_M,
    CARRY_BELOW_TOP_M,
    CLEAR_FIRST,
    CLOSE_ROOM_SLACK_M,
    CLOSE_SHIFT_GAP_M,
    FINGER_FACE_M,
    FINGERTIP_M,
    HOOK_FINGER_M,
    HOOK_OVER_TOP_M,
    MAX_SIDE_SHIFT_M,
    PINCH_FOOTPRINT_M,
    PINCH_MARGIN_M,
    PINCH_SPAN_M,
    PUSH_CLEARANCE_M,
    open_span_m,
    rect_gap,
)
from services.executor.queries import OffTick
from services.experiment.box_truth import box_judge
from services.hand.hands import KINDS
from services.perception.local import LocalPerception
from services.tools.box_inputs import BOX_INSET_M, box_inputs

SIDE = "right"
#: Seeds walked by the slow test: one walk of the 24 looks the plan allows takes 3 to 12 minutes of wall time
#: on two shared cores.  Seed 1 came nearest (4 of 5 out in 16 attempts, Dec. 2026).
SLOW_SEEDS = (1,)
#: Objects of the 5 the plan takes out on the seeds of SLOW_SEEDS at least.  Seed 1 took out 5, 3 and 5 in
#: three runs on Dec. 19 (4 on Dec. 13): a walk's random draws follow the snapshot stamps, which the
#: perception thread's timing moves, so one seed's runs differ.  The rate (9 of 10 seeds emptied in process,
#: Dec. 19) is the experiment's to measure (docs/results/README.md); this test checks the walk takes most
#: objects out.
MIN_REMOVED = 3
POSE_TOL_M = 1e-9


# ------------------------------------------------------------------ detect_objects in a box


class _Port(OffTick):
    """Answers every detect with ``reply`` (its stamp replaced by the next of ``stamps``)."""

    def __init__(self, reply: DetectReply, stamps=(1,)):
        super().__init__()
        self.reply, self.stamps = reply, list(stamps)

    def ask(self, key, request, reply_cls, timeout_s):
        f: concurrent.futures.Future = concurrent.futures.Future()
        stamp = self.stamps.pop(0) if len(self.stamps) > 1 else self.stamps[0]
        f.set_result(dataclasses.replace(self.reply, stamp_ns=stamp))
        return f


def _cluster(x: float, y: float, top: float, yaw: float = 0.0) -> ObjectCluster:
    poses = tuple((x, y, top, *rot_to_quat(down_rotation(a)).tolist()) for a in (yaw, yaw + math.pi / 2))
    return ObjectCluster(centroid=(x, y, top - 0.03), axes=tuple(np.eye(3).ravel().tolist()),
                         extent=(0.06, 0.06, 0.06), top_z=top, n_points=500, approaches=poses)


@pytest.fixture(scope="module")
def cell():
    return InProcessCell("empty")


def _detect(cell: InProcessCell, port, **values):
    emb = dataclasses.replace(cell.embodiment(SIDE), queries=port)
    return cell.run(SIDE, vocabulary.build(emb).registry.create("detect_objects", values, emb)).outcome


BOX = {"bounds_min": [0.365, -0.095, 0.74], "bounds_max": [0.635, 0.095, 1.06]}


def test_random_pick_draws_with_the_snapshot_stamp(cell):
    reply = DetectReply(stamp_ns=1, clusters=tuple(_cluster(0.45 + 0.03 * i, 0.0, 0.82) for i in range(5)))
    stamps = [1_000_000 * k for k in range(1, 9)]

    def picks():
        return [_detect(cell, _Port(reply, [s]), pick="random", seed=3, **BOX).outputs["centroid"]
                for s in stamps]

    first = picks()
    assert len(set(first)) > 1, "a retry (a later snapshot) never chose another object"
    assert picks() == first  # the same seed and stamps: the same run


@pytest.mark.parametrize("x, y, along", [(0.61, 0.0, "y"), (0.5, -0.08, "x"), (0.39, 0.02, "y")])
def test_near_a_wall_the_fingers_open_along_it(cell, x, y, along):
    reply = DetectReply(stamp_ns=1, clusters=(_cluster(x, y, 0.82),))
    for pick in ("random", "nearest"):
        for seed in range(3):
            out = _detect(cell, _Port(reply), pick=pick, seed=seed, **BOX)
            hand_x = quat_to_rot(out.outputs["approach"][3:])[:, 0]
            assert abs(hand_x["xy".index(along)]) == pytest.approx(1.0, abs=1e-6), (pick, seed, hand_x)


def _room(point, axis) -> float:
    """Room (m) from ``point`` (2,) to the edge of BOX's xy along ``axis`` (2,), both ways."""
    lo, hi = np.array(BOX["bounds_min"][:2]), np.array(BOX["bounds_max"][:2])
    p = np.asarray(point, dtype=float)
    return min((np.where(d > 0, hi, lo)[i] - p[i]) / d[i] for d in (axis, -axis) for i in range(2)
               if abs(d[i]) > 1e-9)


def test_in_a_corner_the_approach_turns_to_the_most_room(cell):
    # both of the object's approaches diagonal, neither with room along its hand x: the hand turns
    reply = DetectReply(stamp_ns=1, clusters=(_cluster(0.435, -0.073, 0.84, yaw=math.radians(-43)),))
    out = _detect(cell, _Port(reply), pick="random", **BOX)
    approach = out.outputs["approach"]
    hand_x, hand_y = quat_to_rot(approach[3:])[:2, 0], quat_to_rot(approach[3:])[:2, 1]
    assert _room(approach[:2], hand_x) >= 0.06  # the finger_room_m default: now it fits
    # and moved along its hand y only, off the wall there, for the fingers standing off that axis
    moved = np.subtract(approach[:2], (0.435, -0.073))
    assert abs(float(moved @ hand_x)) < POSE_TOL_M and 0 < np.linalg.norm(moved) <= MAX_SIDE_SHIFT_M
    assert _room(approach[:2], hand_y) >= 0.04 - POSE_TOL_M  # finger_room_y_m's default


def test_an_elongated_object_by_a_wall_is_approached_along_it_moved_off_the_wall_on_its_hand_y(cell):
    """A toy hammer lying by the +y wall, its length along x: no room to close across it, the fingers close
    along it, the hand moved along its y (toward the middle) to keep f1 and f2 off the wall; in the middle,
    across it, not moved."""
    def hammer(y):
        c = dataclasses.replace(_cluster(0.5, y, 0.785, yaw=math.pi / 2), extent=(0.12, 0.07, 0.024))
        return DetectReply(stamp_ns=1, clusters=(c,))

    for seed in range(3):
        out = _detect(cell, _Port(hammer(0.065)), pick="random", seed=seed, **BOX).outputs["approach"]
        assert abs(quat_to_rot(out[3:])[0, 0]) == pytest.approx(1.0, abs=1e-6)  # along it (x)
        assert out[:2] == pytest.approx([0.5, BOX["bounds_max"][1] - 0.04], abs=POSE_TOL_M)
        out = _detect(cell, _Port(hammer(0.0)), pick="nearest", seed=seed, **BOX).outputs["approach"]
        assert abs(quat_to_rot(out[3:])[1, 0]) == pytest.approx(1.0, abs=1e-6)  # across it (y)
        assert out[:2] == pytest.approx([0.5, 0.0], abs=POSE_TOL_M)
        out = _detect(cell, _Port(hammer(0.0)), pick="random", seed=seed, **BOX).outputs["approach"]
        assert abs(quat_to_rot(out[3:])[1, 0]) >= math.cos(ACROSS_TURN_RAD) - 1e-9  # across it, or nearly
        assert abs(out[0] - 0.5) <= ACROSS_SLIDE_M + POSE_TOL_M
        assert out[1] == pytest.approx(0.0, abs=POSE_TOL_M)
    # a ball by the wall merged with an object beside it: approached over its top, off the footprint centre;
    # the footprint is not the ball's, nor are its axes: the hand is not moved off it along its x, and its
    # retries (later snapshots) turn it to any yaw with the fingers' room
    merged = dataclasses.replace(hammer(0.065).clusters[0], centroid=(0.5, 0.03, 0.76))
    reply = DetectReply(stamp_ns=1, clusters=(merged,))
    outs = [_detect(cell, _Port(reply, [k]), pick="random", **BOX).outputs["approach"] for k in range(1, 13)]
    for out in outs:
        hand_x = quat_to_rot(out[3:])[:2, 0]
        assert _room(out[:2], hand_x) >= 0.06 - POSE_TOL_M  # finger_room_m's default
        moved = np.subtract(out[:2], (0.5, 0.065))  # only along its hand y, for f1 and f2
        assert abs(float(moved @ hand_x)) < POSE_TOL_M
        assert np.linalg.norm(moved) <= MAX_SIDE_SHIFT_M + POSE_TOL_M
    assert len({round(float(quat_to_rot(o[3:])[0, 0]), 6) for o in outs}) >= 2
    # ... and in the middle, its retries draw perception's approaches and the turns between them
    merged = dataclasses.replace(hammer(0.0).clusters[0], centroid=(0.5, -0.03, 0.76))
    reply = DetectReply(stamp_ns=1, clusters=(merged,))
    yaws = {round(abs(quat_to_rot(_detect(cell, _Port(reply, [k]), pick="random", **BOX)
                                  .outputs["approach"][3:])[0, 0]), 6) for k in range(1, 25)}
    assert {0.0, 1.0} <= yaws and len(yaws) >= 4, yaws


def test_retries_of_merged_objects_turn_the_hand_to_every_yaw_with_room(cell):
    """Over the top of merged objects the footprint's axes are not the top object's: a random pick's retries
    draw the hand's yaw from every turn (ROOM_YAW_STEPS) that leaves the fingers their room, not only
    perception's two (a duck leaning on the toy hammer took the same approach 9 times, Dec. 2026)."""
    c = _cluster(0.47, -0.05, 0.86, yaw=math.radians(-38))
    merged = dataclasses.replace(c, centroid=(0.45, 0.0, 0.79), extent=(0.2, 0.107, 0.046))
    reply = DetectReply(stamp_ns=1, clusters=(merged,))
    outs = [_detect(cell, _Port(reply, [k]), pick="random", **BOX).outputs["approach"] for k in range(1, 25)]
    yaws = {round(math.degrees(math.atan2(*quat_to_rot(o[3:])[1::-1, 0])) % 180.0, 3) for o in outs}
    assert len(yaws) >= 3, yaws
    for o in outs:
        assert _room(o[:2], quat_to_rot(o[3:])[:2, 0]) >= 0.06 - POSE_TOL_M


def test_a_flat_object_near_a_wall_is_still_closed_across_moved_off_the_wall_on_its_hand_x(cell):
    """A sponge (9 x 6 cm) lying 4.3 cm from the region's +y edge, its length along x: along its length the
    fingertips land on its top and close over it (8 times in one run, Dec. 2026); across it the open fingers
    lack 1.7 cm of finger_room_m, so the hand moves off the wall along its x as far as the sponge stays
    between the fingers (CLOSE_SHIFT_GAP_M from their inner faces)."""
    width = 0.061
    sponge = dataclasses.replace(_cluster(0.5, 0.052, 0.78, yaw=math.pi / 2), extent=(0.091, width, 0.028))
    shift = 0.06 - FINGER_FACE_M - width / 2 - CLOSE_SHIFT_GAP_M  # finger_room_m's default
    reply = DetectReply(stamp_ns=1, clusters=(sponge,))
    out = _detect(cell, _Port(reply), pick="nearest", **BOX).outputs["approach"]
    assert abs(quat_to_rot(out[3:])[1, 0]) == pytest.approx(1.0, abs=1e-6)  # across it (y)
    assert out[:2] == pytest.approx([0.5, 0.052 - shift], abs=POSE_TOL_M)
    for k in range(1, 13):  # a random pick's retries: its variants, all across it with the room
        out = _detect(cell, _Port(reply, [k]), pick="random", **BOX).outputs["approach"]
        hand_x = quat_to_rot(out[3:])[:2, 0]
        assert abs(hand_x[1]) >= math.cos(ACROSS_TURN_RAD) - 1e-9, k
        assert _room(out[:2], hand_x) >= 0.06 - CLOSE_ROOM_SLACK_M - POSE_TOL_M, k


def test_retries_of_an_elongated_object_vary_the_grasp_across_it(cell):
    """A still world repeats a failed grasp exactly (a toy hammer by a wall, the same approach 10 times, Dec.
    2026): a random pick's retries draw the approach across it, or it moved ACROSS_SLIDE_M along the object,
    or turned ACROSS_TURN_RAD; another pick keeps the one across it."""
    hammer = dataclasses.replace(_cluster(0.5, 0.0, 0.785, yaw=math.pi / 2), extent=(0.12, 0.07, 0.024))
    reply = DetectReply(stamp_ns=1, clusters=(hammer,))
    outs = {tuple(np.round(_detect(cell, _Port(reply, [k]), pick="random", **BOX).outputs["approach"], 9))
            for k in range(1, 25)}
    assert len(outs) == 5, outs  # perception's across, two moves, two turns
    base = _detect(cell, _Port(reply, [7]), pick="nearest", **BOX).outputs["approach"]
    assert [_detect(cell, _Port(reply, [k]), pick="nearest", **BOX).outputs["approach"] for k in (1, 2)] == \
        [base, base]


def test_the_fingers_off_the_hand_x_are_kept_off_the_walls(cell):
    """Approaches 3 cm from a wall met a contact 2 cm down, at its top (Dec. 2026): the hand moves along its
    y, up to MAX_SIDE_SHIFT_M, for finger_room_y_m; farther than that, it stays."""
    for y, expected in ((0.07, 0.055), (0.09, 0.09)):
        reply = DetectReply(stamp_ns=1, clusters=(_cluster(0.5, y, 0.8, yaw=0.0),))
        for seed in range(4):
            out = _detect(cell, _Port(reply), pick="random", seed=seed, **BOX).outputs["approach"]
            hand_x = quat_to_rot(out[3:])[:2, 0]
            assert abs(hand_x[0]) == pytest.approx(1.0, abs=1e-6)  # along the wall (its room)
            assert out[:2] == pytest.approx([0.5, expected], abs=POSE_TOL_M), (y, seed)
    reply = DetectReply(stamp_ns=1, clusters=(_cluster(0.5, 0.0, 0.8, yaw=0.0),))
    for seed in range(4):  # in the middle, either yaw, not moved
        out = _detect(cell, _Port(reply), pick="random", seed=seed, **BOX).outputs["approach"]
        assert out[:2] == pytest.approx([0.5, 0.0], abs=POSE_TOL_M)


#: The open fingers' least gap to a wall's inner face an approach in a corner keeps, m (the region stands
#: BOX_INSET_M inside the walls; FOOTPRINT_SLACK_M of it may go where nothing has the room).
WALL_GAP_M = 0.005
#: The fingers' links read from the model differ from the model file's numbers by this much, m.
GEOM_TOL_M = 1e-6


def _finger_rects(cell: InProcessCell, links=("prox", "dist")) -> list[tuple[float, float, float, float]]:
    """The open right hand's fingers seen from above, from the model: (x_min, x_max, y_min, y_max) of each
    finger's ``links`` in the hand frame, m (the hand as the cell's data has it: its open start pose)."""
    m, d = cell.world.model, cell.world.data
    frame = m.site("right_hand_frame").id
    rot, origin = d.site_xmat[frame].reshape(3, 3), d.site_xpos[frame]
    rects = []
    for f in ("f1", "f2", "f3"):
        xs, ys = [], []
        for link in links:
            g = m.geom(f"right_{f}_{link}_geom").id
            centre = (d.geom_xpos[g] - origin) @ rot
            half = np.abs(rot.T @ d.geom_xmat[g].reshape(3, 3)) @ m.geom_size[g]  # box half sizes, hand frame
            xs += [centre[0] - half[0], centre[0] + half[0]]
            ys += [centre[1] - half[1], centre[1] + half[1]]
        rects.append((min(xs), max(xs), min(ys), max(ys)))
    return rects


def _wall_gap(rects, approach) -> float:
    """The least gap (m) from the open fingers at ``approach`` to the inner faces of BOX's walls (BOX_INSET_M
    outside its region); negative: a finger over a wall."""
    xy = _finger_corners(rects, approach)
    lo = np.array(BOX["bounds_min"][:2]) - BOX_INSET_M
    hi = np.array(BOX["bounds_max"][:2]) + BOX_INSET_M
    return float(min((xy - lo).min(), (hi - xy).min()))


def test_in_a_corner_no_finger_is_put_over_a_wall(cell):
    """A tennis ball 1.7 cm from the +y wall and 3 cm from the -x wall (seed 5): no approach has the fingers'
    room; the turn with the most room along the hand x alone (30 deg) put F2, 2.5 cm off that axis, onto the
    wall's top, and every retry took it (7 grasps met nothing in a run, Dec. 2026).  Whether alone or the
    top of merged objects, each approach keeps every open finger WALL_GAP_M off the walls, and a random
    pick's retries do not all take the same."""
    rects = _finger_rects(cell)
    ball = dataclasses.replace(_cluster(0.414, 0.06, 0.842, yaw=math.radians(30)),
                               extent=(0.065, 0.065, 0.031))
    merged = dataclasses.replace(ball, centroid=(0.466, 0.047, 0.797), extent=(0.188, 0.085, 0.044))
    for c in (ball, merged):
        reply = DetectReply(stamp_ns=1, clusters=(c,))
        outs = [_detect(cell, _Port(reply, [k]), pick="random", **BOX).outputs["approach"]
                for k in range(1, 13)]
        outs.append(_detect(cell, _Port(reply), pick="nearest", **BOX).outputs["approach"])
        for out in outs:
            assert _wall_gap(rects, out) >= WALL_GAP_M - GEOM_TOL_M, (c.centroid, out)
            assert math.dist(out[:2], (0.414, 0.06)) <= MAX_SIDE_SHIFT_M + POSE_TOL_M  # still over the ball
        assert len({tuple(np.round(o, 9)) for o in outs[:-1]}) >= 2


def test_retries_over_a_flat_object_by_a_wall_slide_along_it(cell):
    """A toy hammer lying with its head 1 cm from the -x wall, its length along x, seen as the top of merged
    objects (perception's approach 1.3 cm off its footprint centre): no approach has the fingers' room, and
    the clearest turn alone was taken 6 times running, a fingertip landing on the head each time (seed 0,
    Dec. 2026).  A random pick's retries also slide ACROSS_SLIDE_M along it (toward the handle, off the
    wall), every one still keeping the fingers off the walls."""
    rects = _finger_rects(cell)
    centre = np.array([0.391, 0.047])
    hammer = dataclasses.replace(_cluster(centre[0] + 0.013, centre[1], 0.785, yaw=math.pi / 2),
                                 centroid=(*centre, 0.776), extent=(0.107, 0.071, 0.02))
    reply = DetectReply(stamp_ns=1, clusters=(hammer,))
    outs = [_detect(cell, _Port(reply, [k]), pick="random", **BOX).outputs["approach"] for k in range(1, 17)]
    for out in outs:
        assert _wall_gap(rects, out) >= WALL_GAP_M - GEOM_TOL_M, out
        assert abs(out[1] - centre[1]) <= MAX_SIDE_SHIFT_M + POSE_TOL_M  # still over the hammer
    slid = [o for o in outs if o[0] - (centre[0] + 0.013) >= ACROSS_SLIDE_M - 0.01]
    assert slid and len(slid) < len(outs), [np.round(o[:2], 3) for o in outs]
    # the other picks take the clearest turn, not slid
    nearest = _detect(cell, _Port(reply), pick="nearest", **BOX).outputs["approach"]
    assert nearest[0] - (centre[0] + 0.013) < ACROSS_SLIDE_M - 0.01


def _pinch_rects() -> list[tuple[float, float, float, float]]:
    """:func:`_finger_rects` of the right hand in the pinch preshape (the hand driver's spread, set on a cell
    of its own), proximal links only (the fingertips stand inside them)."""
    cell = InProcessCell("empty")
    m, d = cell.world.model, cell.world.data
    spread = KINDS["barrett"].preshapes["pinch"].spread_rad
    for name in ("right_hand_spread", "right_hand_spread_f2"):
        d.qpos[m.jnt_qposadr[m.joint(name).id]] = spread
    mujoco.mj_forward(m, d)
    return _finger_rects(cell, ("prox",))


def test_the_pinch_footprint_and_span_are_the_models():
    rects = _pinch_rects()
    np.testing.assert_allclose(np.array(rects), np.array(PINCH_FOOTPRINT_M["barrett"]), atol=1.5e-3)
    assert rects[0][2] - rects[1][3] == pytest.approx(PINCH_SPAN_M["barrett"], abs=1e-3)  # F1 to F2, inside


def test_a_flat_object_against_a_wall_is_pinched_along_its_length(cell):
    """A sponge (9 x 6 cm) 5 mm from the +y wall, its length along it: across it no finger fits between it and
    the wall, along it the default preshape's fingertips (8.2 cm apart) land on its top (3 grasps of 3 in
    process, Dec. 2026).  The pinch (13.2 cm) takes it along its length, F3 on the side away from the wall;
    every open finger clears the sponge and the walls.  One longer than the pinch's span is not pinched."""
    width, length = 0.06, 0.09
    sponge = dataclasses.replace(_cluster(0.5, 0.075, 0.79, yaw=math.pi / 2), extent=(length, width, 0.025))
    out = _detect(cell, _Port(DetectReply(stamp_ns=1, clusters=(sponge,))), pick="random", **BOX).outputs
    assert out["preshape"] == "pinch"
    rot = quat_to_rot(out["approach"][3:])
    assert abs(rot[0, 1]) == pytest.approx(1.0, abs=1e-6)  # hand y along the sponge (base x)
    assert rot[1, 0] == pytest.approx(1.0, abs=1e-6)  # hand x toward the wall: F3 (at -x) away from it
    assert out["approach"][:2] == pytest.approx([0.5, 0.075], abs=POSE_TOL_M)
    rects = [tuple(r) for r in PINCH_FOOTPRINT_M["barrett"]]
    corners = _finger_corners(rects, out["approach"])
    outside = np.abs(corners - [0.5, 0.075]) - [length / 2, width / 2]
    assert np.all(outside.max(axis=1) > 0.005), corners  # each finger corner off the sponge's footprint
    assert _wall_gap(rects, out["approach"]) > 0.0
    too_long = PINCH_SPAN_M["barrett"] - 2 * PINCH_MARGIN_M + 0.005
    long = dataclasses.replace(sponge, extent=(too_long, width, 0.025))
    out = _detect(cell, _Port(DetectReply(stamp_ns=1, clusters=(long,))), pick="random", **BOX).outputs
    assert out["preshape"] == "default"
    # on an open table the default preshape closes across it, as before
    free = dataclasses.replace(sponge, centroid=(0.5, 0.0, 0.765),
                               approaches=tuple((0.5, 0.0, *a[2:]) for a in sponge.approaches))
    assert _detect(cell, _Port(DetectReply(stamp_ns=1, clusters=(free,))), pick="random",
                   **BOX).outputs["preshape"] == "default"


def test_a_ball_in_a_corner_is_pushed_out_before_a_grasp(cell):
    """A tennis ball 9 mm from the +x wall and 17 mm from the +y one (as perception saw it over the bus, Dec.
    2026: 16 grasps of 16 brought F3 down on a wall's top).  No approach keeps the open fingers off the walls,
    so with ``push_cornered`` the look says ``cornered``: the hook's finger over the ball's top, the hand's x
    toward the region's middle, and the target ``push_m`` further that way; the grasp's approach is there too.
    Without ``push_cornered``, with another object in the box, and for the same ball in the middle, the look
    says ``found``."""
    ball = dataclasses.replace(_cluster(0.608, 0.06, 0.827, yaw=0.3), extent=(0.063, 0.061, 0.03))
    reply = DetectReply(stamp_ns=1, clusters=(ball,))
    out = _detect(cell, _Port(reply), pick="random", push_cornered=True, push_m=0.08, **BOX)
    assert out.event == "cornered", out.message
    o = out.outputs
    middle = np.array([(BOX["bounds_min"][i] + BOX["bounds_max"][i]) / 2 for i in range(2)])
    d = (middle - [0.608, 0.06]) / np.linalg.norm(middle - [0.608, 0.06])
    rot = quat_to_rot(o["push_approach"][3:])
    assert rot[:2, 0] == pytest.approx(d, abs=1e-9) and rot[2, 2] == pytest.approx(-1.0)
    x_off, depth = HOOK_FINGER_M["barrett"]
    tip = np.array(o["push_approach"][:3]) + rot @ [x_off, 0.0, 0.0] - [0.0, 0.0, depth]
    assert tip == pytest.approx([0.608, 0.06, 0.827 + PUSH_CLEARANCE_M], abs=1e-9)
    travel = np.subtract(o["push_target"], o["push_approach"][:3])
    assert travel == pytest.approx([*(0.08 * d), 0.0], abs=1e-9)
    assert o["push_above"][2] - o["push_approach"][2] == pytest.approx(0.08)
    assert len(o["approach"]) == 7 and o["preshape"] == "default"
    assert _detect(cell, _Port(reply), pick="random", **BOX).event == "found"
    free = dataclasses.replace(ball, centroid=(0.5, 0.0, 0.797),
                               approaches=tuple((0.5, 0.0, *a[2:]) for a in ball.approaches))
    assert _detect(cell, _Port(DetectReply(stamp_ns=1, clusters=(free,))), pick="random", push_cornered=True,
                   **BOX).event == "found"


def test_a_cornered_object_is_pushed_only_along_a_clear_path(cell):
    """The cornered ball of the test above with another object in the box.  The push goes toward the middle
    when its path keeps OTHERS_GAP_M from the other's footprint: the ball's own footprint swept ``push_m``
    (a push with no such check shoved the object into the others, the hand stuck at 124 N, over the bus,
    Dec. 2026), and the hook's curled fingers swept as far, over objects lower than the ball's top plus
    HOOK_OVER_TOP_M.  With no room for any grasp, every look pushes; an object with room is taken first."""
    ball = dataclasses.replace(_cluster(0.608, 0.06, 0.827, yaw=0.3), extent=(0.063, 0.061, 0.03))

    def events(other, **kw):
        reply = DetectReply(stamp_ns=1, clusters=(ball, other))
        kw.setdefault("push_min_m", kw.get("push_m", 0.08))  # one length: the shorter push is tested below
        outs = [_detect(cell, _Port(reply, [k]), pick="random", push_cornered=True, clear_first=1.0,
                        **{**BOX, **kw}) for k in range(1, 9)]
        return {(o.event, tuple(np.round(o.outputs["centroid"][:2], 3).tolist())) for o in outs}

    # another in the opposite corner, on the line of the ball's push: its own push comes toward the ball.
    # Along that line the ball's swept footprint stays 0.17 m - push_m from it, the curled fingers' sweep
    # 0.10 m - push_m (both less OTHERS_GAP_M)
    ball_pushed, other_pushed = ("cornered", (0.608, 0.06)), ("cornered", (0.4, -0.065))
    low = _cluster(0.4, -0.065, 0.8)  # lower than the ball's top: the curled fingers pass over it
    assert events(low, push_m=0.08) == {ball_pushed, other_pushed}  # both paths clear: the draw decides
    assert events(low, push_m=0.12) == {ball_pushed}  # the ball is too tall for the other's push
    tall = dataclasses.replace(low, top_z=0.827 + HOOK_OVER_TOP_M["barrett"] + 0.01)
    assert events(tall, push_m=0.12) == {other_pushed}
    # longer, either object would be shoved into the other: no push, a grasp (with no room: the first drawn)
    assert {e for e, _ in events(low, push_m=0.2)} == {"found"}
    roomy = _cluster(0.5, -0.01, 0.8)  # in the middle: its grasp has room, taken before any push
    assert events(roomy) == {("found", (0.5, -0.01))}


def _flat(x: float, y: float, top: float, yaw: float, length: float, width: float) -> ObjectCluster:
    """A flat object's cluster (a sponge), its long side at ``yaw`` (rad), as perception gives it: the
    eigenvectors as the footprint's axes, approaches across and along it."""
    c, s = math.cos(yaw), math.sin(yaw)
    axes = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return dataclasses.replace(_cluster(x, y, top, yaw=yaw + math.pi / 2), axes=tuple(axes.ravel().tolist()),
                               extent=(length, width, 0.025))


def test_a_cornered_ball_pushes_a_flat_neighbour_ahead_of_it(cell):
    """The jam of run 03 over the bus (Dec. 2026), as perception saw it: a tennis ball in the -x,-y corner and
    a sponge 9.1 x 6.2 cm beside it, its long side at -28 deg, 7 mm off.  Every grasp of the sponge put F3 on
    the ball, every grasp of the ball a finger on a wall, and the ball's push toward the middle met the
    sponge: 24 looks, 3 of 5 out.  The sponge is flat beside the ball (its top CARRY_BELOW_TOP_M under the
    ball's at least), and its own sweep is clear: every look pushes the ball, the sponge carried ahead.  A
    neighbour as tall, one whose sweep meets a third object, or one pushed into a wall, is not carried."""
    ball = dataclasses.replace(_cluster(0.387, -0.067, 0.827), extent=(0.063, 0.061, 0.03))
    sponge = _flat(0.418, -0.004, 0.79, math.radians(-28.0), 0.091, 0.062)

    def events(*others, push_m=0.08):
        reply = DetectReply(stamp_ns=1, clusters=(ball, *others))
        outs = [_detect(cell, _Port(reply, [k]), pick="random", push_cornered=True, clear_first=1.0,
                        push_m=push_m, push_min_m=push_m, **BOX) for k in range(1, 7)]
        return {(o.event, tuple(np.round(o.outputs["centroid"][:2], 3).tolist())) for o in outs}

    assert events(sponge) == {("cornered", (0.387, -0.067))}
    tall = dataclasses.replace(sponge, top_z=0.827 - CARRY_BELOW_TOP_M + 0.005)
    assert {e for e, _ in events(tall)} == {"found"}
    beyond = _cluster(0.5, 0.07, 0.8)  # where the sponge would be shoved to
    assert "cornered" not in {e for e, _ in events(sponge, beyond)}
    # pushed 20 cm, the sponge would be shoved past the +y wall (8 cm: its far corner 1 cm inside the region)
    assert "cornered" not in {e for e, _ in events(sponge, push_m=0.2)}


def test_a_push_not_clear_at_its_length_is_tried_shorter(cell):
    """The same jam over the bus on d7fd7a0 (Dec. 22) with a third object left, a flat one 12 x 6.6 cm by the
    +y wall (0.574, 0.077): the ball's push carrying the sponge 8 cm would shove the sponge into it, so the
    look said ``found`` and 20 grasps of the ball and the sponge closed on nothing.  Not clear at ``push_m``,
    the push is tried ``push_min_m`` long: the ball pushed 4 cm, the sponge carried.  With no shorter length
    (``push_min_m`` as long), or a third object the shorter push meets too, no push."""
    ball = dataclasses.replace(_cluster(0.387, -0.067, 0.827), extent=(0.063, 0.061, 0.03))
    sponge = _flat(0.416, -0.006, 0.79, math.radians(-28.0), 0.091, 0.062)
    third = _flat(0.574, 0.077, 0.83, 0.0, 0.12, 0.066)

    def outs(*others, **kw):
        reply = DetectReply(stamp_ns=1, clusters=(ball, sponge, *others))
        return [_detect(cell, _Port(reply, [k]), pick="random", push_cornered=True, clear_first=1.0,
                        **{**BOX, **kw}) for k in range(1, 7)]

    pushed = [o for o in outs(third, push_m=0.08, push_min_m=0.04) if o.event == "cornered"]
    balls = [o for o in pushed if np.allclose(o.outputs["centroid"][:2], (0.387, -0.067))]
    assert balls, "the ball in the corner was never pushed"
    for o in balls:
        travel = np.subtract(o.outputs["push_target"][:2], o.outputs["push_approach"][:2])
        assert np.linalg.norm(travel) == pytest.approx(0.04, abs=POSE_TOL_M)
        assert "0.04 m" in o.message
    assert "cornered" not in {o.event for o in outs(third, push_m=0.08, push_min_m=0.08)}
    # at the sponge's middle 4.5 cm along the push: met by the sponge's 4 cm sweep, and by the 8 cm one
    near = _flat(0.416 + 0.861 * 0.095, -0.006 + 0.51 * 0.095, 0.83, 0.0, 0.05, 0.05)
    assert all(not np.allclose(o.outputs["centroid"][:2], (0.387, -0.067))
               for o in outs(near, push_m=0.08, push_min_m=0.04) if o.event == "cornered")


def test_rect_gap_is_the_separation_of_two_footprints():
    square = (np.zeros(2), np.eye(2), np.array([0.5, 0.5]))
    assert rect_gap(square, (np.array([2.0, 0.0]), np.eye(2), np.array([0.5, 0.5]))) == pytest.approx(1.0)
    assert rect_gap(square, (np.array([0.5, 0.5]), np.eye(2), np.array([0.5, 0.5]))) == pytest.approx(-0.5)
    turned = np.array([[1.0, -1.0], [1.0, 1.0]]) / math.sqrt(2)  # a diamond beside the square's corner
    gap = rect_gap(square, (np.array([1.5, 1.5]), turned, np.array([0.5, 0.5])))
    assert gap == pytest.approx(math.sqrt(2) * 1.5 - 0.5 - math.sqrt(2) / 2)  # along the diagonal



def test_an_object_too_long_to_close_along_by_a_wall_is_pushed_off_it(cell):
    """The toy hammer by the +y wall, its length (12 cm) along it: no room across it, too long for the pinch,
    and along it longer than the open hand's span (8.2 cm; over the bus 16 grasps of 16 closed on nothing,
    Dec. 2026).  With ``push_cornered`` the look says ``cornered``, the push toward the middle (away from the
    wall); in the middle the hammer is taken across, ``found``.  With another object in the box, the approach
    along its length counts as one with no room."""
    def hammer(y):
        c = dataclasses.replace(_cluster(0.5, y, 0.785, yaw=math.pi / 2), extent=(0.12, 0.07, 0.024))
        return DetectReply(stamp_ns=1, clusters=(c,))

    assert open_span_m("barrett") == pytest.approx(0.082)
    for seed in range(3):
        out = _detect(cell, _Port(hammer(0.065)), pick="random", seed=seed, push_cornered=True, **BOX)
        assert out.event == "cornered", out.message
        d = np.subtract(out.outputs["push_target"], out.outputs["push_approach"][:3])
        assert d[1] < -0.07 and abs(d[0]) < 0.01  # toward the middle: off the +y wall
        assert _detect(cell, _Port(hammer(0.0)), pick="random", seed=seed, push_cornered=True,
                       **BOX).event == "found"
    # with a ball in a -y corner (no room for it either, off the hammer's path), the approach along the
    # hammer's length counts as no room: every look pushes the hammer or the ball, none grasps
    ball = dataclasses.replace(_cluster(0.4, -0.065, 0.8), extent=(0.063, 0.061, 0.03))
    two = DetectReply(stamp_ns=1, clusters=(hammer(0.065).clusters[0], ball))
    outs = [_detect(cell, _Port(two, [k]), pick="random", push_cornered=True, clear_first=1.0, **BOX)
            for k in range(1, 9)]
    assert {o.event for o in outs} == {"cornered"}
    assert any(o.outputs["centroid"][1] > 0.0 for o in outs)  # the hammer pushed on some looks


def _finger_corners(rects, approach) -> np.ndarray:
    """(12, 2) m: the corners of the open fingers (``rects``, hand frame) at ``approach``, base xy."""
    rot = quat_to_rot(approach[3:])[:2, :2]
    corners = np.array([(x, y) for x0, x1, y0, y1 in rects for x in (x0, x1) for y in (y0, y1)])
    return np.asarray(approach[:2]) + corners @ rot.T


def test_the_fingers_come_down_beside_the_other_objects_not_on_them(cell):
    """A sponge (9.4 x 6.4 cm, 2.1 cm of it seen) 3 mm from a tennis ball (seed 6): across the sponge, as
    perception's first approach turns the hand, F1 came down on the ball and stopped the hand 3 cm over the
    sponge, which the fingers then closed over (4 grasps in a run, Dec. 2026); no grasp of the sponge keeps
    its fingers off the ball.  A random pick takes the ball then, approached with the fingers off the
    sponge; the sponge waits until the ball is out."""
    rects = _finger_rects(cell)
    ball_xy, ball_r = np.array([0.441, 0.057]), 0.0325
    ball = dataclasses.replace(_cluster(*ball_xy, 0.842), extent=(2 * ball_r, 2 * ball_r, 0.031))
    sponge_xy, sponge_half = np.array([0.413, -0.011]), np.array([0.047, 0.032])
    sponge = dataclasses.replace(_cluster(*sponge_xy, 0.779, yaw=math.radians(82)),
                                 extent=(*(2 * sponge_half), 0.021), n_points=400)
    reply = DetectReply(stamp_ns=1, clusters=(ball, sponge))
    for k in range(1, 25):  # every look preferring room
        out = _detect(cell, _Port(reply, [k]), pick="random", clear_first=1.0, **BOX).outputs
        corners = _finger_corners(rects, out["approach"])
        assert out["centroid"][:2] == pytest.approx(ball_xy), k
        outside = np.abs(corners - sponge_xy) - sponge_half  # > 0 on some axis: off the sponge's footprint
        assert np.all(outside.max(axis=1) >= 0.0), (k, out["approach"])
        assert _wall_gap(rects, out["approach"]) >= WALL_GAP_M - GEOM_TOL_M, k
    # alone, the sponge is taken
    alone = _detect(cell, _Port(DetectReply(stamp_ns=1, clusters=(sponge,))), pick="random", **BOX).outputs
    assert alone["centroid"][:2] == pytest.approx(sponge_xy)
    # by default a quarter of the looks take the first drawn, room or not: the sponge now and then (the one
    # object with room took 21 looks in a row, seed 7), the ball still mostly
    picks = [_detect(cell, _Port(reply, [k]), pick="random", **BOX).outputs["centroid"][:2]
             for k in range(1, 41)]
    on_sponge = sum(c == pytest.approx(sponge_xy) for c in picks)
    assert 1 <= on_sponge <= 40 * (1 - CLEAR_FIRST), on_sponge


def test_the_object_where_the_last_grasp_failed_is_taken_last(cell):
    """``avoid_position`` (the plan: where the back-off out of the failed grasp began): a still world gives
    the same grasp the same failure (one object missed 16 looks running with three others in the box, over
    the bus, Dec. 2026).  Any other object goes first, room or not; the avoided one still when it is the
    only one."""
    left, right = _cluster(0.43, 0.0, 0.82), _cluster(0.57, 0.0, 0.82)
    reply = DetectReply(stamp_ns=1, clusters=(left, right))
    missed = (0.575, 0.02, 0.98)  # the hand over it, moved 2 cm by the alignment: within AVOID_RADIUS_M
    for k in range(1, 25):
        for clear_first in (1.0, 0.0):  # preferring room, and taking the first drawn
            out = _detect(cell, _Port(reply, [k]), pick="random", clear_first=clear_first,
                          avoid_position=missed, **BOX).outputs
            assert out["centroid"][:2] == pytest.approx(left.centroid[:2]), (k, clear_first)
    def drawn(**values) -> list:
        return [_detect(cell, _Port(reply, [k]), pick="random", **values, **BOX).outputs["centroid"][:2]
                for k in range(1, 25)]

    assert any(c == pytest.approx(right.centroid[:2]) for c in drawn())  # without it, both are drawn
    far = (0.575, 0.02 + AVOID_RADIUS_M, 0.98)
    assert any(c == pytest.approx(right.centroid[:2]) for c in drawn(avoid_position=far))  # out of its radius
    alone = _detect(cell, _Port(DetectReply(stamp_ns=1, clusters=(right,))), pick="random",
                    avoid_position=missed, **BOX)
    assert alone.event == "found" and alone.outputs["centroid"][:2] == pytest.approx(right.centroid[:2])
    # the look passes the places on (its `avoided`, the next look's avoid_earlier): the latest AVOID_MEMORY,
    # a place near a later one counted once
    out = _detect(cell, _Port(reply), pick="random", avoid_position=missed, avoid_earlier=[far],
                  **BOX).outputs
    assert out["centroid"][:2] == pytest.approx(left.centroid[:2])
    assert out["avoided"] == [pytest.approx(far), pytest.approx(missed)]
    again = (missed[0] + 0.01, *missed[1:])
    spots = [(0.4, 0.05 * k, 0.9) for k in range(-2, 2)]
    out = _detect(cell, _Port(reply), pick="random", avoid_position=again,
                  avoid_earlier=[missed, *spots], **BOX).outputs
    assert out["avoided"] == [pytest.approx(q) for q in (*spots[-2:], again)]
    once = _detect(cell, _Port(reply), pick="random", avoid_position=again, avoid_earlier=[missed], **BOX)
    assert once.outputs["avoided"] == [pytest.approx(again)]
    earlier = _detect(cell, _Port(reply), pick="random", avoid_earlier=[missed], **BOX).outputs
    assert earlier["centroid"][:2] == pytest.approx(left.centroid[:2])  # an earlier place alone counts too
    # a place off the box by more than the radius (the back-off out of a failed carry, over the place pose)
    # is dropped and takes no room from the three the look keeps; one nearer the walls counts
    off_box = (0.5, BOX["bounds_min"][1] - 0.16, 1.0)
    by_wall = (0.5, BOX["bounds_max"][1] + AVOID_RADIUS_M / 2, 0.9)
    out = _detect(cell, _Port(reply), pick="random", avoid_position=off_box, avoid_earlier=spots[-3:],
                  **BOX).outputs
    assert out["avoided"] == [pytest.approx(q) for q in spots[-3:]]
    out = _detect(cell, _Port(reply), pick="random", avoid_position=by_wall, avoid_earlier=[off_box], **BOX)
    assert out.outputs["avoided"] == [pytest.approx(by_wall)]
    with pytest.raises(ParamError, match=r"avoid_earlier\[1\]\[1\] = nan: not a finite number"):
        _detect(cell, _Port(reply), avoid_earlier=[missed, [0.4, float("nan"), 0.9]], **BOX)
    with pytest.raises(ParamError, match=r"avoid_earlier\[0\] = \[0.4, 0.9\]: expected 3 values, got 2"):
        _detect(cell, _Port(reply), avoid_earlier=[[0.4, 0.9]], **BOX)


def test_the_fingertips_stay_over_the_walls(cell):
    reply = DetectReply(stamp_ns=1, clusters=(_cluster(0.5, 0.0, 0.79),))
    tips = FINGERTIP_M["barrett"]
    low = _detect(cell, _Port(reply), clearance_m=0.015, **BOX).outputs["approach"]
    assert low[2] == pytest.approx(0.79 + 0.015 + tips, abs=POSE_TOL_M)
    high = _detect(cell, _Port(reply), clearance_m=0.015, over_z_m=0.88, **BOX).outputs
    assert high["approach"][2] == pytest.approx(0.88 + tips, abs=POSE_TOL_M)
    assert high["approach_waypoints"][0][2] > high["approach"][2]
    over = _detect(cell, _Port(reply), clearance_m=0.015, over_z_m=0.7, **BOX).outputs["approach"]
    assert over == pytest.approx(low, abs=POSE_TOL_M)  # a floor under the approach changes nothing


# ------------------------------------------------------------------ the plan, in process


class _InProcessExecutor:
    """The broker runner's Executor over the in-process cell: one primitive at a time on SIDE."""

    def __init__(self, cell: InProcessCell, embodiment):
        self.cell, self.emb = cell, embodiment
        self.registry = vocabulary.build(embodiment).registry
        self.grasps = 0

    def run(self, primitive, params, role="main"):
        prim = self.registry.create(primitive, params, self.emb)
        self.grasps += primitive == "grasp"
        o = self.cell.run(SIDE, prim).outcome
        return NodeResult(o.event, o.message, dict(o.measurements), dict(o.outputs))


#: Two runs of the same seed took different paths (155 s and 358 s of wall time, both 4 objects out): the
#: transport's planner has a wall-clock budget, so a loaded machine plans differently. Out of CI until the run
#: repeats; make test-unstable runs it.
@pytest.mark.slow
@pytest.mark.unstable
@pytest.mark.parametrize("seed", SLOW_SEEDS)
def test_empty_box_plan_takes_the_objects_out_of_the_box(seed):
    """The real plan, perception on the rendered camera, the right arm: objects leave the box (today the run
    ends once a failed pick leaves the hand where it cannot get out, or after its 24 looks)."""
    cell = InProcessCell("empty_box", seed=seed)
    judge = box_judge(seed)
    n = len(judge.inside(cell.world.truth()))
    assert n == 5, f"seed {seed}: the scenario put {n} objects in the box"
    port = LocalPerception(cell.world)
    try:
        emb = dataclasses.replace(cell.embodiment(SIDE), queries=port)
        ex = _InProcessExecutor(cell, emb)
        lib = tasks.Library()
        events = []
        inputs = box_inputs(seed, cell.tick_of(SIDE).arm.ee_pose[3:])
        walk = PlanRun(lib.get("empty_box"), lib, inputs, on_event=events.append)
        outcome = walk.run(ex)
        left = judge.inside(cell.world.truth())
    finally:
        port.close()
    removed = n - len(left)
    ended = [e.name for e in events if e.kind == "event" and len(e.path) == 1][-3:]
    assert removed >= MIN_REMOVED, (f"seed {seed}: {removed} of {n} out ({walk.message}, "
                                    f"last events {ended}); still in: {left}")
    if outcome == "success":
        assert left == [], f"seed {seed}: the plan saw none left, but {left} are in the box"


#: Where the slow push test lays the toy hammer: along base y, its head's side 1.2 cm from the -x wall (as
#: over the bus on Dec. 19, where 16 grasps along it closed on nothing), base frame x, y (m) and yaw (rad).
HAMMER_BY_WALL = (0.397, 0.0, math.pi / 2)
#: The push moves the hammer off the wall by at least this (m; 6.5 cm in process, Dec. 2026).
PUSHED_OFF_M = 0.03


def _push_alone(kind: str, pose: tuple[float, float, float], strategy: str) -> tuple[dict, list, tuple]:
    """The plan with ``strategy``, ``kind`` alone in the box at ``pose`` (base x, y m, yaw rad), the other
    objects on the table: (run_empty_box's verdict, the nodes' (primitive, event), ``kind``'s xy after the
    slide)."""
    from services.experiment.empty_box import run_empty_box

    seen: list[tuple[str, str]] = []
    where: dict[str, object] = {}

    def prepare(cell):
        m, d = cell.world.model, cell.world.data
        x, y, yaw = pose
        for i, ob in enumerate(cell.world.truth().objects):
            j = m.body_jntadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, ob.name)]
            adr, dof = m.jnt_qposadr[j], m.jnt_dofadr[j]
            alone = [x, y, 0.7605, math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]
            d.qpos[adr:adr + 7] = alone if kind in ob.name \
                else [0.3 + 0.1 * i, -0.45, 0.8, 1, 0, 0, 0]  # the others on the table, out of the box
            d.qvel[dof:dof + 6] = 0.0
        mujoco.mj_forward(m, d)
        cell.settle(0.5)
        where["cell"] = cell

    def on_node(name, res):
        seen.append((name, res.event))
        if name == "slide":
            pushed = next(o for o in where["cell"].world.truth().objects if kind in o.name)
            where["after_push"] = pushed.pose[:2]

    r = run_empty_box(1, strategy, max_attempts=4, prepare=prepare, on_node=on_node)
    assert ("approach_vector", "cornered") in seen, seen
    return r, seen, tuple(where["after_push"])


@pytest.mark.slow  # about 1 min of wall time alone, 3 on two shared cores
def test_an_object_by_a_wall_is_pushed_off_it_and_then_taken_out():
    """The plan, perception on the rendered camera: the hammer alone by the wall is ``cornered``, the slide
    pushes it toward the middle, and the next look's grasp takes it out."""
    r, seen, after = _push_alone("toy_hammer", HAMMER_BY_WALL, "vision")
    assert after[0] - HAMMER_BY_WALL[0] >= PUSHED_OFF_M, (after, seen)
    assert r["removed"] == 1, (r["message"], seen)


#: The sponge where exploration's grasps failed 12 looks running over the bus (Dec. 24-25): against the +x
#: wall, its length along the wall, 4 cm off the box's middle line (base x, y (m) and yaw (rad)).
SPONGE_BY_WALL = (0.62, -0.037, math.pi / 2)


@pytest.mark.slow
def test_exploration_pushes_an_object_it_felt_in_a_corner_off_it_and_then_takes_it_out():
    """The plan with the blind exploration: the sponge alone by the wall is felt beyond where the open hand
    fits, so the look says ``cornered``, the slide pushes it toward the middle, and a later look's grasp
    takes it out (without the push, its grasps from the nearest point where the hand fits closed beside
    it, look after look)."""
    r, seen, after = _push_alone("sponge", SPONGE_BY_WALL, "exploration")
    moved = np.linalg.norm(np.array(after) - SPONGE_BY_WALL[:2])
    assert moved >= PUSHED_OFF_M and after[0] < SPONGE_BY_WALL[0], (after, seen)
    assert r["removed"] == 1, (r["message"], seen)


def test_a_push_gets_out_by_its_own_nodes_and_leaves_the_failed_grasps_memory_alone():
    """The look takes last the objects where the back-offs out of failed grasps began (back_off's start): the
    way out of a push opens and backs off by nodes of its own, so the pushed object is not taken for one."""
    task = tasks.Library().get("empty_box")
    nodes = {n.id: n for n in task.nodes}
    assert "back_off.outputs.start_position" in str(nodes["look"].params["avoid_position"])
    path, at = [], "push"
    while at not in ("look", "climb_out") and len(path) < 10:
        path.append(at)
        at = nodes[at].on.get("success", nodes[at].on.get("default"))
    assert path == ["push", "lift_off", "push_let_go", "push_back_off", "out_of_view"], path
    assert nodes["push_back_off"].params == nodes["back_off"].params  # the same guarded move up
    assert nodes["take_out"].on["failure"] == "let_go" and nodes["let_go"].on["default"] == "back_off"
