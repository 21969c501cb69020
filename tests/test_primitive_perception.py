"""The perceptual primitives against the real simulated cell, with perception a scripted neighbour.

The port (``Embodiment.queries``) is faked: it answers each question with the next scripted reply, after
a number of ticks, so the tests see the primitive hold the arm still while it waits, and turn the
object-centred answer into this hand's approach pose.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import math

import numpy as np
import pytest

from common import keys
from common.geometry import down_rotation, quat_to_rot, rot_to_quat
from common.messages import CapReply, DetectReply, ObjectCluster
from services.executor.harness import InProcessCell
from services.executor.primitive import ParamError, Registry, make_params
from services.executor.primitives.perception import (
    ACROSS_TURN_RAD,
    CAP_GRASP_HEIGHT_M,
    CAP_MAX_RADIUS_M,
    CAP_REFERENCE_RADIUS_M,
    FINGERTIP_M,
    DetectCap,
    DetectObjects,
)
from services.executor.queries import NoQueries, OffTick

HELD_STILL_M = 1e-3  # the hand moves less than this while the primitive waits for the answer
POSE_TOL = 1e-9


class ScriptedPort(OffTick):
    """Answers every ``ask`` with ``reply`` (or raises ``error``) once ``delay_ticks`` polls have passed."""

    def __init__(self, reply=None, error: Exception | None = None):
        super().__init__()
        self.reply, self.error = reply, error
        self.asked: list[tuple[str, object]] = []

    def ask(self, key, request, reply_cls, timeout_s):
        self.asked.append((key, request))
        f: concurrent.futures.Future = concurrent.futures.Future()
        if self.error is not None:
            f.set_exception(self.error)
        else:
            assert isinstance(self.reply, reply_cls)
            f.set_result(self.reply)
        return f


def cluster(x: float, y: float, top: float, yaw: float = 0.0, n: int = 500) -> ObjectCluster:
    rot = down_rotation(yaw)
    approach = (x, y, top, *rot_to_quat(rot).tolist())
    turned = (x, y, top, *rot_to_quat(down_rotation(yaw + math.pi / 2)).tolist())
    return ObjectCluster(centroid=(x, y, top - 0.03), axes=tuple(np.eye(3).ravel().tolist()),
                         extent=(0.06, 0.04, 0.06), top_z=top, n_points=n, approaches=(approach, turned))


def run(cls, values: dict, port, side: str = "right"):
    return run_in(InProcessCell("empty"), cls, values, port, side)


def run_in(cell: InProcessCell, cls, values: dict, port, side: str = "right"):
    """Run one primitive of ``cls`` on ``cell``'s ``side``; (run, hand travel m, cell)."""
    emb = dataclasses.replace(cell.embodiment(side), queries=port)
    reg = Registry()
    reg.register(cls)
    prim = reg.create(cls.name, values, emb)
    start = np.array(cell.tick_of(side).arm.ee_pose[:3])
    result = cell.run(side, prim, max_s=2.0)
    moved = float(np.linalg.norm(np.array(cell.tick_of(side).arm.ee_pose[:3]) - start))
    return result, moved, cell


@pytest.mark.parametrize("side", ["right", "left"])
def test_found_gives_this_hands_approach_over_the_nearest_object(side):
    sign = -1.0 if side == "right" else 1.0  # the hand's own half of the table
    near, far = cluster(0.45, 0.1 * sign, 0.82), cluster(0.7, -0.4 * sign, 0.9, n=900)
    port = ScriptedPort(DetectReply(stamp_ns=1, clusters=(far, near), n_points=3000))
    result, moved, cell = run(DetectObjects, {"clearance_m": 0.02}, port, side)
    out = result.outcome
    assert out.event == "found", out.message
    assert moved < HELD_STILL_M
    key, request = port.asked[0]
    assert key == keys.perception_detect("inprocess")
    assert request.bounds_min[2] < 0.75 < request.bounds_max[2]  # the table top is in the default region
    hand = np.array(out.outputs["approach"])
    kind = cell.embodiment(side).hand_kind
    assert np.allclose(hand[:3], [*near.centroid[:2], 0.82 + FINGERTIP_M[kind] + 0.02], atol=POSE_TOL)
    assert quat_to_rot(hand[3:])[2, 2] == pytest.approx(-1.0)  # pointing down
    above = np.array(out.outputs["approach_waypoints"][0])
    assert np.allclose(above[:3] - hand[:3], [0, 0, 0.08]) and out.outputs["count"] == 2
    largest = run(DetectObjects, {"pick": "largest"}, port, side)[0].outcome
    assert np.allclose(largest.outputs["centroid"], far.centroid)


def test_none_left_error_and_no_answer_are_told_apart():
    empty = run(DetectObjects, {}, ScriptedPort(DetectReply(stamp_ns=1, clusters=(), n_points=12)))[0].outcome
    assert empty.event == "none_left" and "12 points" in empty.message
    small = ScriptedPort(DetectReply(stamp_ns=1, clusters=(cluster(0.5, 0, 0.8, n=5),)))
    assert run(DetectObjects, {"min_points": 30}, small)[0].outcome.event == "none_left"
    err = run(DetectObjects, {}, ScriptedPort(DetectReply(stamp_ns=1, error="no depth image")))[0].outcome
    assert err.event == "failure" and "perception: no depth image" in err.message
    lost = run(DetectObjects, {}, ScriptedPort(error=TimeoutError("query x: no reply")))[0].outcome
    assert lost.event == "failure" and "perception did not answer: query x: no reply" in lost.message
    alone = run(DetectObjects, {}, NoQueries())[0].outcome  # the default port: no bus
    assert alone.event == "failure" and "no bus" in alone.message


def test_bad_parameters_are_named():
    cell = InProcessCell("empty")
    reg = Registry()
    reg.register(DetectObjects)
    with pytest.raises(ParamError, match=r"bounds_min .* is above bounds_max"):
        reg.create("detect_objects", {"bounds_min": [0, 0, 1], "bounds_max": [1, 1, 0.5]},
                   cell.embodiment("right"))
    with pytest.raises(ParamError, match="pick = 'closest'"):
        reg.create("detect_objects", {"pick": "closest"}, cell.embodiment("right"))
    with pytest.raises(ParamError, match="bounds_max"):
        reg.create("detect_objects", {"bounds_max": [1, float("nan"), 1]}, cell.embodiment("right"))


def test_detect_cap_puts_the_pinching_fingers_around_the_cap():
    centre = (0.5, 0.1, 1.05)
    port = ScriptedPort(CapReply(stamp_ns=1, found=True, centre=centre))
    out = run(DetectCap, {"near": [0.5, 0.1, 1.1], "yaw_rad": 2.0}, port)[0].outcome
    assert out.event == "found", out.message
    hand = np.array(out.outputs["approach"])
    assert np.allclose(hand[:3], [0.5, 0.1, 1.05 + 0.125], atol=POSE_TOL)  # Barrett: fingers centred at x=y=0
    assert np.allclose(quat_to_rot(hand[3:]), down_rotation(2.0), atol=1e-9)
    missing = run(DetectCap, {}, ScriptedPort(CapReply(stamp_ns=1, found=False)))[0].outcome
    assert missing.event == "not_found"


@pytest.mark.parametrize("side", ["right", "left"])
def test_detect_cap_raises_a_barrett_pinch_over_a_wider_cap(side):
    """The Barrett's fingertips curl up as they close: a wider cap is pinched lower unless the hand goes
    higher (bottle 4's 60 mm cap); the SDH2's pinch closes at one height."""
    def height(diameter_m: float, **values) -> float:
        port = ScriptedPort(CapReply(stamp_ns=1, found=True, centre=(0.5, 0.1, 1.05), diameter_m=diameter_m))
        out = run(DetectCap, {"near": [0.5, 0.1, 1.1], **values}, port, side=side)[0].outcome
        assert out.event == "found", out.message
        return out.outputs["approach"][2] - 1.05

    kind = "barrett" if side == "right" else "sdh2"
    reference = CAP_GRASP_HEIGHT_M[kind]
    assert height(0.0) == pytest.approx(reference, abs=POSE_TOL)  # not measured: the reference cap's
    assert height(2 * CAP_REFERENCE_RADIUS_M) == pytest.approx(reference, abs=POSE_TOL)
    raised = height(0.060) - reference
    expected = {"barrett": 0.48 * (0.030 - CAP_REFERENCE_RADIUS_M), "sdh2": 0.0}[kind]
    assert raised == pytest.approx(expected, abs=POSE_TOL)
    assert height(0.5) == pytest.approx(height(2 * CAP_MAX_RADIUS_M), abs=POSE_TOL)  # no wider than a cap
    assert height(0.025) == pytest.approx(reference, abs=POSE_TOL)  # a narrower cap: the reference's
    assert height(0.060, grasp_height_m=0.1) == pytest.approx(0.1, abs=POSE_TOL)  # a given height stands


APPROACH_TOL_M = 0.01  # the approach's x, y over the object's footprint centre, and its height


def test_detect_objects_with_the_real_pipeline_approaches_an_object_on_the_table():
    """In process: the harness's own head camera rendered, the perception service's pipeline, this primitive;
    the test (only) reads the truth to judge the approach."""
    from services.perception.local import LocalPerception

    cell = InProcessCell("grasp_cylinder")
    port = LocalPerception(cell.world)
    try:
        result, moved, _ = run_in(cell, DetectObjects, {"clearance_m": 0.015}, port)
    finally:
        port.close()
    out = result.outcome
    assert out.event == "found", out.message
    assert out.outputs["count"] == 1 and moved < HELD_STILL_M
    obj = cell.world.truth().objects[0]
    hand = np.array(out.outputs["approach"])
    assert np.linalg.norm(hand[:2] - np.array(obj.pose[:2])) < APPROACH_TOL_M
    top = obj.pose[2] + 0.12  # the cylinder is 12 cm tall, its pose at its base
    assert abs(hand[2] - (top + FINGERTIP_M["barrett"] + 0.015)) < APPROACH_TOL_M


# ------------------------------------------------------------------ approach_vector (Sec. 3.4.3)

BOX_MIN, BOX_MAX = (0.4, -0.1, 0.76), (0.6, 0.1, 0.9)


def test_random_strategy_draws_top_approaches_inside_the_region_and_retries_differ():
    from services.executor.primitives.strategies import ApproachVector

    cell = InProcessCell("empty")
    port = ScriptedPort()  # random asks nothing
    outs = []
    for _ in range(3):
        run_out = run_in(cell, ApproachVector, {"strategy": "random", "bounds_min": BOX_MIN,
                                                 "bounds_max": BOX_MAX, "seed": 7}, port)[0].outcome
        assert run_out.event == "found", run_out.message
        outs.append(run_out.outputs)
    assert port.asked == []
    for o in outs:
        hand = np.array(o["approach"])
        assert BOX_MIN[0] <= hand[0] <= BOX_MAX[0] and BOX_MIN[1] <= hand[1] <= BOX_MAX[1]
        assert hand[2] == pytest.approx(BOX_MAX[2] + FINGERTIP_M["barrett"] + 0.015)
        assert quat_to_rot(hand[3:])[2, 2] == pytest.approx(-1.0)
        assert o["error_m"] == (0.0, 0.0, 0.0) and o["strategy"] == "random"
    assert len({o["seed"] for o in outs}) == 3  # later attempts draw anew (the tick's stamp)
    for o in outs:  # the pose over the approach, alone too: a plan's way back up after a failed pick
        assert o["above"] == o["approach_waypoints"][0] == o["carry_waypoints"][0]
        assert np.allclose(np.subtract(o["above"], o["approach"]), [0, 0, 0.08, 0, 0, 0, 0], atol=POSE_TOL)
    assert len({tuple(o["approach"]) for o in outs}) == 3


def test_random_strategy_keeps_the_open_hand_inside_the_region():
    """Every random approach leaves the open hand's reach (FINGER_REACH_M and SWEEP_CLEARANCE_M) inside the
    region at its yaw: one whose fingertip came down on a wall's top hooked the wall (193 N on F3's proximal
    link, in process, Dec. 2026) and the run ended."""
    from services.executor.primitives.strategies import FINGER_REACH_M, SWEEP_CLEARANCE_M, ApproachVector

    cell = InProcessCell("empty")
    lo, hi = (0.4, -0.06, 0.76), (0.6, 0.06, 0.9)  # 20 x 12 cm: the hand fits only near along base x
    reach = np.array(FINGER_REACH_M["barrett"]) + SWEEP_CLEARANCE_M
    corners = np.array([[sx * reach[0], sy * reach[1]] for sx in (-1, 1) for sy in (-1, 1)])
    xs = []
    for seed in range(20):
        o = run_in(cell, ApproachVector, {"strategy": "random", "bounds_min": lo, "bounds_max": hi,
                                          "seed": seed}, ScriptedPort())[0].outcome.outputs
        rot = quat_to_rot(o["approach"][3:])
        xy = np.array(o["approach"][:2]) + corners @ rot[:2, :2].T
        assert (xy >= np.array(lo[:2]) - 1e-9).all() and (xy <= np.array(hi[:2]) + 1e-9).all(), (seed, xy)
        xs.append(o["approach"][0])
    assert max(xs) - min(xs) > 0.03  # still spread over the room there is


def test_random_strategy_draws_its_points_uniformly_over_where_the_hand_fits():
    """The random approach's point is uniform over the region's points where the open hand fits at some
    yaw, not only where it fits at every yaw: over the region of the box (27 x 19 cm), a point farther than
    7 cm along base x from the middle fits only at yaws near 90 degrees; drawn uniformly, 14% of the points
    lie there (a yaw first, then a point where the hand fits at it: 2.6%), and an object by the box's
    x wall is under the open fingers 5 times as often."""
    from services.executor.primitives.strategies import FINGER_REACH_M, SWEEP_CLEARANCE_M, ApproachVector

    cell = InProcessCell("empty")
    lo, hi = (0.365, -0.095, 0.76), (0.635, 0.095, 0.9)
    reach = np.array(FINGER_REACH_M["barrett"]) + SWEEP_CLEARANCE_M
    far, n = 0, 120
    for seed in range(n):
        o = run_in(cell, ApproachVector, {"strategy": "random", "bounds_min": lo, "bounds_max": hi,
                                          "seed": seed}, ScriptedPort())[0].outcome.outputs
        x = o["approach"][0] - 0.5
        if abs(x) > 0.07:
            far += 1
            rot = quat_to_rot(o["approach"][3:])
            assert abs(rot[:2, :2].T @ [1.0, 0.0])[1] > 0.9  # the hand's narrow side toward the wall
        assert abs(x) <= hi[0] - 0.5 - min(reach) + 1e-9
    assert far / n > 0.07, far


def test_every_approach_vector_gives_the_way_up_to_over_the_regions_middle():
    """``over_centre``: over the region's middle at the height of ``above``, the approach's orientation (a
    plan's way out for a hand caught on a wall: inward and up, away from any of them)."""
    from services.executor.primitives.strategies import ApproachVector

    cell = InProcessCell("empty")
    port = ScriptedPort(DetectReply(stamp_ns=1, clusters=(cluster(0.45, 0.06, 0.82),)))
    for strategy in ("random", "vision"):
        o = run_in(cell, ApproachVector, {"strategy": strategy, "bounds_min": BOX_MIN, "bounds_max": BOX_MAX,
                                          "seed": 3}, port)[0].outcome.outputs
        middle = [(BOX_MIN[i] + BOX_MAX[i]) / 2 for i in range(2)]
        assert np.allclose(o["over_centre"], [*middle, o["above"][2], *o["approach"][3:]], atol=POSE_TOL)
    assert not np.allclose(o["over_centre"][:2], o["approach"][:2], atol=0.01)  # not over the object


def test_vision_strategy_passes_a_cornered_object_on_with_its_push_and_ways_out():
    """detect_objects' ``cornered`` (``push_cornered``) comes out of approach_vector as it is, with the push
    and what a plan needs to get the hand out again (``above``, ``over_centre``)."""
    from services.executor.primitives.strategies import ApproachVector

    cell = InProcessCell("empty")
    ball = dataclasses.replace(cluster(0.575, 0.072, 0.82), extent=(0.063, 0.061, 0.03))
    values = {"strategy": "vision", "bounds_min": BOX_MIN, "bounds_max": BOX_MAX, "push_cornered": True}
    port = ScriptedPort(DetectReply(stamp_ns=1, clusters=(ball,)))
    out = run_in(cell, ApproachVector, values, port)[0].outcome
    assert out.event == "cornered", out.message
    for key in ("approach", "above", "over_centre", "push_approach", "push_above", "push_target"):
        assert key in out.outputs, key
    off = run_in(cell, ApproachVector, {**values, "push_cornered": False},
                 ScriptedPort(DetectReply(stamp_ns=1, clusters=(ball,))))[0].outcome
    assert off.event == "found" and "push_approach" not in off.outputs


def test_vision_strategy_passes_the_place_to_avoid_on():
    from services.executor.primitives.strategies import ApproachVector

    cell = InProcessCell("empty")
    left, right = cluster(0.43, 0.0, 0.82), cluster(0.57, 0.0, 0.82)
    for seed in range(6):
        values = {"strategy": "vision", "bounds_min": BOX_MIN, "bounds_max": BOX_MAX, "seed": seed,
                  "avoid_position": [0.43, 0.01, 0.95]}
        port = ScriptedPort(DetectReply(stamp_ns=1, clusters=(left, right)))
        out = run_in(cell, ApproachVector, values, port)[0].outcome
        assert out.event == "found" and out.outputs["centroid"] == pytest.approx(right.centroid), seed


def test_vision_strategy_with_the_chapters_error_stays_within_its_ranges():
    from services.executor.primitives.strategies import ApproachVector

    top = cluster(0.5, 0.0, 0.82)
    port = ScriptedPort(DetectReply(stamp_ns=1, clusters=(top,)))
    for error, (dp_max, dr_max) in {"sec_3_4_1": (0.05, math.radians(15)), "sec_3_4_2": (0.015, 0.0)}.items():
        for seed in range(5):
            # (the nearest pick: a random one of this elongated cluster draws among variants of the approach)
            out = run(ApproachVector, {"strategy": "vision", "error": error, "seed": seed, "pick": "nearest"},
                      port)[0].outcome
            assert out.event == "found", out.message
            dp, dr = np.array(out.outputs["error_m"]), np.array(out.outputs["error_rad"])
            assert np.all(np.abs(dp) <= dp_max) and np.all(np.abs(dr) <= dr_max + 1e-12)
            # the error is the approach pose's own: its position moved by dp, its frame turned by dr
            exact = np.array([0.5, 0.0, 0.82 + FINGERTIP_M["barrett"] + 0.015])
            assert np.allclose(np.array(out.outputs["approach"][:3]) - dp, exact, atol=1e-9)
            turned = quat_to_rot(out.outputs["approach"][3:])
            tilt = math.acos(np.clip(-turned[2, 2], -1.0, 1.0))  # off pointing straight down
            assert tilt <= np.linalg.norm(dr) + 1e-9
    none = run(ApproachVector, {"strategy": "vision"}, ScriptedPort(DetectReply(stamp_ns=1)))[0].outcome
    assert none.event == "none_left"
    with pytest.raises(ParamError, match="floor_z_m = None: strategy 'exploration' needs"):
        reg = Registry()
        reg.register(ApproachVector)
        reg.create("approach_vector", {"strategy": "exploration"}, InProcessCell("empty").embodiment("right"))


def test_a_given_error_offset_is_applied_as_it_is_whatever_the_seed_and_stamp():
    from services.executor.primitives.strategies import ApproachVector

    given = [0.01, -0.02, 0.03, 0.1, -0.05, 0.0]
    outs = []
    for seed, stamp in ((0, 1), (7, 99)):
        port = ScriptedPort(DetectReply(stamp_ns=stamp, clusters=(cluster(0.5, 0.0, 0.82),)))
        out = run(ApproachVector, {"strategy": "vision", "error": "sec_3_4_1", "error_offset": given,
                                   "seed": seed, "pick": "nearest"}, port)[0].outcome
        assert out.event == "found", out.message
        assert list(out.outputs["error_m"]) + list(out.outputs["error_rad"]) == pytest.approx(given)
        outs.append(out.outputs["approach"])
    assert outs[0] == pytest.approx(outs[1])  # the same approach: nothing drawn
    with pytest.raises(ParamError, match="error_offset"):
        make_params(ApproachVector.Params, {"error_offset": [0.0, 0.0, 0.0]})


def test_the_errors_turn_about_the_object_keeps_the_approach_line_through_it_and_about_the_hand_does_not():
    """``error_about``: the same error turns the hand about its palm (the line misses the centroid by the
    palm's height over it times the tilt's sine) or about the point on its axis nearest the centroid (the
    line still through it, the position error aside)."""
    from services.executor.primitives.strategies import ApproachVector

    c = cluster(0.5, 0.0, 0.82)
    centroid = np.array(c.centroid)
    tilt = [0.2, -0.1, 0.05]  # rad about the hand's axes, no position error
    miss = {}
    for about in ("hand", "object"):
        port = ScriptedPort(DetectReply(stamp_ns=1, clusters=(c,)))
        out = run(ApproachVector, {"strategy": "vision", "error_offset": [0.0, 0.0, 0.0, *tilt],
                                   "error_about": about, "pick": "nearest"}, port)[0].outcome
        assert out.event == "found", out.message
        a = np.array(out.outputs["approach"])
        z = quat_to_rot(a[3:])[:, 2]
        to_c = centroid - a[:3]
        miss[about] = float(np.linalg.norm(to_c - z * (to_c @ z)))  # the centroid's distance from the line
        assert math.acos(np.clip(-z[2], -1.0, 1.0)) == pytest.approx(np.linalg.norm(tilt[:2]), abs=0.01)
    palm_over = FINGERTIP_M["barrett"] + 0.015 + 0.03  # the palm over the centroid before the turn, m
    assert miss["object"] < 1e-9
    assert miss["hand"] == pytest.approx(palm_over * math.sin(np.linalg.norm(tilt[:2])), rel=0.05)
    with pytest.raises(ParamError, match="error_about = 'wrist'"):
        make_params(ApproachVector.Params, {"error_about": "wrist"})


def test_a_trials_error_is_drawn_from_its_own_seed_within_the_chapters_ranges():
    from services.experiment import protocol
    from services.experiment.trial import trial_error

    trials = protocol.trials("grasp", 3, 0, ("mug", "ball"), ("robust+error", "robust"))
    errors = {t.id: trial_error(t) for t in trials}
    assert all(e is None for tid, e in errors.items() if "/robust/" in tid)
    drawn = [np.array(e) for tid, e in errors.items() if "+error" in tid]
    assert len({tuple(e) for e in drawn}) == len(drawn) == 6  # one per trial
    assert all(np.all(np.abs(e[:3]) <= 0.05) and np.all(np.abs(e[3:]) <= math.radians(15)) for e in drawn)
    assert [trial_error(t) for t in trials] == list(errors.values())  # again, the same


def test_an_elongated_object_is_always_approached_across_its_narrow_side():
    """A flat sponge is held closing across it: perception's first approach, or a variant of it turned by no
    more than ACROSS_TURN_RAD, whatever the random draw; a round footprint leaves the draw both."""
    cell = InProcessCell("empty")

    def hand_x_of(extent, seed):
        c = dataclasses.replace(cluster(0.5, 0.0, 0.79), extent=extent)
        port = ScriptedPort(DetectReply(stamp_ns=1 + seed, clusters=(c,)))
        out = run_in(cell, DetectObjects, {"pick": "random", "seed": seed}, port)[0].outcome
        assert out.event == "found", out.message
        return tuple(np.round(np.abs(quat_to_rot(out.outputs["approach"][3:])[:2, 0]), 6))

    first = np.abs(quat_to_rot(cluster(0.5, 0.0, 0.79).approaches[0][3:])[:2, 0])
    for seed in range(6):
        assert float(np.dot(hand_x_of((0.09, 0.06, 0.03), seed), first)) >= math.cos(ACROSS_TURN_RAD) - 1e-6
    assert len({hand_x_of((0.06, 0.06, 0.06), seed) for seed in range(6)}) == 2
