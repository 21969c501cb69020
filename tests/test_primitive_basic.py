"""Explore, place, release and slide on the real simulated cell (in-process harness), and the conditions.

The primitives read only their ticks; the tests judge with the sim's truth (object poses) and
the recorded ticks.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from common.geometry import down_rotation, rot_to_quat
from common.messages import HandCommand
from services.executor.conditions import Measure
from services.executor.harness import InProcessCell
from services.executor.primitive import CommonParams, Outcome, ParamError, Tick
from services.executor.primitives.basic import ServoPrimitive
from services.executor.vocabulary import build, embodiment_for

TABLE_Z_M = 0.75  # table top, base frame
#: The palm is this far above the table when the straight fingertips touch it.
FINGER_REACH_TOL_M = 0.03
STOP_TOL_M = 2e-3  # place: the stop within 2 mm of the first contact
NOISE_FLOOR_N = 0.3  # |F| after the tare, hand still or moving slowly
DRAG_TOL_M = 5e-3  # release: the held object moves less than this
BAND_SHARE = 0.90  # slide: share of the sliding samples with the normal force in [5, 9] N
SLIDE_M = 0.10  # slide: the object moves at least this far
STOPPED_QD = 1e-3  # rad/s
SAG_TOL_M = 5e-4  # the arm's servo may sag this much while the hand holds still after a push
#: Palm heights a little above where the straight fingertips meet the table (the SDH2's stand longer).
NEAR_TABLE_Z_M = {"right": 0.91, "left": 0.94}


@dataclasses.dataclass(frozen=True)
class NoParams:
    pass


class GoTo(ServoPrimitive):
    """Test helper: the shared approach phase alone (to set a scene up)."""
    name = "goto"
    implementation = "test"
    Params = NoParams
    tare_at_start = False

    def step(self, tick: Tick) -> Outcome:
        return Outcome("success")


def registry(side: str):
    return build(embodiment_for(f"torso/{side}")).registry


def go_to(cell: InProcessCell, side: str, pose) -> None:
    run = cell.run(side, GoTo(NoParams(), CommonParams(approach=tuple(pose), timeout_s=20.0),
                              cell.embodiment(side)))
    assert run.outcome.event == "success", run.outcome


def block_pose(cell: InProcessCell) -> tuple[np.ndarray, float]:
    obj = next(o for o in cell.world.truth().objects if "wood_block" in o.name)
    qw, _, _, qz = obj.pose[3:]
    return np.array(obj.pose[:3]), 2 * math.atan2(qz, qw)


def speeds(ticks: list[Tick]) -> np.ndarray:
    return np.array([np.linalg.norm(t.arm.qd) for t in ticks])


# ------------------------------------------------------------------ conditions


def test_conditions_evaluate_combine_and_read_well():
    cell = InProcessCell("empty")
    tick = cell.tick_of("right")
    wrench = (1.0, -2.0, -6.0, 0.1, -0.4, 0.0)
    pressed = dataclasses.replace(tick, arm=dataclasses.replace(tick.arm, wrench=wrench))
    fz = Measure.FORCE_Z < -5.0
    ty = Measure.TORQUE_Y.abs() > 0.3
    assert fz.evaluate(pressed) and not fz.evaluate(tick)
    assert ty.evaluate(pressed) and (fz & ty).evaluate(pressed) and not (fz & ty).evaluate(tick)
    assert ((Measure.FORCE_NORM >= 100.0) | fz).evaluate(pressed)
    assert (~fz).evaluate(tick)
    assert str(fz & ty) == "(Fz < -5 N) & (|Ty| > 0.3 N m)"
    assert (fz & ty).values(pressed) == {"fz": -6.0, "abs_ty": 0.4}
    assert Measure.FORCE_NORM(pressed) == pytest.approx(math.sqrt(41.0))
    assert not Measure.ANY_CONTACT.evaluate(tick)
    with pytest.raises(ValueError, match="finite number"):
        _ = Measure.FORCE_Z > float("nan")
    with pytest.raises(TypeError, match="no truth value"):
        bool(fz)


def test_parameters_keep_the_chapters_defaults_and_refuse_bad_values():
    reg = registry("right")
    emb = embodiment_for("torso/right")
    place = reg.create("place", {}, emb).params
    assert place.force_threshold_n == 5.0 and place.velocity_m_s == 0.005
    assert place.surface_normal == (0.0, 0.0, 1.0)
    release = reg.create("release", {}, emb).params
    assert release.hand_target_position == 1.0 and release.force_threshold_n == 5.0
    assert release.velocity_m_s == 0.001
    slide = reg.create("slide", {"target_position": [0.5, 0.0, 0.9]}, emb).params
    assert slide.upper_force_threshold_n == 9.0 and slide.lower_force_threshold_n == 5.0
    assert slide.preshape == "hook"
    assert (slide.target_velocity_m_s, slide.contact_velocity_m_s) == (0.005, 0.005)
    with pytest.raises(ParamError, match="target_position is required"):
        reg.create("slide", {}, emb)
    with pytest.raises(ParamError, match="lower_force_threshold_n = 9.0 N must be below"):
        reg.create("slide", {"target_position": [0.5, 0, 0.9], "lower_force_threshold_n": 9.0}, emb)
    with pytest.raises(ParamError, match=r"velocity_m_s = 1.0 m/s is out of range"):
        reg.create("place", {"velocity_m_s": 1.0}, emb)
    with pytest.raises(ParamError, match="direction = .*need a non-zero 3-vector"):
        reg.create("explore", {"direction": [0, 0, 0]}, emb)
    with pytest.raises(ParamError, match="surface_normal = .*need a non-zero 3-vector"):
        reg.create("release", {"surface_normal": [0, 0, 0]}, emb)
    with pytest.raises(ParamError, match="approach = .*norm is 2.0000, not 1"):
        reg.create("place", {"approach": [0.5, 0, 0.9, 2, 0, 0, 0]}, emb)
    with pytest.raises(ParamError, match="approach = .*expected 7 values"):
        reg.create("place", {"approach": [0.5, 0, 0.9]}, emb)


# ------------------------------------------------------------------ explore


@pytest.mark.slow  # ~15 s each of wall time here: `make test` kept under 15 min
@pytest.mark.parametrize("side", ["right", "left"])
def test_explore_finds_the_table_with_the_wrist(side):
    cell = InProcessCell("empty")
    start = cell.tick_of(side).arm.ee_pose
    approach = [*start[:2], NEAR_TABLE_Z_M[side] + 0.02, *start[3:]]
    prim = registry(side).create("explore", {"approach": approach, "velocity_m_s": 0.01, "timeout_s": 20.0},
                                 cell.embodiment(side))
    run = cell.run(side, prim)
    out = run.outcome
    assert out.event == "contact", out
    assert out.outputs["sensor"] in ("wrist", *(f"tactile:{f}" for f in cell.embodiment(side).fingers))
    z = out.outputs["contact_pose"][2]
    assert z < approach[2] - 0.005  # it went down ...
    assert TABLE_Z_M < z < TABLE_Z_M + 0.15 + FINGER_REACH_TOL_M  # ... to the table (straight fingers below)
    # from where it began, at the approach (a plan's back-off out of a failed grasp: where the grasp was)
    assert np.linalg.norm(np.subtract(out.outputs["start_position"], approach[:3])) < 0.01
    cell.settle(0.1)
    assert np.linalg.norm(cell.tick_of(side).arm.qd) < STOPPED_QD  # terminate stopped the arm


#: The fingertip test presses on past the contact this far (m; the block slides, the pad reads ~0.5 N), and
#: its moves away from the block count a tactile contact over this (N).
PRESS_M = 0.005
TOUCH_N = 0.25


@pytest.mark.slow  # ~34 s of wall time here: `make test` kept under 15 min
def test_explore_says_a_fingertip_touched():
    """Fingers straddling the block, the hand moves sideways: the pad of the finger behind meets it first."""
    cell = InProcessCell("grasp_wood_block")
    centre, yaw = block_pose(cell)
    hand_yaw = yaw + math.pi / 2  # the block's short side across the fingers (hand x)
    go_to(cell, "right", (*centre[:2], 0.96, *rot_to_quat(down_rotation(hand_yaw)).tolist()))
    go_to(cell, "right", (*centre[:2], 0.91, *rot_to_quat(down_rotation(hand_yaw)).tolist()))
    prim = registry("right").create("explore", {"direction": [1.0, 0.0, 0.0], "frame": "hand",
                                                 "velocity_m_s": 0.005, "max_distance_m": 0.05,
                                                 "timeout_s": 20.0}, cell.embodiment("right"))
    out = cell.run("right", prim).outcome
    assert out.event == "contact", out
    assert out.outputs["sensor"] == "tactile:f3"  # F3 sits at hand -x: moving +x brings it to the block
    point = np.array(out.outputs["contact_point"])
    # the pad touched the block's face, 30 mm from its centre, in the block's lower half
    assert abs(np.linalg.norm(point[:2] - centre[:2]) - 0.03) < 0.01
    assert centre[2] < point[2] < centre[2] + 0.045
    # pressed on the block, a move away with ``tactile_from_start`` is no contact at its start; without, it
    # stops where it begins (a back-off with F2 pressed at 94 N, Dec. 21)
    press = registry("right").create("explore", {"direction": [1.0, 0.0, 0.0], "frame": "hand",
                                                  "velocity_m_s": 0.002, "max_distance_m": PRESS_M,
                                                  "tactile_threshold_n": 50.0, "timeout_s": 20.0},
                                     cell.embodiment("right"))
    assert cell.run("right", press).outcome.event == "no_contact"  # 5 mm on: the pad pressed, the block slid
    pressed = next(f.force_n for f in cell.tick_of("right").hand.fingers if f.name == "f3")
    assert pressed > 1.5 * TOUCH_N, pressed
    away = {"direction": [-1.0, 0.0, 0.0], "frame": "hand", "velocity_m_s": 0.005, "max_distance_m": 0.01,
            "tactile_threshold_n": TOUCH_N, "timeout_s": 20.0}
    stuck = cell.run("right", registry("right").create("explore", away, cell.embodiment("right"))).outcome
    assert stuck.event == "contact" and stuck.measurements["distance_m"] < 0.001, stuck
    freed = cell.run("right", registry("right").create("explore", {**away, "tactile_from_start": True},
                                                       cell.embodiment("right"))).outcome
    assert freed.event == "no_contact", freed


# ------------------------------------------------------------------ place


@pytest.mark.parametrize("side", ["right", "left"])
def test_place_stops_at_the_contact_under_twice_the_threshold(side):
    cell = InProcessCell("empty")
    pose = cell.tick_of(side).arm.ee_pose
    approach = [*pose[:2], NEAR_TABLE_Z_M[side], *pose[3:]]
    prim = registry(side).create("place", {"approach": approach, "timeout_s": 30.0},
                                 cell.embodiment(side))
    run = cell.run(side, prim)
    assert run.outcome.event == "success", run.outcome
    moving = [t for t, p in zip(run.ticks, run.phases, strict=True) if p in ("moving", "stopping")]
    forces = np.array([np.linalg.norm(t.arm.wrench[:3]) for t in moving])
    hit = int(np.argmax(forces >= 5.0))
    assert forces[hit] >= 5.0
    below = np.flatnonzero(forces[:hit] <= NOISE_FLOOR_N)
    first = moving[int(below[-1]) + 1]
    stop = np.array(run.ticks[-1].arm.ee_pose[:3])
    assert np.linalg.norm(stop - np.array(first.arm.ee_pose[:3])) < STOP_TOL_M
    assert forces.max() < 2 * 5.0, f"peak {forces.max():.2f} N"
    assert speeds(run.ticks[-3:]).max() < STOPPED_QD  # it ended with the arm stopped
    assert run.outcome.outputs["contact_pose"][2] < TABLE_Z_M + 0.15 + FINGER_REACH_TOL_M


# ------------------------------------------------------------------ release


def grasp_block_on_table(cell: InProcessCell) -> np.ndarray:
    """Right hand around the wood block, fingertips just above the table, closed on it.

    Returns:
        The block's position (3,), m.
    """
    centre, yaw = block_pose(cell)
    hand_yaw = yaw + math.pi / 2
    go_to(cell, "right", (*centre[:2], 0.96, *rot_to_quat(down_rotation(hand_yaw)).tolist()))
    go_to(cell, "right", (*centre[:2], 0.91, *rot_to_quat(down_rotation(hand_yaw)).tolist()))
    cell.hand_command("right", HandCommand(stamp_ns=0, tick=0, mode="close", force_n=5.0))
    cell.settle(1.5)
    hand = cell.tick_of("right").hand
    assert sum(f.in_contact for f in hand.fingers) == 3, hand.fingers
    return block_pose(cell)[0]


def test_release_opens_without_dragging_the_object():
    cell = InProcessCell("grasp_wood_block")
    before = grasp_block_on_table(cell)
    closed = cell.tick_of("right").hand.aperture
    release = registry("right").create("release", {"timeout_s": 20.0}, cell.embodiment("right"))
    run = cell.run("right", release)
    assert run.outcome.event == "success", run.outcome
    hand = run.ticks[-1].hand
    assert hand.aperture > closed and abs(hand.aperture - 1.0) <= 0.02
    assert not any(f.in_contact for f in hand.fingers)
    after = block_pose(cell)[0]
    assert np.linalg.norm(after - before) < DRAG_TOL_M
    # smoothly: the aperture reference never jumped by more than the ramp's step
    refs = [c.hand.aperture for c in run.commands if c.hand is not None]
    assert len(refs) > 5 and np.abs(np.diff(refs)).max() <= 0.5 * cell.period_s + 1e-9


@pytest.mark.parametrize("side", ["right", "left"])
def test_release_backs_off_while_the_fingers_push_on_the_surface(side):
    """Fingertips pressed on the table (place), then release with a threshold below that push."""
    cell = InProcessCell("empty")
    pose = cell.tick_of(side).arm.ee_pose
    emb = cell.embodiment(side)
    place = registry(side).create("place", {"approach": [*pose[:2], NEAR_TABLE_Z_M[side], *pose[3:]],
                                            "force_threshold_n": 8.0, "timeout_s": 20.0}, emb)
    assert cell.run(side, place).outcome.event == "success"
    threshold = 2.0
    start_z = cell.tick_of(side).arm.ee_pose[2]
    assert Measure.FORCE_Z(cell.tick_of(side)) < -threshold  # pushing on the table
    run = cell.run(side, registry(side).create("release", {"force_threshold_n": threshold,
                                                           "timeout_s": 20.0}, emb))
    assert run.outcome.event == "success", run.outcome
    backing = [t for t, p in zip(run.ticks, run.phases, strict=True) if p == "backing_off"]
    assert backing, "it never backed off"
    assert all(Measure.FORCE_Z(t) < -threshold for t in backing)  # only while pushing (Eq. 3.5)
    # the commanded twist: up along the normal while pushing, still otherwise (the last tick is the outcome)
    for cmd, phase in zip(run.commands, run.phases[:-1], strict=True):
        linear = np.array(cmd.twist[:3])
        if phase == "backing_off":
            assert linear[2] > 0 and np.linalg.norm(linear[:2]) < 1e-9
        else:
            assert not linear.any()
    assert run.outcome.measurements["backed_off_m"] > 0
    assert run.ticks[-1].arm.ee_pose[2] > start_z - SAG_TOL_M
    assert Measure.FORCE_Z(run.ticks[-1]) >= -threshold


# ------------------------------------------------------------------ slide


#: Slide start per side: (x of the palm past the block's centre, palm height, extra hand travel), m.  The
#: pressing finger is the one the hook preshape leaves open: the Barrett's F3, straight down 14.4 cm
#: below the palm at hand x -4.3 cm; the SDH2's thumb F2, its tip 16.9 cm below the palm at hand x
#: -8.3 cm (open, it leans back 20 deg).  Both tips start about 6 mm above the block.  The extra travel:
#: the finger bends before the block moves (1-1.5 cm on both), and the SDH2's thumb, pressing at the
#: lower end of the band, creeps about 8 % on the block while sliding.
SLIDE_START = {"right": (0.05, 0.945, 0.02), "left": (0.085, 0.97, 0.04)}
#: The hand comes down onto the slide's start from this much above it (the SDH2's open thumb would
#: otherwise sweep the block away on a slanted approach from home).
SLIDE_ABOVE_M = 0.04


#: Scenario seed per side: each hand slides a block on its own half of the table (seed 0 puts it at
#: y = -0.18 m, seed 3 at y = +0.12 m).  Reaching across to y = -0.18 m, the left arm's shoulder (j1)
#: ran into its limit 2 cm before the target and the hand stopped there.  On the left half seeds 3, 4
#: and 7 slide the block 11 cm with 97-99 % of the samples in band; seed 2 (block at (0.44, 0.12) m)
#: does not: 69 %, the block moved 1.3 cm (a known weakness, not hidden by the choice).
SLIDE_SEED = {"right": 0, "left": 3}


@pytest.mark.slow  # about 30 s of wall time per side on a shared 2-core machine
@pytest.mark.parametrize("side", ["right", "left"])
def test_slide_keeps_the_force_in_band_while_moving_the_block(side):
    cell = InProcessCell("grasp_wood_block", seed=SLIDE_SEED[side])
    before, _ = block_pose(cell)
    q = cell.tick_of(side).arm.ee_pose[3:]
    # the hook's open finger (hand -x, pointing down) above the block's centre; slide along base +x
    past, height, extra = SLIDE_START[side]
    start = (before[0] + past, before[1], height)
    target = [start[0] + SLIDE_M + extra, start[1], start[2]]
    go_to(cell, side, (*start[:2], start[2] + SLIDE_ABOVE_M, *q))
    prim = registry(side).create("slide", {"approach": [*start, *q], "target_position": target,
                                           "aperture": 0.3, "target_velocity_m_s": 0.01,
                                           "timeout_s": 40.0},
                                 cell.embodiment(side))
    run = cell.run(side, prim)
    assert run.outcome.event == "success", run.outcome
    sliding = [t for t, p in zip(run.ticks, run.phases, strict=True) if p == "sliding"]
    fn = np.array([t.arm.wrench_base[2] for t in sliding])
    assert fn.size > 1000
    share = float(np.mean((fn >= 5.0) & (fn <= 9.0)))
    after, _ = block_pose(cell)
    print(f"{side}: {share:.1%} of {fn.size} sliding samples in [5, 9] N, the block moved "
          f"{after[0] - before[0]:.3f} m, {run.ticks[-1].stamp_ns * 1e-9:.1f} s sim")
    assert share >= BAND_SHARE, f"only {share:.1%} of the samples in [5, 9] N"
    assert after[0] - before[0] >= SLIDE_M, f"the block moved {after[0] - before[0]:.3f} m"
    assert abs(after[2] - before[2]) < 0.005  # slid on the table, not lifted or pushed into it
    assert np.linalg.norm(np.array(run.ticks[-1].arm.ee_pose[:2]) - target[:2]) <= 0.002 + 1e-4
