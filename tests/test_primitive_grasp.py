"""Robust grasp (Sec. 3.3.1) and naive grasp (Sec. 3.4.1) in the in-process cell (real MuJoCo).

The test, not the primitive, reads the sim's truth: to place the approach pose above the object
and to judge that the object rose with the hand.  The approach is reached with a Cartesian servo
(a twist streamed every tick, closed on the measured hand pose).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from common.geometry import axis_angle, quat_to_rot, rot_to_quat, yaw_of
from common.messages import HandCommand
from services.executor.harness import InProcessCell
from services.executor.primitive import Commands, CommonParams, Outcome, ParamError, Tick, make_params
from services.executor.primitives.grasp import (
    CLEAR_MARGIN_M,
    REGAIN_CLEAR_M,
    Grasp,
    GraspEvent,
    GraspParams,
    NaiveGrasp,
    NaiveGraspParams,
    finger_closures,
    spread_arrived,
)

SERVO_TOL_M = 2e-3  # the approach pose is reached within 2 mm (1 cm where the arm's limits allow no better)
LIFT_M = 0.10  # lift after the grasp
HELD_REL_TOL_M = 0.01  # object motion minus hand motion during the lift, held object (the brief's 1 cm)
THIN_REL_TOL_M = 0.025  # the same for the thin stapler, which may pivot a little between the fingertips
ROSE_MIN_M = 0.07  # an object that rose this much of the 10 cm lift went up in the hand
#: fingertip from the palm frame along z, open: Barrett (right), SDH2 (left) (models/*.xml)
FINGER_LENGTH_M = {"right": 0.144, "left": 0.175}
CLEARANCE_M = 0.015  # fingertips this far above the object's top at the approach
OFFSET_M = 0.03  # approach off the object's axis along the hand x axis
TOP_M = {"grasp_cylinder": 0.12, "grasp_stapler": 0.032, "grasp_wood_block": 0.045}  # object heights


def servo(cell: InProcessCell, side: str, pos, rot, max_s: float = 6.0) -> float:
    """Drive the hand to ``pos`` (3,) m / ``rot`` (3, 3) with a streamed base-frame twist; residual (m)."""
    pos = np.asarray(pos, dtype=float)
    for _ in range(int(max_s / cell.period_s)):
        t = cell.tick_of(side)
        p, r = np.array(t.arm.ee_pose[:3]), quat_to_rot(t.arm.ee_pose[3:])
        e = pos - p
        re = rot @ r.T
        we = 0.5 * np.array([re[2, 1] - re[1, 2], re[0, 2] - re[2, 0], re[1, 0] - re[0, 1]])
        if np.linalg.norm(e) < 1e-3 and np.linalg.norm(we) < 1e-2:
            break
        v, w = 3.0 * e, 3.0 * we
        v *= min(1.0, 0.15 / max(np.linalg.norm(v), 1e-9))
        w *= min(1.0, 0.8 / max(np.linalg.norm(w), 1e-9))
        cell.apply(side, Commands(twist=(*v, *w)))
        cell.step()
    cell.apply(side, Commands(twist=(0.0,) * 6))
    cell.settle(0.3)
    return float(np.linalg.norm(pos - np.array(cell.tick_of(side).arm.ee_pose[:3])))


def approach(cell: InProcessCell, scenario: str, side: str, offset_m: float = 0.0,
             offset_y_m: float = 0.0, offset_base_m=(0.0, 0.0, 0.0), rot_error=None,
             max_residual_m: float | None = 10 * SERVO_TOL_M) -> float:
    """Top approach above the object (truth), offset along the hand x and y (m); elongated objects across.

    ``offset_base_m`` (3,) adds a base-frame position error and ``rot_error`` (3, 3) an orientation
    error in the hand frame (the approach's rotation becomes ``rot @ rot_error``), for the chapter's
    perturbed approach vectors.  Returns the servo's residual (m), asserted below ``max_residual_m``
    unless that is None.
    """
    obj = cell.world.truth().objects[0]
    r0 = quat_to_rot(cell.tick_of(side).arm.ee_pose[3:])
    yaw = 0.0
    if scenario != "grasp_cylinder":  # the fingers close along hand x: put x across the long side
        yaw = (yaw_of(obj.pose[3:]) + math.pi / 2 + math.pi / 2) % math.pi - math.pi / 2
    rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
    rot = rz @ r0
    height = TOP_M[scenario] + FINGER_LENGTH_M[side] + CLEARANCE_M
    target = np.array(obj.pose[:3]) + [0, 0, height] + offset_m * rot[:, 0] + offset_y_m * rot[:, 1]
    target = target + np.asarray(offset_base_m, dtype=float)
    if rot_error is not None:
        rot = rot @ np.asarray(rot_error, dtype=float)
    residual = servo(cell, side, target, rot)
    if max_residual_m is not None:
        assert residual < max_residual_m, residual
    return residual


def lift_relative_motion(cell: InProcessCell, side: str) -> tuple[float, float]:
    """Lift the hand 10 cm; (object motion minus hand motion (m), object rise (m)) from truth."""
    o0, h0 = np.array(cell.world.truth().objects[0].pose[:3]), np.array(cell.tick_of(side).arm.ee_pose[:3])
    servo(cell, side, h0 + [0, 0, LIFT_M], quat_to_rot(cell.tick_of(side).arm.ee_pose[3:]), max_s=4.0)
    o1, h1 = np.array(cell.world.truth().objects[0].pose[:3]), np.array(cell.tick_of(side).arm.ee_pose[:3])
    return float(np.linalg.norm((o1 - o0) - (h1 - h0))), float(o1[2] - o0[2])


def run_grasp(scenario: str, side: str = "right", offset_m: float = 0.0, cls=Grasp, seed: int = 0,
              offset_y_m: float = 0.0, approach_error=None, **values):
    """A fresh cell, the hand servoed to the approach, then the primitive run to its outcome.

    ``approach_error``: None, or ``(offset_base_m (3,), rot_error (3, 3))`` passed to :func:`approach`
    (the servo's residual is then not asserted: a perturbed approach may be blocked by the object).
    """
    cell = InProcessCell(scenario, seed=seed)
    if approach_error is None:
        approach(cell, scenario, side, offset_m, offset_y_m)
    else:
        offset_base_m, rot_error = approach_error
        approach(cell, scenario, side, offset_m, offset_y_m, offset_base_m=offset_base_m, rot_error=rot_error,
                 max_residual_m=None)
    prim = cls(make_params(cls.Params, values), CommonParams(timeout_s=60.0), cell.embodiment(side))
    run = cell.run(side, prim)
    return cell, run


# ------------------------------------------------------------------ parameters and bad input


def test_defaults_are_the_chapters_and_bad_values_are_named():
    p = make_params(GraspParams)
    assert p.pregrasp_type == "none" and p.pregrasp_size is None
    assert p.force_threshold_n == 2.0 and p.grasp_direction == (0.0, 0.0, 1.0)
    assert p.max_distance_m == 0.2 and p.correction_velocity_m_s == 0.005
    assert p.alignment and p.sliding and p.finger_lost and p.force_adaptation
    with pytest.raises(ParamError, match=r"pregrasp_size = 1.5 is out of range"):
        make_params(GraspParams, {"pregrasp_size": 1.5})
    with pytest.raises(ParamError, match="pregrasp_type = 'fist'"):
        make_params(GraspParams, {"pregrasp_type": "fist"})
    with pytest.raises(ParamError, match="grasp_direction.*zero vector"):
        make_params(GraspParams, {"grasp_direction": [0, 0, 0]})
    with pytest.raises(ParamError, match="alignment = 1: expected true or false"):
        make_params(GraspParams, {"alignment": 1})
    assert make_params(NaiveGraspParams).distance_m == 0.10


def test_non_finite_wrench_fails_with_a_named_reason():
    cell = InProcessCell("empty")
    prim = Grasp(make_params(GraspParams), CommonParams(), cell.embodiment("right"))
    t = cell.tick_of("right")
    prim.initialise(t)
    arm = dataclasses.replace(t.arm, wrench=(float("nan"), *t.arm.wrench[1:]))
    bad = Tick(tick=t.tick, stamp_ns=t.stamp_ns, hand=t.hand, arm=arm)
    out = prim.update(bad)
    assert out.event == "failure" and "non-finite wrist wrench" in out.message
    # an open hand reads fully open
    assert all(abs(c) < 0.05 for c in finger_closures(t.hand).values())


# ------------------------------------------------------------------ behaviour


@pytest.mark.slow  # ~94 s of wall time here: `make test` kept under 15 min
def test_top_grasp_of_the_cylinder_lifts_it():
    cell, run = run_grasp("grasp_cylinder")
    assert run.outcome.event == "success", run.outcome
    assert run.outcome.outputs["contact_pose"] is not None
    assert run.outcome.measurements["fingers_in_contact"] >= 2
    rel, rose = lift_relative_motion(cell, "right")
    assert rose > ROSE_MIN_M and rel < HELD_REL_TOL_M, (rel, rose)


@pytest.mark.slow  # ~80 s of wall time here: `make test` kept under 15 min
def test_off_axis_approach_is_aligned():
    cell, run = run_grasp("grasp_cylinder", offset_m=OFFSET_M)
    assert run.outcome.event == "success", run.outcome
    assert run.outcome.outputs["corrections"]["alignment"] >= 1
    assert "align" in run.phases
    rel, rose = lift_relative_motion(cell, "right")
    assert rose > ROSE_MIN_M and rel < HELD_REL_TOL_M, (rel, rose)


def test_the_finger_lost_shift_stops_where_the_open_hand_meets_something():
    cell = InProcessCell("empty")
    prim = Grasp(make_params(GraspParams), CommonParams(), cell.embodiment("right"))
    t = cell.tick_of("right")
    prim.initialise(t)
    prim.shift_left = np.array([0.03, 0.0, 0.0])  # 3 cm to go
    prim._enter(t, "shift", Commands())
    free = prim.update(t)
    assert prim.phase == "shift" and any(free.twist), free
    arm = dataclasses.replace(t.arm, wrench=(16.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    prim.update(Tick(tick=t.tick + 1, stamp_ns=t.stamp_ns + 4_000_000, hand=t.hand, arm=arm))
    assert prim.phase == "sliding" and prim.measurements["shift_blocked_n"] == pytest.approx(16.0)


def test_an_alignment_that_reverses_halves_its_step_and_ends_once_it_is_small():
    """A contact that flips side at each correction (a mug's rim under the fingertips on either side) is
    bisected: the step halves at each reversal, and the sliding grasp starts below align_min_step_m."""
    cell = InProcessCell("empty")
    p = make_params(GraspParams)
    prim = Grasp(p, CommonParams(), cell.embodiment("right"))
    t = cell.tick_of("right")
    prim.initialise(t)
    steps, stamp = [], t.stamp_ns
    for k in range(10):
        prim._enter(dataclasses.replace(t, stamp_ns=stamp), "touch", Commands())
        ty = 0.3 if k % 2 == 0 else -0.3  # N m, a 10 cm lever on 3 N: off centre, one side then the other
        arm = dataclasses.replace(t.arm, wrench=(0.0, 0.0, -3.0, 0.0, ty, 0.0))
        stamp += 100_000_000  # past the touch's settle time
        prim.update(Tick(tick=t.tick + k + 1, stamp_ns=stamp, hand=t.hand, arm=arm))
        if prim.phase != "align":
            break
        steps.append(prim.align_step)
    assert steps == pytest.approx([p.align_step_m * 0.5 ** k for k in range(len(steps))])
    assert steps[-1] >= p.align_min_step_m > steps[-1] / 2
    assert prim.phase == "sliding" and prim.measurements["align_converged"] == 1.0
    assert prim.corrections["alignment"] == len(steps) < p.max_alignments


def _touches(prim: Grasp, t: Tick, rot: np.ndarray, levers, lower=None) -> list[str]:
    """Feed ``prim`` one settled touch per lever (m, on 5 N) in turn, at orientation ``rot`` (3, 3), the hand
    1 cm farther at each (its alignment step, level: along hand x across base z) and ``lower`` (m) lower; the
    phase after each."""
    phases, stamp = [], t.stamp_ns
    pos0 = np.array(t.arm.ee_pose[:3])
    across = np.array([rot[0, 0], rot[1, 0], 0.0]) / np.linalg.norm(rot[:2, 0])
    quat = tuple(rot_to_quat(rot).tolist())
    for k, lever in enumerate(levers):
        pos = pos0 + across * 0.01 * k - np.array([0.0, 0.0, 0.0 if lower is None else lower[k]])
        prim._enter(dataclasses.replace(t, stamp_ns=stamp), "touch", Commands())
        wrench = (0.0, 0.0, -5.0, 0.0, 5.0 * lever, 0.0)
        arm = dataclasses.replace(t.arm, ee_pose=(*pos.tolist(), *quat), wrench=wrench)
        stamp += 100_000_000  # past the touch's settle time
        prim.update(Tick(tick=t.tick + k + 1, stamp_ns=stamp, hand=t.hand, arm=arm))
        phases.append(prim.phase)
    return phases


def test_a_tilted_hand_walking_after_a_contact_that_moves_with_it_goes_back_to_where_it_began():
    """A hand tilted 12 degrees (the chapter's rotation error) lands its lowest fingertip on the table: the
    contact moves with the hand, the lever stays 5 cm at every alignment step, and Eq. 3.1 would walk it
    away for all its corrections.  The third such touch ends the alignment: the hand goes back, 1 cm over
    the table, to where the fingertip first met it (past the object's top the walk crossed) and grasps
    there, with no more alignment."""
    cell = InProcessCell("empty")
    t = cell.tick_of("right")
    vertical = quat_to_rot(t.arm.ee_pose[3:])
    tilted = vertical @ axis_angle((0.0, 1.0, 0.0), math.radians(12.0))
    prim = Grasp(make_params(GraspParams), CommonParams(), cell.embodiment("right"))
    prim.initialise(t)
    # an object's top first (3 cm higher), then the table under the same fingertip, three times
    phases = _touches(prim, t, tilted, [0.06, 0.05, 0.05, 0.05], lower=[0.0, 0.03, 0.03, 0.03])
    assert phases == ["align", "align", "align", "regain"], phases
    across = np.array([tilted[0, 0], tilted[1, 0], 0.0]) / np.linalg.norm(tilted[:2, 0])
    met = np.array(t.arm.ee_pose[:3]) + across * 0.01 - [0.0, 0.0, 0.03]  # the first touch on the table
    last = met + across * 0.02
    assert np.allclose(prim.regain, [last + [0, 0, REGAIN_CLEAR_M], met + [0, 0, REGAIN_CLEAR_M]], atol=1e-9)
    assert prim.measurements["support_return_m"] == pytest.approx(0.02, abs=1e-9)
    # driven there, the approach resumes; its next off-centre touch starts the sliding grasp
    quat = tuple(rot_to_quat(tilted).tolist())
    stamp = t.stamp_ns + 10**9
    for k, point in enumerate(list(prim.regain)):
        arm = dataclasses.replace(t.arm, ee_pose=(*point.tolist(), *quat), wrench=(0.0,) * 6)
        prim.update(Tick(tick=t.tick + 100 + k, stamp_ns=stamp + k * 4_000_000, hand=t.hand, arm=arm))
    assert prim.phase == "approach" and np.allclose(prim.origin, met + [0, 0, REGAIN_CLEAR_M])
    corrections = prim.corrections["alignment"]
    prim._enter(dataclasses.replace(t, stamp_ns=stamp), "touch", Commands())
    arm = dataclasses.replace(t.arm, ee_pose=(*met.tolist(), *quat), wrench=(0.0, 0.0, -5.0, 0.0, 0.3, 0.0))
    prim.update(Tick(tick=t.tick + 200, stamp_ns=stamp + 10**8, hand=t.hand, arm=arm))
    assert prim.phase == "sliding" and prim.corrections["alignment"] == corrections


def test_the_walk_goes_on_held_vertical_or_after_a_contact_fixed_in_the_world():
    """The same constant lever with the hand vertical is a flat top under one fingertip (the grasp trials
    without the error: every walk of 3 to 10 steps held), and a tilted hand whose lever shrinks by each step
    is nearing a fixed contact: both keep aligning."""
    cell = InProcessCell("empty")
    t = cell.tick_of("right")
    vertical = quat_to_rot(t.arm.ee_pose[3:])
    tilted = vertical @ axis_angle((0.0, 1.0, 0.0), math.radians(12.0))
    for rot, levers in ((vertical, [0.05] * 5), (tilted, [0.09, 0.08, 0.07, 0.06, 0.05])):
        prim = Grasp(make_params(GraspParams), CommonParams(), cell.embodiment("right"))
        prim.initialise(t)
        assert _touches(prim, t, rot, levers) == ["align"] * 5
        assert not prim.on_support and "support_return_m" not in prim.measurements


@pytest.mark.slow
def test_alignment_switch_off_fires_no_alignment():
    cell, run = run_grasp("grasp_cylinder", offset_m=OFFSET_M, alignment=False)
    assert run.outcome.outputs["corrections"]["alignment"] == 0
    assert "align" not in run.phases
    # without it the fingertip on the cylinder's top stays there: the close pushes it away
    assert run.outcome.event != "success", run.outcome
    _, rose = lift_relative_motion(cell, "right")
    assert rose < 0.01


@pytest.mark.slow
def test_thin_stapler_naive_fails_where_robust_succeeds():
    cell, naive = run_grasp("grasp_stapler", offset_m=OFFSET_M, cls=NaiveGrasp)
    assert naive.outcome.event != "success", naive.outcome
    _, rose = lift_relative_motion(cell, "right")
    assert rose < 0.01  # the stapler stayed on the table
    cell, robust = run_grasp("grasp_stapler", offset_m=OFFSET_M)
    assert robust.outcome.event == "success", robust.outcome
    rel, rose = lift_relative_motion(cell, "right")
    assert rose > ROSE_MIN_M and rel < THIN_REL_TOL_M, (rel, rose)


@pytest.mark.slow
def test_sliding_grasp_picks_up_the_wood_block():
    cell, run = run_grasp("grasp_wood_block")
    assert run.outcome.event == "success", run.outcome
    assert run.outcome.outputs["corrections"]["sliding"] >= 1
    rel, rose = lift_relative_motion(cell, "right")
    assert rose > ROSE_MIN_M and rel < HELD_REL_TOL_M, (rel, rose)


@pytest.mark.slow
def test_sliding_and_force_switches_off():
    cell, run = run_grasp("grasp_cylinder", sliding=False, force_adaptation=False)
    c = run.outcome.outputs["corrections"]
    assert c["sliding"] == 0 and c["force_adaptation"] == 0
    assert "force" not in run.phases


@pytest.mark.slow
def test_no_object_is_no_contact():
    cell = InProcessCell("empty")
    prim = Grasp(make_params(GraspParams, {"max_distance_m": 0.05}), CommonParams(timeout_s=30.0),
                 cell.embodiment("right"))
    run = cell.run("right", prim)
    assert run.outcome.event in (GraspEvent.NO_CONTACT, "failure"), run.outcome
    assert run.outcome.measurements["travel_m"] >= 0.05 - 0.002


@pytest.mark.slow  # ~102 s of wall time here: `make test` kept under 15 min
def test_the_default_preshape_undoes_what_an_earlier_primitive_left():
    # an unscrew leaves the Barrett in its pinch (F1 and F2 opposed, F3 idle); a plan's grasp with
    # PREGRASP_TYPE "default" turns the spread back to the hand's own cylindrical before it closes: two
    # opposed fingers on the 7 cm cylinder's rim judged a hold that the lift did not carry (CI, 2026-12-12)
    cell = InProcessCell("grasp_cylinder")
    pinch = HandCommand(stamp_ns=0, tick=0, mode="preshape", preshape="pinch", aperture=1.0)
    cell.hand_command("right", pinch)
    cell.settle(2.0)
    assert cell.tick_of("right").hand.preshape == "pinch" and not spread_arrived(
        dataclasses.replace(cell.tick_of("right").hand, preshape="cylindrical"))
    params = make_params(GraspParams, {"pregrasp_type": "default", "pregrasp_size": 1.0})
    # open at once, the spread still at the pinch's a second on: the preshape has not arrived
    early = Grasp(params, CommonParams(timeout_s=60.0), cell.embodiment("right"))
    t = cell.tick_of("right")
    assert early.initialise(t).hand.preshape == "cylindrical"
    early.update(dataclasses.replace(t, stamp_ns=t.stamp_ns + 1_000_000_000,
                                     hand=dataclasses.replace(t.hand, preshape="cylindrical")))
    assert early.phase == "preshape"
    approach(cell, "grasp_cylinder", "right", 0.0, 0.0)
    prim = Grasp(params, CommonParams(timeout_s=60.0), cell.embodiment("right"))
    run = cell.run("right", prim)
    assert run.outcome.event == "success", run.outcome
    hand = cell.tick_of("right").hand
    assert hand.preshape == "cylindrical" and spread_arrived(hand)
    assert run.outcome.measurements["fingers_in_contact"] >= 3
    rel, rose = lift_relative_motion(cell, "right")
    assert rose > ROSE_MIN_M and rel < HELD_REL_TOL_M, (rel, rose)


@pytest.mark.slow
def test_the_same_grasp_works_on_the_left_sdh2_hand():
    # the SDH2's fingers stand closer to the palm centre than the Barrett's: opened fully (PREGRASP_SIZE 1)
    # they pass around the 7 cm cylinder
    cell, run = run_grasp("grasp_cylinder", side="left", pregrasp_size=1.0)
    assert run.outcome.event == "success", run.outcome
    rel, rose = lift_relative_motion(cell, "left")
    assert rose > ROSE_MIN_M and rel < HELD_REL_TOL_M, (rel, rose)


@pytest.mark.slow
def test_finger_lost_correction_and_its_switch():
    # 2 cm off along the hand y axis, which the alignment (x only) does not correct: a finger misses
    cell, run = run_grasp("grasp_cylinder", offset_y_m=0.02)
    assert run.outcome.event == "success", run.outcome
    assert run.outcome.outputs["corrections"]["finger_lost"] >= 1
    assert "reopen" in run.phases and "shift" in run.phases
    _, off = run_grasp("grasp_cylinder", offset_y_m=0.02, finger_lost=False)
    assert off.outcome.outputs["corrections"]["finger_lost"] == 0 and "reopen" not in off.phases


def test_a_hand_away_from_the_approach_vector_fails_naming_the_gap():
    cell = InProcessCell("empty")
    pose = cell.tick_of("right").arm.ee_pose
    far = (pose[0] + 0.1, *pose[1:])
    for cls in (Grasp, NaiveGrasp):
        common = CommonParams(approach=far, timeout_s=1.0)
        prim = cls(make_params(cls.Params), common, cell.embodiment("right"))
        run = cell.run("right", prim)
        assert run.outcome.event == "failure" and "0.100 m from the approach pose" in run.outcome.message


def _at(t: Tick, k: int, up_m: float, wrench) -> Tick:
    """Tick ``t`` ``k`` control periods (4 ms) later, the hand ``up_m`` higher and reading ``wrench`` (6,)."""
    pose = (t.arm.ee_pose[0], t.arm.ee_pose[1], t.arm.ee_pose[2] + up_m, *t.arm.ee_pose[3:])
    arm = dataclasses.replace(t.arm, wrench=tuple(wrench), ee_pose=pose)
    return Tick(tick=t.tick + k, stamp_ns=t.stamp_ns + k * 4_000_000, hand=t.hand, arm=arm)


def test_a_grasp_that_starts_pressing_backs_off_before_it_tares():
    """A hand stopped on a contact (the move onto the approach met the object) reads it on the wrist; a tare
    there would zero it.  The grasp backs off along -GRASP_DIRECTION (the hand points down: up) until the
    contact is gone and CLEAR_MARGIN_M more, and only then tares and approaches; it checks the approach
    vector's gap once, at the start, so the back-off does not fail it."""
    cell = InProcessCell("empty")
    t = cell.tick_of("right")
    common = CommonParams(approach=tuple(t.arm.ee_pose))
    prim = Grasp(make_params(GraspParams), common, cell.embodiment("right"))
    pressing = (0.0, -4.0, -16.5, 0.2, -0.3, 0.0)  # N, N m: 17 N on a fingertip
    first = prim.initialise(_at(t, 0, 0.0, pressing))
    assert prim.phase == "clear" and not first.tare
    assert prim.measurements["start_force_n"] == pytest.approx(17.0, abs=0.05)
    k, up, cmd = 1, 0.0, None
    while prim.phase == "clear" and k < 2000:
        wrench = pressing if up < 0.004 else (0.0, 0.0, -0.3, 0.0, 0.0, 0.0)  # relieved 4 mm up
        cmd = prim.update(_at(t, k, up, wrench))
        if prim.phase == "clear":
            assert not isinstance(cmd, Outcome) and not cmd.tare
            # along -GRASP_DIRECTION (hand z), ramped up to CORRECTION_VELOCITY
            assert cmd.twist_frame == "hand" and -0.005 - 1e-9 <= cmd.twist[2] < 0.0, cmd
        k, up = k + 1, up + 0.0002
    assert prim.phase == "approach" and cmd.tare, (prim.phase, cmd)
    # relieved at 4 mm, then the margin: the hand starts its approach there, and its travel counts from there
    assert prim.measurements["cleared_m"] == pytest.approx(0.004 + CLEAR_MARGIN_M, abs=5e-4)
    assert prim.start_pos[2] == pytest.approx(t.arm.ee_pose[2] + prim.measurements["cleared_m"], abs=5e-4)
    # a free start tares at once, with no back-off
    free = Grasp(make_params(GraspParams), common, cell.embodiment("right"))
    assert free.initialise(_at(t, 0, 0.0, (0.0,) * 6)).tare and free.phase == "approach"
    assert "start_force_n" not in free.measurements


#: the guarded move onto the approach stops at this wrist force, N (the trials' transport's collision limit)
COLLISION_N = 15.0


@pytest.mark.slow
def test_a_grasp_started_on_the_objects_top_off_axis_still_aligns_and_lifts_it():
    """The grasp trials' failure under the error: the approach vector lay low, the move down onto it met the
    cylinder's top with one fingertip 3 cm off its axis and stopped at 15 N, and the grasp started there.
    It backs off, tares, comes down again and aligns on the contact it then reads."""
    cell = InProcessCell("grasp_cylinder")
    approach(cell, "grasp_cylinder", "right", OFFSET_M)
    base = quat_to_rot(cell.tick_of("right").arm.ee_pose[3:])
    cell.apply("right", Commands(tare=True))
    force = 0.0
    for _ in range(int(4.0 / cell.period_s)):  # straight down at 2 cm/s until the collision limit
        force = float(np.linalg.norm(cell.tick_of("right").arm.wrench[:3]))
        if force >= COLLISION_N:
            break
        cell.apply("right", Commands(twist=(*(0.02 * base[:, 2]), 0.0, 0.0, 0.0)))
        cell.step()
    cell.apply("right", Commands(twist=(0.0,) * 6))
    cell.step()
    assert force >= COLLISION_N, force
    prim = Grasp(make_params(GraspParams), CommonParams(timeout_s=60.0), cell.embodiment("right"))
    run = cell.run("right", prim)
    measured = run.outcome.measurements
    assert "clear" in run.phases and measured["start_force_n"] >= 2.0, measured
    assert run.outcome.event == "success", run.outcome
    assert run.outcome.outputs["corrections"]["alignment"] >= 1
    rel, rose = lift_relative_motion(cell, "right")
    assert rose > ROSE_MIN_M and rel < HELD_REL_TOL_M, (rel, rose)
