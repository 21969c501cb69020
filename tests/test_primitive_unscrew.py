"""The unscrew primitive (Sec. 3.3.6, 3.4.2) on the real simulated cell, in the in-process harness.

The bottle stands where its scenario puts it; in the chapter the left hand holds it while the right
unscrews.  Here a fixture holds it instead, without a second primitive: the ``held_bottle_N``
scenarios weld the bottle to the world where it stands (``held: true``), so it neither turns nor
slides away; the weld is compliant (MuJoCo's default softness), as a holding hand is.  The test
reads the truth for the cap's pose, puts one hand (the right Barrett-like or the left SDH2-like)
over the cap with a joint trajectory from an IK solved here with the arm driver's
kinematics, and then runs the primitive, which sees only its ticks.  Judged on the truth: the cap
free, more than 4 cm above its seat, between the fingers.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest

from common.geometry import axis_angle, down_rotation, quat_to_rot, rot_to_quat
from common.messages import HandCommand
from services.arm.kinematics import LIMIT_MARGIN_RAD, damped_pinv_solve
from services.executor.harness import InProcessCell
from services.executor.primitive import Commands, CommonParams, Outcome, ParamError, Registry, make_params
from services.executor.primitives.unscrew import (
    FINGERS_CENTRE,
    UnscrewBarrett,
    UnscrewEvent,
    UnscrewParams,
    UnscrewSdh2,
)
from services.hand.hands import KIND_OF_SIDE

#: Hand frame above the cap's origin (its seat on the neck) per side.  Barrett (right) pinch: the
#: fingertip pads (11-13 cm in front of the palm at the pre-pinch opening) then close on the cap's side.
#: SDH2 (left) pinch: its fingers are longer and close on a cap of 28-42 mm leaning inward, so the
#: inner edge of the fingertips (17.3 cm in front of the palm) touches first; at 16.7 cm it meets the
#: cap's side 4 mm below the seat (at 14.5 cm the fingertips grip the bottle's shoulder, at 17.8 cm
#: they land on the cap's top).
GRASP_HEIGHT_M = {"right": 0.125, "left": 0.167}
#: Yaw of the hand's x axis in the base frame at the grasp, per side: the twists turn it (counter-
#: clockwise seen from above) by up to 45 deg further, a sweep in which the arm's wrist links stay
#: clear of each other.
GRASP_YAW_RAD = {"right": math.radians(120.0), "left": math.radians(-120.0)}
#: Bent wrist (j6) the IK's null space leans toward, rad: the solution from home folds j6 so far that
#: link 5 and link 7 touch.
PREFERRED_J6_RAD = -1.2
PRE_GRASP_LIFT_M = 0.06  # the hand comes down onto the grasp pose from this much above it
IK_TOL = 1e-7  # pose error norm of the IK, m and rad mixed
PLACE_TOL_M = 2e-3  # the hand reaches the grasp pose within this
REMOVED_RISE_M = 0.04  # the cap counts as removed above this rise over its seat
HELD_TOL_M = 0.02  # the removed cap's axis is this close to the hand's z axis (it is between the fingers)
#: The chapter's extra approach noise (Sec. 3.4.2, Table 3.5), here across the pinch (along -hand x,
#: away from the Barrett's fixed finger F3): the fingers close on the cap near their pads' edge.
APPROACH_OFFSET_M = -0.015
QUICK_TWIST_DEG = 60.0  # twist angle of the quick run
JAMMED_LIMIT_NM = 0.02  # a torque limit the caps friction (0.06 N m on bottle 2) passes
PLACE_FORCE_N = 2.0  # the hand came down over the cap without touching it


# ------------------------------------------------------------------ the test's own cell


def welded_cell(scenario: str, seed: int = 0) -> InProcessCell:
    """The harness cell of ``held_<scenario>``: its bottle welded where it stands (no turning, no sliding)."""
    cell = InProcessCell(f"held_{scenario}", seed=seed)
    assert cell.world.scenario == f"held_{scenario}"
    return cell


def cap_truth(cell: InProcessCell):
    """(pose (7,) of the cap body, CapTruth) of the scenario's one cap."""
    truth = cell.world.truth()
    cap = truth.caps[0]
    pose = next(o.pose for o in truth.objects if o.name == cap.name)
    return np.array(pose), cap


def solve_ik(kin, q0, pos, rot, pref, iters: int = 300, k_null: float = 0.2) -> np.ndarray:
    """Joint angles (7,) putting the hand at ``pos``/``rot``, leaning toward ``pref`` in the null space."""
    q = np.array(q0, dtype=float)
    lo, hi = kin.lower + 2 * LIMIT_MARGIN_RAD, kin.upper - 2 * LIMIT_MARGIN_RAD
    for k in range(iters):
        f = kin.frames(q)
        err = np.concatenate([pos - f.hand_pos, f.hand_rot @ pin.log3(f.hand_rot.T @ rot)])
        step = damped_pinv_solve(f.jacobian, err, 1e-3)
        if k < iters // 2:  # lean toward pref first, then converge on the pose alone
            step = step + (np.eye(7) - np.linalg.pinv(f.jacobian) @ f.jacobian) @ (k_null * (pref - q))
        q = np.clip(q + step, lo, hi)
    f = kin.frames(q)
    err = np.concatenate([pos - f.hand_pos, f.hand_rot @ pin.log3(f.hand_rot.T @ rot)])
    assert np.linalg.norm(err) < IK_TOL, f"no IK for {pos}: error {np.linalg.norm(err):.2e}"
    return q


def move_to(cell: InProcessCell, side: str, q: np.ndarray, max_s: float = 10.0) -> None:
    cell.apply(side, Commands(trajectory=(tuple(float(v) for v in q),)))
    cell.step()
    for _ in range(int(max_s / cell.period_s)):
        if cell.tick_of(side).arm.mode != "trajectory":
            return
        cell.step()


def hand_over_cap(cell: InProcessCell, offset_m: float = 0.0, side: str = "right",
                  height_m: float | None = None) -> np.ndarray:
    """Put the hand in the pinch preshape over the cap, the middle of its pinching fingers on the cap's
    axis (then offset along hand x); returns the grasp position (of the hand frame)."""
    cap_pose, _ = cap_truth(cell)
    rot = down_rotation(GRASP_YAW_RAD[side])
    centre = np.array([*FINGERS_CENTRE[(KIND_OF_SIDE[side], "pinch")], 0.0])
    height = GRASP_HEIGHT_M[side] if height_m is None else height_m
    target = cap_pose[:3] + np.array([0.0, 0.0, height]) + rot @ (np.array([offset_m, 0.0, 0.0]) - centre)
    kin = cell.arms[side].kin
    home = np.array(cell.tick_of(side).arm.q)
    pref = home.copy()
    pref[5] = PREFERRED_J6_RAD
    q = solve_ik(kin, home, target, rot, pref)
    q_above = solve_ik(kin, q, target + [0.0, 0.0, PRE_GRASP_LIFT_M], rot, pref)
    aperture = UnscrewParams().release_aperture
    cell.hand_command(side, HandCommand(stamp_ns=0, tick=0, mode="preshape", preshape="pinch",
                                        aperture=aperture))
    move_to(cell, side, q_above)
    move_to(cell, side, q)
    arm = cell.tick_of(side).arm
    reached = np.array(arm.ee_pose[:3])
    assert np.linalg.norm(reached - target) < PLACE_TOL_M, f"hand at {reached}, not over the cap at {target}"
    assert np.linalg.norm(arm.wrench[:3]) < PLACE_FORCE_N, f"the hand hit something: wrench {arm.wrench}"
    return target


def unscrew(cell: InProcessCell, side: str = "right", timeout_s: float = 120.0, **values):
    cls = UnscrewBarrett if side == "right" else UnscrewSdh2
    prim = cls(make_params(UnscrewParams, values), CommonParams(timeout_s=timeout_s), cell.embodiment(side))
    return cell.run(side, prim)


def assert_cap_removed(cell: InProcessCell, run, side: str = "right") -> None:
    assert run.outcome.event == "success", run.outcome
    pose, cap = cap_truth(cell)
    assert cap.free, cap
    assert cap.rise_m > REMOVED_RISE_M, cap
    hand = cell.tick_of(side)
    rot = quat_to_rot(hand.arm.ee_pose[3:])
    # the middle of the pinching fingers (the SDH2's is off its hand frame's origin)
    p = np.array(hand.arm.ee_pose[:3]) + rot @ np.array([*FINGERS_CENTRE[(KIND_OF_SIDE[side], "pinch")], 0.0])
    z = rot[:, 2]
    off = pose[:3] - p
    across = off - np.dot(off, z) * z
    assert np.linalg.norm(across) < HELD_TOL_M, f"cap {np.linalg.norm(across) * 1e3:.1f} mm off the hand axis"
    pinching = [f for f in hand.hand.fingers if f.in_contact]
    assert len(pinching) >= 2, hand.hand.fingers


# ------------------------------------------------------------------ parameters and bad input


def test_parameters_are_the_chapters():
    p = make_params(UnscrewParams, {})
    chapter = (p.grasping_fingers, p.finger_grasping_force_n, p.twist_angle_deg, p.pull_force_limit_n,
               p.finger_min_distance_m, p.cap_removed_distance_m, p.reactive)
    assert chapter == (2, 5.0, 30.0, 7.0, 0.012, 0.04, True)
    with pytest.raises(ParamError, match=r"twist_angle_deg = 500 deg is out of range"):
        make_params(UnscrewParams, {"twist_angle_deg": 500})
    with pytest.raises(ParamError, match="pull_force_limit_n.*not a finite number"):
        make_params(UnscrewParams, {"pull_force_limit_n": float("nan")})
    with pytest.raises(ParamError, match="thread = 'up': not one of"):
        make_params(UnscrewParams, {"thread": "up"})
    reg_r, reg_l = Registry(), Registry()
    reg_r.register(UnscrewBarrett)
    reg_l.register(UnscrewSdh2)
    assert UnscrewBarrett.name == UnscrewSdh2.name == "unscrew"
    assert UnscrewEvent.CAP_LOST in UnscrewBarrett.events and UnscrewEvent.TORQUE_LIMIT in UnscrewSdh2.events


def test_a_non_finite_state_is_a_clear_failure():
    cell = InProcessCell("empty")
    prim = UnscrewBarrett(UnscrewParams(), CommonParams(), cell.embodiment("right"))
    tick = cell.tick_of("right")
    prim.initialise(tick)
    bad = dataclasses.replace(tick, arm=dataclasses.replace(tick.arm, wrench=(math.nan,) * 6))
    out = prim.update(bad)
    assert out.event == "failure" and "non-finite" in out.message


def _approach_from(tick, down_m: float) -> tuple[float, ...]:
    """The hand's pose ``down_m`` below where it is (the unscrew's ``approach``)."""
    return (*tick.arm.ee_pose[:2], tick.arm.ee_pose[2] - down_m, *tick.arm.ee_pose[3:])


def _pressed(tick, force_n: float):
    wrench = (0.0, 0.0, -force_n, 0.0, 0.0, 0.0)
    return dataclasses.replace(tick, arm=dataclasses.replace(tick.arm, wrench=wrench))


def test_the_approach_stops_when_the_hand_meets_something_on_the_way():
    """Pressing on toward the initial pose against an obstacle far from it ends in failure at once, named,
    with the arm stopped (bottle 4's hand pressed on at 382 N for 240 s before this check)."""
    from services.executor.primitives.unscrew import APPROACH_FORCE_LIMIT_N
    cell = InProcessCell("empty")
    tick = cell.tick_of("right")
    prim = UnscrewBarrett(UnscrewParams(), CommonParams(approach=_approach_from(tick, 0.1)),
                          cell.embodiment("right"))
    prim.initialise(tick)
    assert prim.phase == "approach"
    assert not isinstance(prim.update(tick), Outcome)  # free: it servos on
    out = prim.update(_pressed(tick, APPROACH_FORCE_LIMIT_N + 1.0))
    assert isinstance(out, Outcome) and out.event == "failure" and "the hand met something" in out.message
    assert "100 mm short" in out.message
    assert out.measurements["approach_force_n"] == pytest.approx(APPROACH_FORCE_LIMIT_N + 1.0)
    assert prim.terminate(tick, out).twist == (0.0,) * 6


def test_contact_just_short_of_the_initial_pose_starts_the_pinch_from_there():
    """Bottle 4's open fingertips meet its jar's shoulder 5-10 mm above the pose: the hand backs off
    CONTACT_BACKOFF_M along its z axis and pinches from there, reporting how short it stopped."""
    from services.executor.primitives.unscrew import APPROACH_FORCE_LIMIT_N, CONTACT_BACKOFF_M, CONTACT_ZONE_M
    cell = InProcessCell("empty")
    tick = cell.tick_of("right")
    short_m = CONTACT_ZONE_M / 2
    prim = UnscrewBarrett(UnscrewParams(), CommonParams(approach=_approach_from(tick, short_m)),
                          cell.embodiment("right"))
    prim.initialise(tick)
    below = prim.update(_pressed(tick, APPROACH_FORCE_LIMIT_N - 1.0))
    assert below.twist[2] < 0.0  # below the limit: on down
    out = prim.update(_pressed(tick, APPROACH_FORCE_LIMIT_N + 1.0))
    assert not isinstance(out, Outcome) and out.twist == (0.0,) * 6
    assert prim.phase == "open"
    here, z = np.array(tick.arm.ee_pose[:3]), quat_to_rot(tick.arm.ee_pose[3:])[:, 2]
    np.testing.assert_allclose(prim.home_pos, here - z * CONTACT_BACKOFF_M, atol=1e-12)
    assert prim._measure(tick)["approach_short_m"] == pytest.approx(short_m)


def _touching(tick, centroids: dict):
    """``tick`` with the named fingers touching at ``centroids`` (hand frame, m), the others free."""
    fingers = tuple(dataclasses.replace(f, in_contact=f.name in centroids, force_n=5.0 if f.name in centroids
                                        else 0.0, centroid=centroids.get(f.name, (0.0, 0.0, 0.0)))
                    for f in tick.hand.fingers)
    return dataclasses.replace(tick, hand=dataclasses.replace(tick.hand, fingers=fingers))


def test_the_recentring_records_pinches_at_one_height_only():
    """A finger that lost the cap curls on to the palm and reads a contact there; its midpoint with the
    other's contact on the cap (3 cm off it, over the bus) is not recorded, nor one on the bottle's
    shoulder, 10 mm lower than the other."""
    from services.executor.primitives.unscrew import PAD_LEVEL_TOL_M
    cell = InProcessCell("empty")
    tick = cell.tick_of("right")
    prim = UnscrewBarrett(UnscrewParams(), CommonParams(), cell.embodiment("right"))
    prim.initialise(tick)
    prim._record_contact(_touching(tick, {"f1": (0.0, 0.019, 0.125), "f2": (0.0, -0.022, 0.127)}))
    assert len(prim._contacts) == 1
    pos, rot = np.array(tick.arm.ee_pose[:3]), quat_to_rot(tick.arm.ee_pose[3:])
    np.testing.assert_allclose(prim._contacts[0], pos + rot @ np.array([0.0, -0.0015, 0.126]), atol=1e-12)
    prim._record_contact(_touching(tick, {"f1": (0.0, -0.044, 0.017), "f2": (0.0, -0.022, 0.127)}))
    prim._record_contact(_touching(tick, {"f1": (0.0, 0.019, 0.125),
                                          "f2": (0.0, -0.03, 0.125 + PAD_LEVEL_TOL_M + 0.004)}))
    assert len(prim._contacts) == 1


@pytest.mark.parametrize("reactive", [True, False])
def test_the_reactive_twist_turns_about_the_pinchs_contact_midpoint(reactive):
    """The pads met the cap 12 mm across hand y from the fingers' middle: the reactive twist's axis goes
    through the contacts' midpoint, the plain one's through the fingers' middle; neither moves along it."""
    cell = InProcessCell("empty")
    tick = cell.tick_of("right")
    prim = UnscrewBarrett(UnscrewParams(reactive=reactive), CommonParams(), cell.embodiment("right"))
    prim.initialise(tick)
    prim._enter("tare", tick)
    pinched = _touching(tick, {"f1": (0.0, 0.032, 0.125), "f2": (0.0, -0.008, 0.125)})
    prim.update(pinched)
    prim.update(_later(pinched, 100))
    assert prim.phase == "twist"
    pos, rot = np.array(tick.arm.ee_pose[:3]), quat_to_rot(tick.arm.ee_pose[3:])
    middle = pos + rot @ prim.centre_hand
    contacts = pos + rot @ np.array([0.0, 0.012, 0.125])
    across = (contacts - middle) - np.dot(contacts - middle, rot[:, 2]) * rot[:, 2]
    np.testing.assert_allclose(prim.pivot, middle + across if reactive else middle, atol=1e-12)


def _pull_from(prim, tick) -> None:
    """``prim`` in its pull from ``tick``'s pose, as the twist's end leaves it (squeeze held)."""
    prim.pull_start, prim.pull_rot = np.array(tick.arm.ee_pose[:3]), quat_to_rot(tick.arm.ee_pose[3:])
    prim._enter("pull", tick)
    prim._pull_held, prim._pull_grace_ns = True, tick.stamp_ns


def _later(tick, ms: int):
    return dataclasses.replace(tick, stamp_ns=tick.stamp_ns + ms * 1_000_000)


def test_the_pull_holds_the_squeeze_and_squeezes_again_when_a_pad_lets_go():
    """The twist's end holds the fingers (the driver's stop: two force loops tugged a freed cap out of the
    pads).  A pad that lets go in the pull (a cap still on, the pads slipping up it) makes the fingers squeeze
    again, once; the cap is lost only when a pad stays off PULL_GRACE_S after that."""
    from services.executor.primitives.unscrew import PULL_GRACE_S
    cell = InProcessCell("empty")
    tick = cell.tick_of("right")
    prim = UnscrewBarrett(UnscrewParams(), CommonParams(), cell.embodiment("right"))
    prim.initialise(tick)
    pinched = {"f1": (0.0, 0.014, 0.125), "f2": (0.0, -0.014, 0.125)}
    _pull_from(prim, tick)
    held = prim.update(_touching(_later(tick, 8), pinched))
    assert not isinstance(held, Outcome) and held.hand is None and prim._pull_held
    one_off = _touching(_later(tick, 16), {"f1": pinched["f1"]})
    again = prim.update(one_off)
    assert not isinstance(again, Outcome) and again.hand.mode == "force"
    assert again.hand.force_n == UnscrewParams().finger_grasping_force_n and not prim._pull_held
    within = prim.update(_touching(_later(tick, 16 + int(PULL_GRACE_S * 1e3) - 8), {"f1": pinched["f1"]}))
    assert not isinstance(within, Outcome) and within.hand is None and prim.phase == "pull"
    lost = prim.update(_touching(_later(tick, 16 + int(PULL_GRACE_S * 1e3) + 8), {"f1": pinched["f1"]}))
    assert prim.phase == "release" and prim.lost_in_row == 1, (prim.phase, lost)


def test_losses_in_a_row_count_only_without_a_whole_twist_between():
    """A twist that turns its whole TWIST_ANGLE with the pads on the cap resets the count of losses: the pull
    that slides them off next is the cap still on (a top-edge pinch), which cap_lost would end at 4."""
    cell = InProcessCell("empty")
    tick = cell.tick_of("right")
    p = UnscrewParams()
    prim = UnscrewBarrett(p, CommonParams(), cell.embodiment("right"))
    prim.initialise(tick)
    prim.lost_in_row = p.max_regrasps - 1
    pos, rot = np.array(tick.arm.ee_pose[:3]), quat_to_rot(tick.arm.ee_pose[3:])
    prim.twist_pos0, prim.twist_rot0 = pos, rot
    prim.twist_axis = prim.twist_sign * rot[:, 2]
    prim.pivot = pos
    prim._enter("twist", tick)
    pinched = {"f1": (0.0, 0.014, 0.125), "f2": (0.0, -0.014, 0.125)}
    short = prim.update(_touching(_later(tick, 8), pinched))
    assert not isinstance(short, Outcome) and prim.phase == "twist" and prim.lost_in_row == p.max_regrasps - 1
    goal = np.radians(p.twist_angle_deg)
    turned = axis_angle(prim.twist_axis, goal) @ rot
    whole = dataclasses.replace(tick, arm=dataclasses.replace(tick.arm, ee_pose=(*pos, *rot_to_quat(turned))))
    done = prim.update(_touching(_later(whole, 5000), pinched))
    assert not isinstance(done, Outcome) and prim.phase == "pull" and prim.lost_in_row == 0


def test_a_pull_far_enough_is_success_only_with_the_cap_between_the_fingers():
    """CAP_REMOVED_DISTANCE pulled with a pad off the cap (its re-squeeze's grace) is not yet success."""
    cell = InProcessCell("empty")
    tick = cell.tick_of("right")
    p = UnscrewParams()
    prim = UnscrewBarrett(p, CommonParams(), cell.embodiment("right"))
    prim.initialise(tick)
    _pull_from(prim, tick)
    up = dataclasses.replace(tick.arm, ee_pose=(*(np.array(tick.arm.ee_pose[:3])
                                                  - quat_to_rot(tick.arm.ee_pose[3:])[:, 2]
                                                  * (p.cap_removed_distance_m + 0.001)),
                                                *tick.arm.ee_pose[3:]))
    far = dataclasses.replace(tick, arm=up)
    out = prim.update(_touching(_later(far, 8), {"f1": (0.0, 0.014, 0.125)}))
    assert not isinstance(out, Outcome) and prim.phase == "pull"
    out = prim.update(_touching(_later(far, 16), {"f1": (0.0, 0.014, 0.125), "f2": (0.0, -0.014, 0.125)}))
    assert isinstance(out, Outcome) and out.event == "success", out


def test_a_return_that_comes_down_on_the_cap_backs_off_opens_and_tries_again_then_fails_naming_the_force():
    """The pads slid up off a cap still on; the return from there came down on its rim with a finger (200 N
    for 27 s over the bus).  Past RETURN_FORCE_LIMIT_N the hand backs off RETURN_LIFT_M along the cap axis,
    opens fully and returns again; after MAX_RETURN_BLOCKS of these the unscrew fails, naming the force."""
    from services.executor.primitives.unscrew import MAX_RETURN_BLOCKS, RETURN_FORCE_LIMIT_N, RETURN_LIFT_M
    cell = InProcessCell("empty")
    tick = cell.tick_of("right")
    prim = UnscrewBarrett(UnscrewParams(), CommonParams(), cell.embodiment("right"))
    prim.initialise(tick)
    pos, rot = np.array(tick.arm.ee_pose[:3]), quat_to_rot(tick.arm.ee_pose[3:])
    prim.home_pos, prim.home_rot = pos + rot[:, 2] * 0.012, rot  # 12 mm on, toward the cap
    pressing = (0.0, 0.0, -(RETURN_FORCE_LIMIT_N + 5.0), 0.0, 0.0, 0.0)
    for k in range(MAX_RETURN_BLOCKS):
        prim._enter("return", tick)
        out = prim.update(dataclasses.replace(tick, arm=dataclasses.replace(tick.arm, wrench=pressing)))
        assert prim.phase == "lift" and out.hand.mode == "aperture" and out.hand.aperture == 1.0, out
        assert not any(out.twist)  # stopped at once
        assert np.allclose(prim._lift_to, pos - rot[:, 2] * RETURN_LIFT_M)
        going = prim.update(_later(tick, 4))
        # a base-frame twist backing off, away from the cap
        assert prim.phase == "lift" and float(np.dot(going.twist[:3], rot[:, 2])) < 0.0
        lifted = dataclasses.replace(tick.arm, ee_pose=(*prim._lift_to, *tick.arm.ee_pose[3:]))
        there = dataclasses.replace(tick, arm=lifted, hand=dataclasses.replace(tick.hand, aperture=1.0))
        prim.update(_later(there, 8))
        assert prim.phase == "return" and prim.return_blocks == k + 1
    prim._enter("return", tick)
    out = prim.update(dataclasses.replace(tick, arm=dataclasses.replace(tick.arm, wrench=pressing)))
    assert isinstance(out, Outcome) and out.event == "failure", out
    assert f"|F| {RETURN_FORCE_LIMIT_N + 5.0:.1f} N" in out.message
    assert f"{MAX_RETURN_BLOCKS + 1} times" in out.message


@pytest.mark.parametrize("side", ["right", "left"])
def test_pinching_nothing_is_cap_lost_on_both_hands(side):
    """No cap between the fingers: they close on each other, closer than FINGER_MIN_DISTANCE (without the
    reactive adaptation, which would first lower the hand: see the next test)."""
    cell = InProcessCell("empty")
    run = unscrew(cell, side=side, timeout_s=10.0, reactive=False)
    assert run.outcome.event == UnscrewEvent.CAP_LOST, run.outcome
    seen = run.outcome.measurements
    if "finger_distance_m" in seen:  # they met on their taxels
        assert seen["finger_distance_m"] < UnscrewParams().finger_min_distance_m
    else:  # they met edge to edge, off the taxels
        assert seen["blocked_fingers"] == 2, seen
    assert run.outcome.outputs["twist_moves"] == 0


@pytest.mark.parametrize("reactive", [True, False])
def test_the_reactive_unscrew_lowers_the_hand_after_an_empty_pinch(reactive):
    """Fingers blocked on nothing at the initial pose: the reactive unscrew lowers that pose DESCEND_STEP_M
    along the cap axis and pinches again, MAX_DESCENTS times, then gives up as cap lost; without the
    adaptation it gives up at once."""
    from services.executor.primitives.unscrew import DESCEND_STEP_M, MAX_DESCENTS
    cell = InProcessCell("empty")
    tick = cell.tick_of("right")
    prim = UnscrewBarrett(UnscrewParams(reactive=reactive), CommonParams(), cell.embodiment("right"))
    prim.initialise(tick)
    fingers = tuple(dataclasses.replace(f, blocked=True, in_contact=False) for f in tick.hand.fingers)
    empty = dataclasses.replace(tick, hand=dataclasses.replace(tick.hand, fingers=fingers))
    start, axis = prim.home_pos.copy(), prim.home_rot[:, 2]
    for k in range(MAX_DESCENTS if reactive else 0):
        prim._enter("pinch", tick)
        out = prim.update(empty)
        assert not isinstance(out, Outcome) and prim.phase == "release", out
        np.testing.assert_allclose(prim.home_pos, start + axis * DESCEND_STEP_M * (k + 1), atol=1e-12)
    prim._enter("pinch", tick)
    out = prim.update(empty)
    assert isinstance(out, Outcome) and out.event == UnscrewEvent.CAP_LOST, out
    assert out.measurements["descents"] == (MAX_DESCENTS if reactive else 0)
    assert ("lowered" in out.message) == reactive, out.message


# ------------------------------------------------------------------ unscrewing


@pytest.mark.slow  # ~78 s a side here: `make test` kept under 15 min (the left `long`)
@pytest.mark.parametrize("side", ["right", pytest.param("left", marks=pytest.mark.long)])
def test_unscrews_the_cap_of_bottle_2_in_wide_twists(side):
    """The quick run: 60 deg twists (half as many as the chapter's 30 deg, the same control law)."""
    cell = welded_cell("bottle_2")
    hand_over_cap(cell, side=side)
    run = unscrew(cell, side=side, twist_angle_deg=QUICK_TWIST_DEG)
    assert_cap_removed(cell, run, side=side)
    turns = cap_truth(cell)[1].turns_to_free
    # every twist turns the cap at most TWIST_ANGLE: at least turns * 360 / TWIST_ANGLE of them
    assert run.outcome.outputs["twist_moves"] >= math.floor(turns * 360.0 / QUICK_TWIST_DEG)
    assert run.outcome.measurements["elapsed_s"] > 0.0
    out = run.outcome
    print(f"{side}: {out.outputs['twist_moves']} twists, {out.measurements['elapsed_s']:.1f} s")


#: Each bottle on one hand, both hands in all (the six pairs took 10 min of CI, Dec. 20). Bottles 1 and 2
#: here are `long` (100 s each in CI, Dec. 22): in CI the right hand unscrews bottle 2 in wide twists above
#: and over the bus (tests/test_experiment_runs.py), bottle 1 in tests/test_unscrew_bottle.py.
BOTTLE_SIDES = [pytest.param("bottle_1", "right", marks=pytest.mark.long),
                pytest.param("bottle_2", "left", marks=pytest.mark.long), ("bottle_5", "left")]


@pytest.mark.slow
@pytest.mark.parametrize(("bottle", "side"), BOTTLE_SIDES)
def test_unscrews_the_caps_of_three_bottles(bottle, side):
    """The chapter's defaults (30 deg twists) on three bottles of Fig. 3.17."""
    cell = welded_cell(bottle)
    hand_over_cap(cell, side=side)
    run = unscrew(cell, side=side, timeout_s=200.0)
    assert_cap_removed(cell, run, side=side)
    turns = cap_truth(cell)[1].turns_to_free
    assert run.outcome.outputs["twist_moves"] >= math.floor(turns * 360.0 / 30.0)
    out = run.outcome
    print(f"{side} {bottle}: {out.outputs['twist_moves']} twists, {out.measurements['elapsed_s']:.1f} s")


@pytest.mark.slow
def test_reactive_adaptation_recovers_a_misaligned_approach():
    """1.5 cm off the cap (Table 3.5): the reactive version re-centres and still removes the cap.

    The twist counts of both versions are printed (``-s``); the one without the adaptation is not
    asserted to fail (the chapter's is 60 % successful), only to have made no correction.
    """
    runs = {}
    for reactive in (True, False):
        cell = welded_cell("bottle_2")
        hand_over_cap(cell, offset_m=APPROACH_OFFSET_M)
        runs[reactive] = (cell, unscrew(cell, timeout_s=120.0, reactive=reactive))
        out = runs[reactive][1].outcome
        print(f"reactive={reactive}: {out.event}, {dict(out.outputs)}")
    cell, run = runs[True]
    assert_cap_removed(cell, run)
    # it found the misalignment from the fingertip contacts and moved most of the way onto the cap
    assert run.outcome.outputs["correction_m"] > APPROACH_OFFSET_M / 2
    assert runs[False][1].outcome.outputs["corrections"] == 0
    assert runs[False][1].outcome.outputs["correction_m"] == 0.0


def test_a_torque_limit_below_the_caps_friction_ends_in_torque_limit():
    """UNSCREW_TORQUE_LIMIT under the thread friction (0.06 N m): each twist stops on it, then the event."""
    cell = welded_cell("bottle_2")
    hand_over_cap(cell)
    limit = JAMMED_LIMIT_NM
    run = unscrew(cell, unscrew_torque_limit_nm=limit, max_regrasps=2)
    assert run.outcome.event == UnscrewEvent.TORQUE_LIMIT, run.outcome
    assert run.outcome.measurements["torque_nm"] > limit
    assert run.outcome.outputs["twist_moves"] == 2
    assert cap_truth(cell)[1].angle_rad < math.radians(UnscrewParams().twist_angle_deg)  # stopped short
