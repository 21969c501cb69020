"""Fig. 3.18 end to end in process: ``plans/unscrew_bottle.yaml`` on the torso with both arms.

The plan's walk (:class:`services.broker.runner.PlanRun`) runs each node through :class:`CellExecutor`:
the node's role picks the arm of the :class:`~services.executor.harness.InProcessCell` (holder: the
left SDH2, turner: the right Barrett), the primitive comes from that embodiment's vocabulary, and
``detect_cap`` asks :class:`services.perception.local.LocalPerception`, the perception service's own
pipeline on a snapshot of the world's head camera.  Nothing in the plan's path reads the truth; the
test reads it only to judge the end: the cap off the bottle and on the table, the bottle still in the
left hand.  The same plan over Zenoh, every part its own process: the last test.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest

import services.sim  # noqa: F401  (MUJOCO_GL=egl before MuJoCo picks a backend)
from common import keys, tasks
from common.geometry import down_rotation, quat_to_rot, rot_to_quat
from common.messages import HandState, TruthState
from common.service import Bus
from services.broker.runner import NodeResult, PlanEvent, PlanRun
from services.executor import vocabulary
from services.executor.harness import InProcessCell
from services.executor.primitive import ParamError
from services.perception.local import LocalPerception
from tests.zenoh_helpers import ROOT, Service, peer, router, wait_alive

PLAN = "plans/unscrew_bottle.yaml"
SCENARIO = "bottle_1"
ROLES = {"holder": "left", "turner": "right"}


# ------------------------------------------------------------------ the in-process cell as an executor


@dataclasses.dataclass
class NodeRun:
    """One primitive node as the executor ran it: where, how it ended, how long (sim and wall s)."""
    primitive: str
    side: str
    result: NodeResult
    sim_s: float
    wall_s: float


class CellExecutor:
    """A :class:`services.broker.runner.Executor` over an :class:`InProcessCell`, one arm per role.

    Args:
        cell: the in-process cell (both arms).
        roles: plan role -> the cell's side that plays it.
    """

    def __init__(self, cell: InProcessCell, roles: Mapping[str, str] = ROLES):
        self.cell = cell
        self.roles = dict(roles)
        self.perception = LocalPerception(cell.world)
        self.vocabularies = {s: vocabulary.build(cell.embodiment(s)) for s in set(self.roles.values())}
        self.runs: list[NodeRun] = []

    def run(self, primitive: str, params: Mapping[str, Any], role: str = tasks.DEFAULT_ROLE) -> NodeResult:
        side = self.roles[role]
        emb = dataclasses.replace(self.cell.embodiment(side), queries=self.perception)
        try:
            prim = self.vocabularies[side].registry.create(primitive, dict(params), emb)
        except (KeyError, ParamError) as e:  # a refusal, as the executor service answers one
            return NodeResult("failure", f"{primitive}: refused: {e}")
        t0, wall0 = self.cell.world.stamp_ns, time.monotonic()
        out = self.cell.run(side, prim).outcome
        result = NodeResult(out.event, out.message, dict(out.measurements), dict(out.outputs))
        self.runs.append(NodeRun(primitive, side, result, (self.cell.world.stamp_ns - t0) * 1e-9,
                                 time.monotonic() - wall0))
        return result

    def close(self) -> None:
        self.perception.close()


def walk(cell: InProcessCell, inputs: Mapping[str, Any],
         on_event=None) -> tuple[PlanRun, CellExecutor, list[PlanEvent]]:
    """Run the plan on ``cell`` to its outcome.

    Args:
        cell: the in-process cell, its scenario loaded.
        inputs: the plan's inputs.
        on_event: called with every :class:`PlanEvent` as it happens (the world is then where it ended).

    Returns:
        (the walk, the executor, the walk's events).
    """
    events: list[PlanEvent] = []

    def record(e: PlanEvent) -> None:
        events.append(e)
        if on_event is not None:
            on_event(e)

    task = tasks.load_task(PLAN)
    run = PlanRun(task, tasks.Library(), inputs, on_event=record)
    ex = CellExecutor(cell)
    try:
        run.run(ex)
    finally:
        ex.close()
    return run, ex, events


# ------------------------------------------------------------------ the plan's inputs (chosen by experiment)

#: Where ``bottle_1`` (seed 0) stands the bottle on the table, base frame (m): the plan's input, given as
#: a person would give it; the grasp is the only part that meets it.
BOTTLE_XY_M = (0.4231, 0.0405)
#: Height of the middle of the SDH2's pinch on the bottle's body (m; the body is 0.752-0.902): as low as
#: the thumb allows (below the pinch, it must clear the table), so that the holder's palm rises as little
#: as may be over the cap (it still stands 3 cm higher: see find_cap's radius in the plan).
PINCH_Z_M = 0.86
#: The pinch's pads around the bottle's axis: the middle of F1 and F3 in the hand frame (m; x off the
#: palm's axis as in unscrew.FINGERS_CENTRE, z where the open fingers' pads meet a 66 mm bottle).
PADS_IN_HAND_M = (0.019, 0.0, 0.13)
#: The holder's hand comes from this side of the bottle (yaw of the bottle-to-hand direction, deg): on the
#: line of the turner's pinch at its grasp yaw (120 deg), the holder's F1 and F3 across it, where the
#: Barrett's pinching fingers do not come. (From 90 and 50 deg, tried while the turner still came down in
#: its cylindrical preshape, the Barrett's fingers met the holder's F1 and F3.)
HOLDER_FROM_YAW_DEG = 120.0
#: Hand z pointing this far below the horizontal (deg): the thumb (F2, below the pinch and in its plane)
#: then stays behind the bottle instead of pushing its side.
HOLDER_TILT_DEG = 45.0
#: The grasp comes in from this far back along its direction (its MAX_DISTANCE), m.
GRASP_TRAVEL_M = 0.12
#: The holder's hand at the vantage (m): the bottle upright in front of the torso, its cap at about
#: (0.45, 0.0, 1.12), seen by the head camera, under the right hand's reach from above.
VANTAGE_M = (0.397, 0.091, 1.12)
#: Where the cap is expected at the vantage (its top, m): detect_cap's search centre.
CAP_NEAR_M = (0.45, 0.0, 1.123)
#: The turner's grasp yaw (rad; tests/test_primitive_unscrew.py's GRASP_YAW_RAD for the right hand).
CAP_YAW_RAD = math.radians(120.0)
#: The turner waits here (m) while perception looks: over the expected cap, its open fingertips 8 cm above
#: the cap, clear of the holder's palm; unscrew comes straight down from it.
TURNER_READY_M = (0.45, 0.0, 1.35)
#: The turner's hand over the cap's place on the table's right half (m): the cap, 12.5 cm under the palm,
#: 6 cm over the table; place comes down from there.
CAP_PLACE_M = (0.45, -0.30, 0.95)


def side_grasp_rotation(from_yaw_deg: float = HOLDER_FROM_YAW_DEG,
                        tilt_deg: float = HOLDER_TILT_DEG) -> np.ndarray:
    """(3, 3) the holder's hand for the side pinch: z toward the bottle's axis and down by ``tilt_deg``,
    y (the pinch, F1 to F3) horizontal across it, x up and toward the bottle (the thumb behind, below)."""
    toward = math.radians(from_yaw_deg + 180.0)
    h = np.array([math.cos(toward), math.sin(toward), 0.0])
    t = math.radians(tilt_deg)
    z = math.cos(t) * h - math.sin(t) * np.array([0.0, 0.0, 1.0])
    y = np.cross(h, [0.0, 0.0, 1.0])
    return np.column_stack([np.cross(y, z), y, z])


def pose(pos, rot: np.ndarray) -> list[float]:
    """(7,) hand pose from a position (3,) m and a rotation (3, 3)."""
    return [*(float(v) for v in pos), *(float(v) for v in rot_to_quat(rot))]


def plan_inputs() -> dict[str, Any]:
    """The plan's inputs for bottle_1 on the torso: no truth in them (see the constants)."""
    rot = side_grasp_rotation()
    pads = np.array([*BOTTLE_XY_M, PINCH_Z_M])
    at_bottle = pads - rot @ np.array(PADS_IN_HAND_M)
    down = down_rotation(CAP_YAW_RAD)
    return {"bottle_approach": pose(at_bottle - GRASP_TRAVEL_M * rot[:, 2], rot),
            "vantage": pose(VANTAGE_M, rot), "turner_ready": pose(TURNER_READY_M, down),
            "cap_near": list(CAP_NEAR_M), "cap_yaw": CAP_YAW_RAD,
            "cap_lift": [pose(TURNER_READY_M, down)], "cap_place_approach": pose(CAP_PLACE_M, down)}


# ------------------------------------------------------------------ judging (truth)

NODES = ["to_bottle", "hold", "show", "ready", "find_cap", "turn", "cap_away", "put_cap", "let_go"]
TABLE_TOP_Z_M = 0.75  # models/torso.xml: table_top at 0.73 m, 0.02 m half thick
#: The cap lies on the table: its origin (the seat of its skirt, 8.4 mm over its rim) this close to the top.
CAP_ON_TABLE_TOL_M = 0.015
#: The cap's seat on the neck above the bottle's origin (m; models/objects/bottle_1.xml, the nut).
CAP_SEAT_IN_BOTTLE_M = 0.1855
#: The cap came off its thread: it rose this much over its seat (tests/test_primitive_unscrew.py's).
REMOVED_RISE_M = 0.04
#: The cap is off the bottle: this far (m) from the bottle's neck, horizontally.
CAP_OFF_BOTTLE_M = 0.10
#: The cap ends within this of the place asked for (m, horizontally).
CAP_PLACE_TOL_M = 0.03
#: The bottle is still up in the left hand: its base this far above the table (m), ...
HELD_ABOVE_TABLE_M = 0.10
#: ... its axis within this of the vertical (deg), ...
HELD_TILT_DEG = 10.0
#: ... and it moved less than this relative to the hand since the vantage (m): it did not slip, ...
HELD_SLIP_M = 0.01
#: ... nor turned in the pinch under the twists' torque (deg; 1.5 deg measured for the whole unscrew).
HELD_TURN_DEG = 5.0
CAP_FOUND_TOL_M = 0.01  # perception's cap centre vs. the truth


def bottle_in_hand(cell: InProcessCell) -> tuple[np.ndarray, np.ndarray]:
    """The bottle's origin (3,) m and orientation (3, 3) in the holder's hand frame."""
    arm = cell.tick_of("left").arm
    rot = quat_to_rot(arm.ee_pose[3:])
    bottle = cell.world.truth().objects[0].pose
    return rot.T @ (np.array(bottle[:3]) - np.array(arm.ee_pose[:3])), rot.T @ quat_to_rot(bottle[3:])


def angle_deg(r: np.ndarray) -> float:
    """The angle of a rotation (3, 3), deg."""
    return math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(r)) - 1.0) / 2.0))))


def test_the_plan_and_its_inputs_are_valid_for_both_arms_of_the_torso():
    """What the broker checks before it runs the plan: the task and these inputs against the two
    embodiments' vocabularies, and the roles bound as the test binds them."""
    task, library = tasks.load_task(PLAN), tasks.Library()
    arms = ("torso/left", "torso/right")
    docs = {e: vocabulary.build(vocabulary.embodiment_for(e)).document() for e in arms}
    assert tasks.validate(task, library, list(docs.values()), plan_inputs()) == []
    bindings = {role: f"torso/{side}" for role, side in ROLES.items()}
    assert tasks.check_bindings(task, library, bindings, docs) == []


@pytest.mark.slow
def test_unscrew_bottle_runs_end_to_end_and_the_cap_ends_on_the_table():
    """Fig. 3.18 on the torso: grasp the bottle from the side, show it, find the cap, unscrew, put it down."""
    cell = InProcessCell(SCENARIO, seed=0)
    seen: dict[str, Any] = {}

    def on_event(e: PlanEvent) -> None:
        if e.kind == "event" and e.path[-1].endswith("/show"):
            seen["in_hand"] = bottle_in_hand(cell)
        if e.kind == "event" and e.path[-1].endswith("/find_cap"):
            seen["cap_seen"] = next(o.pose for o in cell.world.truth().objects if o.name.startswith("cap_"))
        if e.kind == "event" and e.path[-1].endswith("/turn"):
            seen["cap_after_turn"] = cell.world.truth().caps[0]
            seen["turned_in_hand"] = angle_deg(seen["in_hand"][1].T @ bottle_in_hand(cell)[1])

    t0 = time.monotonic()
    run, ex, events = walk(cell, plan_inputs(), on_event)
    wall = time.monotonic() - t0
    for r in ex.runs:
        print(f"{r.primitive:12s} {r.side:5s} {r.result.event:10s} {r.sim_s:6.1f} s sim "
              f"{r.wall_s:6.1f} s wall  {r.result.message}")
    assert run.outcome == "success", [(e.kind, e.name, e.detail) for e in events if e.kind != "entered"]
    assert [e.name for e in events if e.kind == "entered"] == NODES

    truth = cell.world.truth()
    bottle = next(o for o in truth.objects if o.name.startswith("obj_"))
    cap_body = next(o for o in truth.objects if o.name == truth.caps[0].name)
    cap = truth.caps[0]
    # perception found the cap where it was
    found = next(r for r in ex.runs if r.primitive == "detect_cap").result.outputs["cap_centre"]
    assert np.hypot(*(np.array(found[:2]) - seen["cap_seen"][:2])) < CAP_FOUND_TOL_M, found
    # the cap came off: free, risen off its thread, and away from the bottle
    assert cap.free and seen["cap_after_turn"].free, cap
    assert seen["cap_after_turn"].rise_m > REMOVED_RISE_M, seen["cap_after_turn"]
    neck = np.array(bottle.pose[:3]) + quat_to_rot(bottle.pose[3:]) @ [0.0, 0.0, CAP_SEAT_IN_BOTTLE_M]
    assert np.hypot(*(np.array(cap_body.pose[:2]) - neck[:2])) > CAP_OFF_BOTTLE_M
    # on the table, where it was put
    assert abs(cap_body.pose[2] - TABLE_TOP_Z_M) < CAP_ON_TABLE_TOL_M, cap_body.pose
    assert np.hypot(*(np.array(cap_body.pose[:2]) - CAP_PLACE_M[:2])) < CAP_PLACE_TOL_M, cap_body.pose
    # the bottle still up in the left hand, upright, not slipped
    assert bottle.pose[2] - TABLE_TOP_Z_M > HELD_ABOVE_TABLE_M, bottle.pose
    tilt = math.degrees(math.acos(min(1.0, quat_to_rot(bottle.pose[3:])[2, 2])))
    assert tilt < HELD_TILT_DEG, tilt
    assert np.linalg.norm(bottle_in_hand(cell)[0] - seen["in_hand"][0]) < HELD_SLIP_M
    assert seen["turned_in_hand"] < HELD_TURN_DEG, seen["turned_in_hand"]
    pads = [f.name for f in cell.tick_of("left").hand.fingers if f.in_contact]
    assert {"f1", "f3"} <= set(pads), pads
    turn = next(r for r in ex.runs if r.primitive == "unscrew").result
    print(f"twists {turn.outputs['twist_moves']}, cap rise {seen['cap_after_turn'].rise_m * 1e3:.1f} mm, "
          f"bottle turned {seen['turned_in_hand']:.1f} deg in the left hand, "
          f"cap at {np.round(cap_body.pose[:3], 3).tolist()}, found at {np.round(found, 3).tolist()}, "
          f"plan {cell.world.stamp_ns * 1e-9:.1f} s sim, {wall:.1f} s wall")


# ------------------------------------------------------------------ the same over Zenoh

ZCELL = "zunscrew"
def mp(endpoint: str, *args: str, timeout_s: float) -> subprocess.CompletedProcess:
    """``mp ARGS`` (``common.cli``) against the test's router and cell."""
    env = {**os.environ, "MP_CONNECT": endpoint, "MP_CELL": ZCELL}
    return subprocess.run([sys.executable, "-m", "common.cli", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout_s)


#: Wall seconds for the whole plan over the bus (lockstep runs at ~0.3x real time on a shared 2-core
#: machine: ~80 s of sim, with four drivers in the barrier)
ZENOH_PLAN_WALL_S = 1800.0


@pytest.mark.slow
@pytest.mark.long  # 715 s in CI on Dec. 22 (and past its 600 s result bound there): the plan's two roles over
# the bus are run by tests/test_plan_embodiments_over_zenoh.py, the unscrew by test_experiment_runs.py
def test_unscrew_bottle_over_zenoh_with_every_part_its_own_process(tmp_path):
    """Router, lockstep sim of bottle_1, both arms' and hands' drivers, both executors, perception and the
    broker as processes; ``mp submit --wait`` with holder=torso/left, turner=torso/right; judged on the
    sim's truth stream (read by the test only)."""
    latest: dict[str, Any] = {}
    with router() as endpoint, peer(endpoint) as session:
        lockstep = ["--clock", "lockstep"]
        services = [
            Service("services.sim", [*lockstep, "--wait-members", "4", "--period-ms", "2",
                                     "--scenario", SCENARIO, "--truth-every", "10"],
                    endpoint, ZCELL, tmp_path),
            *(Service(m, ["--side", s, *lockstep], endpoint, ZCELL, tmp_path)
              for s in ("left", "right") for m in ("services.arm", "services.hand")),
            Service("services.executor", ["--embodiment", "torso/left"], endpoint, ZCELL, tmp_path),
            Service("services.executor", ["--embodiment", "torso/right"], endpoint, ZCELL, tmp_path),
            # a ray-cast snapshot (no OpenGL here) takes seconds on a busy machine: more than the 5 s default
            Service("services.perception", ["--camera-timeout", "50"], endpoint, ZCELL, tmp_path),
            Service("services.broker", ["--db", str(tmp_path / "plans.sqlite")], endpoint, ZCELL, tmp_path),
        ]
        bus = Bus(session)
        subs = [bus.subscribe(keys.truth(ZCELL, "state"), TruthState, lambda m, _k: latest.update(truth=m)),
                bus.subscribe(keys.hand_state(ZCELL, "left"), HandState, lambda m, _k: latest.update(hand=m))]
        try:
            for name in ("arm-left", "arm-right", "hand-left", "hand-right", "executor-left",
                         "executor-right", "perception", "broker"):
                assert wait_alive(session, keys.alive(ZCELL, name), 120), name + "\n" + "\n".join(
                    s.log()[-2000:] for s in services)
            args = [f"--input={k}={json.dumps(v)}" for k, v in plan_inputs().items()]
            t0 = time.monotonic()
            out = mp(endpoint, "submit", PLAN, "--embodiment", "holder=torso/left",
                     "--embodiment", "turner=torso/right", *args, "--wait",
                     "--wall-timeout", str(ZENOH_PLAN_WALL_S), timeout_s=ZENOH_PLAN_WALL_S + 60)
            wall = time.monotonic() - t0
            print(out.stdout)
            assert out.returncode == 0, out.stdout + out.stderr + services[-1].log()[-3000:]
            entered = [line.split(": ")[-1] for line in out.stdout.splitlines() if line.startswith("entered")]
            assert entered == NODES, out.stdout
            time.sleep(1.0)  # a truth message after the last node
            truth, hand = latest["truth"], latest["hand"]
        finally:
            for s in subs:
                s.undeclare()
            codes = {f"{svc.module}#{i}": svc.stop() for i, svc in reversed(list(enumerate(services)))}
    bottle = next(o for o in truth.objects if o.name.startswith("obj_"))
    cap_body = next(o for o in truth.objects if o.name == truth.caps[0].name)
    assert truth.caps[0].free, truth.caps[0]
    assert abs(cap_body.pose[2] - TABLE_TOP_Z_M) < CAP_ON_TABLE_TOL_M, cap_body.pose
    assert np.hypot(*(np.array(cap_body.pose[:2]) - CAP_PLACE_M[:2])) < CAP_PLACE_TOL_M, cap_body.pose
    assert bottle.pose[2] - TABLE_TOP_Z_M > HELD_ABOVE_TABLE_M, bottle.pose
    tilt = math.degrees(math.acos(min(1.0, quat_to_rot(bottle.pose[3:])[2, 2])))
    assert tilt < HELD_TILT_DEG, tilt
    assert {"f1", "f3"} <= {f.name for f in hand.fingers if f.in_contact}, hand.fingers
    print(f"over Zenoh: cap at {np.round(cap_body.pose[:3], 3).tolist()}, {wall:.0f} s wall")
    assert all(c == 0 for c in codes.values()), codes
