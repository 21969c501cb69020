"""The chapter's primitives over real Zenoh, each service its own process, in the lockstep cell.

Router, sim (lockstep), the right arm and hand drivers, the right executor and a recorder run as
subprocesses; the test is one more peer.  It puts the hand where a scene needs it with the
``transport`` primitive (or, for the unscrew grasp, a joint trajectory straight to the arm driver,
from an IK solved here), runs the primitive under test with a ``run`` query, and judges it by
what any peer can see: the result, the feedback, the arm's state stream, the recorded MCAP trace,
and the sim's ground truth (``mp/<cell>/truth/**``, read by the test only).

These are the issue's behaviours end to end: the grasp's alignment on an off-axis cylinder (in the
trace), naive against robust on the thin stapler, the sliding grasp of the wood block, place and
release, slide in its force band, transport's velocity limit, box obstacle and collision stop, unscrew
of bottle 1, and the pick and place plan (on the other embodiments:
``tests/test_plan_embodiments_over_zenoh.py``).  The same control laws are tested tick by tick in the
in-process harness (``tests/test_primitive_*.py``); here the bus, the lockstep barrier and the process
boundaries are in the loop.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from common import keys
from common.geometry import down_rotation, rot_to_quat, yaw_of
from common.messages import (
    ArmState,
    HandCommand,
    JointTrajectoryCommand,
    PrimitiveFeedback,
    PrimitiveResult,
    ResetReply,
    ResetRequest,
    TruthState,
)
from common.service import Bus
from services.arm.kinematics import ArmKinematics
from services.executor.cli import run_primitive
from services.executor.primitives.unscrew import FINGERS_CENTRE, UnscrewParams
from services.hand.hands import KIND_OF_SIDE
from services.recorder.reading import Trace
from tests import test_primitive_unscrew as unscrew_scene
from tests.zenoh_helpers import ROOT, Service, peer, router, wait_alive

pytestmark = pytest.mark.slow  # about 10 minutes of wall time on a shared 2-core machine

CELL = "zprim"
SIDE = "right"
PERIOD_MS = "2"
WALL_TIMEOUT_S = 600.0  # wall seconds for one primitive's result (lockstep runs at ~0.3x real time)

# -- geometry of the scenes (models/*.xml, models/objects/*.xml)
TABLE_Z_M = 0.75
#: Fingertip from the palm frame along z, open: Barrett (right), SDH2 (left), parallel gripper (panda's arm)
FINGER_LENGTH_M = {"right": 0.144, "left": 0.175, "arm": 0.054}
CLEARANCE_M = 0.015  # fingertips this far above the object's top at the approach
TOP_M = {"grasp_cylinder": 0.12, "grasp_stapler": 0.032, "grasp_wood_block": 0.045}  # object heights
OFFSET_M = 0.03  # the issue's off-axis approach, along the hand x axis (the fingers' closing axis)
LIFT_M = 0.10
ABOVE_M = 0.08  # the hand comes down onto an approach pose from this much above it

# -- tolerances, in units
KNOCKED_M = 0.005  # an approach that moved the object more than this knocked it
ROSE_MIN_M = 0.07  # an object that rose this much of the 10 cm lift went up in the hand
STAYED_M = 0.01  # an object that rose less than this stayed on the table
PLACE_STOP_TOL_M = 0.002  # place stops within this of where the contact began
DRAG_TOL_M = 0.005  # release moves the placed object less than this
BAND_SHARE = 0.90  # slide: share of the samples in the force band
SPEED_OVERSHOOT = 0.05  # transport: a measured speed may exceed its limit by this fraction
REMOVED_RISE_M = 0.04  # a cap counts as removed above this rise over its seat
PLACE_NOISE_N = 0.3  # |F| after the tare, moving slowly: the contact began after the last sample under it
SPEED_NOISE_M_S = 0.002  # slack on a speed bound for per-tick finite differences
TRANSPORT_TOL_M = 0.0065  # transport's success tolerance plus the servo's drift after it
BOX_MARGIN_M = 0.03  # the hand frame stays this far outside a declared box
COLLISION_STEP_N = 30.0  # what the force may rise in the one tick past the threshold, pushing the table
STOPPED_RAD_S = 2e-3  # joint speeds once the arm has stopped

# -- the scenes' poses
SLIDE_M = 0.10  # the slide moves the block this far
SLIDE_PALM_Z_M = 0.945  # palm height of the hook over the block (F3 pressing on its top)


# ------------------------------------------------------------------ the cell


class Cell:
    """The test's peer: runs primitives, moves the arm, watches states, feedback and truth."""

    def __init__(self, session, runs: Path, endpoint: str = "", side: str = SIDE, robot: str = "torso"):
        self.session, self.bus, self.runs, self.endpoint = session, Bus(session), runs, endpoint
        self.side, self.robot = side, robot
        self.embodiment = f"{robot}/{side}"
        self.lock = threading.Lock()
        self.states: list[ArmState] = []
        self.feedback: list[PrimitiveFeedback] = []
        self.truth: TruthState | None = None
        self.subs = [
            self.bus.subscribe(keys.arm_state(CELL, side), ArmState, self._on_state),
            self.bus.subscribe(keys.truth(CELL, "state"), TruthState, self._on_truth),
            self.bus.subscribe(keys.executor_feedback(CELL, side), PrimitiveFeedback, self._on_feedback),
        ]
        self.kin = ArmKinematics.from_cell(side, robot)

    def _on_state(self, m: ArmState, _k) -> None:
        with self.lock:
            self.states.append(m)
            if len(self.states) > 200_000:
                del self.states[:100_000]

    def _on_truth(self, m: TruthState, _k) -> None:
        with self.lock:
            self.truth = m

    def _on_feedback(self, m: PrimitiveFeedback, _k) -> None:
        with self.lock:
            self.feedback.append(m)

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()

    # -- reading

    def state(self) -> ArmState:
        with self.lock:
            return self.states[-1]

    def states_between(self, t0_ns: int, t1_ns: int) -> list[ArmState]:
        with self.lock:
            return sorted({s.stamp_ns: s for s in self.states if t0_ns <= s.stamp_ns <= t1_ns}.values(),
                          key=lambda s: s.stamp_ns)

    def feedback_of(self, execution_id: str) -> list[PrimitiveFeedback]:
        with self.lock:
            return [f for f in self.feedback if f.execution_id == execution_id]

    def fresh_truth(self, after_ns: int, timeout_s: float = 30.0) -> TruthState:
        """The first truth stamped after ``after_ns`` (sim ns)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if self.truth is not None and self.truth.stamp_ns > after_ns:
                    return self.truth
            time.sleep(0.02)
        raise TimeoutError(f"no truth after {after_ns} ns")

    def object_pose(self, name: str = "", after_ns: int | None = None) -> np.ndarray:
        """(7,) pose of the scenario's object ``name`` (default: its first), from a fresh truth."""
        truth = self.fresh_truth(self.state().stamp_ns if after_ns is None else after_ns)
        objs = [o for o in truth.objects if not name or o.name == name]
        return np.array(objs[0].pose)

    # -- acting

    def reset(self, scenario: str, seed: int = 0) -> None:
        """The sim back to ``scenario``, the hand opened, the arm at home, a state after the reset seen."""
        self.hand(HandCommand(stamp_ns=0, tick=0, mode="position", targets=(0.0, 0.0, 0.0)))
        reply = self.bus.query(keys.sim_reset(CELL), ResetRequest(scenario=scenario, seed=seed), ResetReply,
                               timeout_s=30.0)
        assert reply.ok, reply.error
        self.fresh_truth(reply.stamp_ns)
        deadline = time.monotonic() + 30.0
        while self.state().stamp_ns <= reply.stamp_ns + 50_000_000:  # the arm has held still a moment
            assert time.monotonic() < deadline, "no arm state after the reset"
            time.sleep(0.02)

    def hand(self, cmd: HandCommand) -> None:
        self.bus.put(keys.hand_cmd(CELL, self.side), cmd)

    def run(self, primitive: str, **params) -> PrimitiveResult:
        """Run a primitive on the right executor; its result (asserted accepted and finished)."""
        answer, result = run_primitive(self.session, CELL, self.side, primitive, params, WALL_TIMEOUT_S)
        assert answer.accepted, answer.reason
        assert result is not None, f"{primitive}: no result within {WALL_TIMEOUT_S} s"
        return result

    def transport(self, target, timeout_s: float = 40.0, **params) -> PrimitiveResult:
        result = self.run("transport", target=[float(v) for v in target], timeout_s=timeout_s, **params)
        phases = [f.phase for f in self.feedback_of(result.execution_id)]
        assert result.event == "success", (result.event, result.message, result.measurements,
                                           result.outputs_json, phases)
        return result

    def approach(self, pose) -> None:
        """Transport to ``pose`` from above: planned to 8 cm over it, then straight down on-line.

        The planner's collision model is the cell without the scene's objects (the executor does not
        know them): a joint path straight to a pose just over an object may sweep a finger through it.
        """
        above = np.array(pose, dtype=float)
        above[2] += ABOVE_M
        self.transport(above)
        self.transport(pose, planning_distance_limit_m=2 * ABOVE_M)

    def lift(self, dz_m: float = LIFT_M) -> None:
        pose = np.array(self.state().ee_pose)
        pose[2] += dz_m
        self.transport(pose, planning_distance_limit_m=1.0)  # straight up, on-line

    def trajectory(self, q: np.ndarray, max_wall_s: float = 120.0) -> None:
        """Send a one-waypoint joint trajectory to the arm driver and wait until it is done."""
        t0 = self.state().stamp_ns
        self.bus.put(keys.arm_cmd(CELL, self.side, "trajectory"),
                     JointTrajectoryCommand(stamp_ns=t0, tick=self.state().tick,
                                            waypoints=(tuple(float(v) for v in q),), source="test"))
        deadline = time.monotonic() + max_wall_s
        started = False
        while time.monotonic() < deadline:
            st = self.state()
            started = started or st.mode == "trajectory"
            if started and st.mode != "trajectory":
                return
            time.sleep(0.05)
        raise TimeoutError("the trajectory did not finish")


@contextlib.contextmanager
def running_cell(side: str, logs: Path, runs: Path, robot: str = "torso"):
    """Router, lockstep sim of the cell model ``robot``, ``side``'s arm, hand and executor, and a recorder;
    the test's :class:`Cell`."""
    model = ["--cell-model", robot]
    with router() as endpoint, peer(endpoint) as session:
        services = [
            Service("services.sim", ["--clock", "lockstep", "--wait-members", "2", "--period-ms", PERIOD_MS,
                                     "--scenario", "empty", "--truth-every", "5", *model],
                    endpoint, CELL, logs),
            Service("services.arm", ["--side", side, "--clock", "lockstep", *model], endpoint, CELL, logs),
            Service("services.hand", ["--side", side, "--clock", "lockstep", *model], endpoint, CELL, logs),
            Service("services.executor", ["--embodiment", f"{robot}/{side}"], endpoint, CELL, logs),
            Service("services.recorder", ["--output-dir", str(runs), "--topics", keys.executor_all(CELL)],
                    endpoint, CELL, logs),
        ]
        c = None
        try:
            names = (*(keys.service(k, side) for k in keys.SIDE_SERVICES), "recorder")
            for svc, name in zip(services[1:], names, strict=True):
                assert wait_alive(session, keys.alive(CELL, name), 90), svc.log()
            c = Cell(session, runs, endpoint, side, robot)
            deadline = time.monotonic() + 30
            while not c.states:
                assert time.monotonic() < deadline, "no arm state"
                time.sleep(0.05)
            yield c
        finally:
            if c is not None:
                c.close()
            codes = {svc.module: svc.stop() for svc in reversed(services)}
        assert all(code == 0 for code in codes.values()), codes


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    logs, runs = tmp_path_factory.mktemp("zprim_logs"), tmp_path_factory.mktemp("zprim_runs")
    with running_cell(SIDE, logs, runs) as c:
        yield c


# ------------------------------------------------------------------ scene geometry


def home_yaw(c: Cell) -> float:
    """Yaw of the hand x axis at home (the hand points down there)."""
    return yaw_of(c.state().ee_pose[3:])


def top_approach(c: Cell, scenario: str, offset_m: float = 0.0) -> list[float]:
    """Approach pose (7,) above the object, hand x across an elongated object's long side, offset along x."""
    obj = c.object_pose()
    yaw = home_yaw(c)
    if scenario != "grasp_cylinder":  # the fingers close along hand x: put x across the long side
        yaw = (yaw_of(obj[3:]) + math.pi / 2 + math.pi / 2) % math.pi - math.pi / 2
    rot = down_rotation(yaw)
    pos = obj[:3] + [0, 0, TOP_M[scenario] + FINGER_LENGTH_M[c.side] + CLEARANCE_M] + offset_m * rot[:, 0]
    return [*pos, *rot_to_quat(rot).tolist()]


def grasp_and_lift(c: Cell, scenario: str, primitive: str, offset_m: float = 0.0, **params):
    """Reset to ``scenario``, transport to the approach, grasp, lift 10 cm; (result, object rise m)."""
    c.reset(scenario)
    approach = top_approach(c, scenario, offset_m)
    start = c.object_pose()
    c.approach(approach)
    before = c.object_pose()
    # what a failed grasp needs to be told apart: the object knocked on the way, or the hand elsewhere
    moved = float(np.linalg.norm(before[:3] - start[:3]))
    assert moved < KNOCKED_M, f"the approach moved the {scenario} object {moved * 1000:.1f} mm"
    hand_xy = np.array(c.state().ee_pose[:2])
    result = c.run(primitive, approach=approach, timeout_s=60.0, **params)
    if result.event != "success":
        phases = [f.phase for f in c.feedback_of(result.execution_id)]
        seq = [ph for i, ph in enumerate(phases) if i == 0 or ph != phases[i - 1]]
        end_xy = np.array(c.state().ee_pose[:2])
        result = dataclasses.replace(result, message=(
            f"{result.message} [hand xy {hand_xy.round(4).tolist()} -> {end_xy.round(4).tolist()} "
            f"vs object xy {before[:2].round(4).tolist()}, "
            f"approach xy {np.round(approach[:2], 4).tolist()}; phases {seq}; measurements "
            f"{ {k: round(v, 4) for k, v in result.measurements.items()} }; outputs {result.outputs_json}]"))
    c.lift()
    after = c.object_pose()
    return result, float(after[2] - before[2])


# ------------------------------------------------------------------ grasp


TRACE_WAIT_S = 60.0  # wall seconds for the recorder to have written an execution's result to its MCAP


def recorded(cell: Cell, execution_id: str) -> tuple[list[str], list[dict]]:
    """(feedback phases, results) of one execution in the recorder's MCAP, read while it records.

    The recorder closes a chunk at least every second, later on a loaded machine: read again until the
    execution's result is in the file.
    """
    deadline = time.monotonic() + TRACE_WAIT_S
    while True:
        phases, results = [], []
        for path in sorted(cell.runs.glob("*.mcap")):
            for rec in Trace(str(path)).messages(keys.executor_all(CELL)):
                msg = json.loads(rec.data)
                if msg.get("execution_id") != execution_id:
                    continue
                if rec.channel.topic == keys.executor_feedback(CELL, cell.side):
                    phases.append(msg["phase"])
                elif rec.channel.topic == keys.executor_result(CELL, cell.side):
                    results.append(msg)
        if results or time.monotonic() > deadline:
            return phases, results
        time.sleep(0.5)


def test_grasp_aligns_on_an_off_axis_cylinder_and_the_trace_shows_it(cell):
    # (it failed 3 in 19 runs, 2026-12-12/13: after one alignment a fingertip on the rim, 2 cm off the axis,
    # read a lever of 3.0 cm and 0.050 N m, both on the edge of the grasp's band and threshold; those are
    # 2.5 cm and 0.03 N m now)
    result, rose = grasp_and_lift(cell, "grasp_cylinder", "grasp", offset_m=OFFSET_M)
    assert result.event == "success", result.message
    corrections = json.loads(result.outputs_json)["corrections"]
    assert corrections["alignment"] >= 1, corrections
    assert rose > ROSE_MIN_M, f"the cylinder rose {rose:.3f} m"
    # the recorder's MCAP has the execution's feedback in the align phase and its result
    phases, results = recorded(cell, result.execution_id)
    assert "align" in phases, sorted(set(phases))
    assert phases.index("align") < len(phases) - 1 - phases[::-1].index("sliding")  # aligned, then closed
    assert [r["event"] for r in results] == ["success"]


def test_naive_grasp_fails_on_the_thin_stapler_where_grasp_succeeds(cell):
    naive, rose = grasp_and_lift(cell, "grasp_stapler", "naive_grasp", offset_m=OFFSET_M)
    assert naive.event != "success" or rose < STAYED_M, naive.message
    assert rose < STAYED_M, f"naive: the stapler rose {rose:.3f} m"
    robust, rose = grasp_and_lift(cell, "grasp_stapler", "grasp", offset_m=OFFSET_M)
    assert robust.event == "success", robust.message
    assert rose > ROSE_MIN_M, f"robust: the stapler rose {rose:.3f} m"


def test_sliding_grasp_picks_up_the_wood_block(cell):
    result, rose = grasp_and_lift(cell, "grasp_wood_block", "grasp")
    assert result.event == "success", result.message
    assert json.loads(result.outputs_json)["corrections"]["sliding"] >= 1
    assert rose > ROSE_MIN_M, f"the block rose {rose:.3f} m"


# ------------------------------------------------------------------ place and release


def window(c: Cell, result: PrimitiveResult) -> list[ArmState]:
    """The arm states of a primitive's run: from its first tick to its outcome."""
    return c.states_between(result.stamp_ns - round(result.duration_s * 1e9), result.stamp_ns)


def test_place_stops_at_the_contact_and_release_leaves_the_object(cell):
    cell.reset("grasp_cylinder")
    approach = top_approach(cell, "grasp_cylinder")
    cell.approach(approach)
    assert cell.run("grasp", approach=approach, timeout_s=60.0).event == "success"
    cell.lift(0.04)
    place = cell.run("place", timeout_s=60.0)
    assert place.event == "success", place.message
    states = window(cell, place)
    forces = np.array([np.linalg.norm(s.wrench[:3]) for s in states])
    hit = int(np.argmax(forces >= 5.0))
    assert forces[hit] >= 5.0, f"peak {forces.max():.2f} N"
    onset = int(np.flatnonzero(forces[:hit] <= PLACE_NOISE_N)[-1]) + 1  # the contact began here
    stop = np.array(states[-1].ee_pose[:3])
    assert np.linalg.norm(stop - np.array(states[onset].ee_pose[:3])) < PLACE_STOP_TOL_M
    assert forces.max() < 2 * 5.0, f"peak {forces.max():.2f} N, threshold 5 N"
    placed = cell.object_pose()
    assert abs(placed[2] - TABLE_Z_M) < 0.005, f"the cylinder stands at z {placed[2]:.4f} m"  # on the table
    release = cell.run("release", timeout_s=30.0)
    assert release.event == "success", release.message
    after = cell.object_pose()
    assert np.linalg.norm(after[:3] - placed[:3]) < DRAG_TOL_M, after[:3] - placed[:3]


# ------------------------------------------------------------------ slide


def test_slide_keeps_the_normal_force_in_band_while_moving_the_block(cell):
    cell.reset("grasp_wood_block")
    before = cell.object_pose()
    q = cell.state().ee_pose[3:]
    start = (before[0] + 0.05, before[1], SLIDE_PALM_Z_M)  # F3 (hand -x, down in the hook) over the block
    target = [start[0] + SLIDE_M + 0.02, start[1], start[2]]  # +2 cm: the finger bends before the block moves
    result = cell.run("slide", approach=[*start, *q], target_position=target, aperture=0.3,
                      target_velocity_m_s=0.01, timeout_s=40.0)
    assert result.event == "success", result.message
    sliding = [f.stamp_ns for f in cell.feedback_of(result.execution_id) if f.phase == "sliding"]
    states = cell.states_between(min(sliding), max(sliding))
    fn = np.array([s.wrench_base[2] for s in states])
    assert fn.size > 500
    share = float(np.mean((fn >= 5.0) & (fn <= 9.0)))
    assert share >= BAND_SHARE, f"only {share:.1%} of {fn.size} samples in [5, 9] N"
    after = cell.object_pose()
    assert after[0] - before[0] >= SLIDE_M, f"the block moved {after[0] - before[0]:.3f} m"
    assert abs(after[2] - before[2]) < 0.005  # slid on the table, not lifted or pushed into it


# ------------------------------------------------------------------ transport


#: Sim seconds of arm states a check after a stop reads, and wall seconds it waits for them (the lockstep
#: runs well under real time on a loaded machine: a fixed 1 s wall sleep saw no state, Dec. 20)
SETTLE_SIM_S, SETTLE_WALL_S = 0.5, 60.0


def wait_states(c: Cell, t0_ns: int, t1_ns: int) -> list[ArmState]:
    """The arm states stamped in [t0_ns, t1_ns] once the stream has gone SETTLE_SIM_S past t0_ns."""
    deadline = time.monotonic() + SETTLE_WALL_S
    while time.monotonic() < deadline and not c.states_between(t0_ns + int(SETTLE_SIM_S * 1e9), t1_ns):
        time.sleep(0.05)
    return c.states_between(t0_ns, t1_ns)


def speeds(states: list[ArmState]) -> np.ndarray:
    """Hand speeds (m/s) between consecutive states, from their poses and stamps."""
    p = np.array([s.ee_pose[:3] for s in states])
    t = np.array([s.stamp_ns for s in states]) * 1e-9
    return np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)


def test_transport_keeps_its_velocity_limit(cell):
    cell.reset("empty")
    limit = 0.05
    target = np.array(cell.state().ee_pose)
    target[1] += 0.15  # toward the torso's midline
    result = cell.transport(target, velocity_limits=[limit] * 3 + [0.5] * 3, timeout_s=20.0)
    v = speeds(window(cell, result))
    assert v.max() <= limit * (1 + SPEED_OVERSHOOT) + SPEED_NOISE_M_S, f"max {v.max():.4f} m/s"
    assert np.median(v[len(v) // 4: len(v) // 2]) > 0.9 * limit  # it did travel at the limit
    assert np.linalg.norm(np.array(cell.state().ee_pose[:3]) - target[:3]) < TRANSPORT_TOL_M


def test_transport_goes_around_a_box(cell):
    cell.reset("empty")
    box = {"type": "box", "center": [0.6, -0.2, 0.9], "half_size": [0.05, 0.05, 0.15]}
    target = np.array(cell.state().ee_pose)
    target[1] += 0.4  # the box stands between the hand and its target
    result = cell.transport(target, obstacles=[box], planning_distance_limit_m=1.0, stall_time_s=0.5,
                            timeout_s=40.0)
    phases = [f.phase for f in cell.feedback_of(result.execution_id)]
    assert "online" in phases and "executing" in phases, sorted(set(phases))  # the field, then a plan
    p = np.array([s.ee_pose[:3] for s in window(cell, result)])
    inside = np.all(np.abs(p - box["center"]) <= np.array(box["half_size"]) + BOX_MARGIN_M, axis=1)
    assert not inside.any(), p[inside][:3]
    assert np.linalg.norm(p[-1] - target[:3]) < TRANSPORT_TOL_M


def test_transport_stops_on_a_collision_force(cell):
    cell.reset("empty")
    target = np.array(cell.state().ee_pose)
    target[2] -= 0.5  # 25 cm below the table top
    result = cell.run("transport", target=target.tolist(), planning_distance_limit_m=1.0,
                      velocity_limits=[0.05] * 6, timeout_s=20.0)
    assert result.event == "collision", result.message
    assert result.measurements["force_n"] >= 15.0
    forces = [np.linalg.norm(s.wrench[:3]) for s in window(cell, result)[:-1]]
    assert max(forces) < 15.0 + COLLISION_STEP_N  # it stopped at the first tick above (one tick's rise)
    settled = wait_states(cell, result.stamp_ns + 200_000_000, result.stamp_ns + 10**12)
    assert settled and max(np.max(np.abs(s.qd)) for s in settled) < STOPPED_RAD_S


# ------------------------------------------------------------------ unscrew


def cap_of(c: Cell) -> tuple[np.ndarray, object]:
    """(pose (7,) of the scenario's cap body, its CapTruth), from a fresh truth."""
    truth = c.fresh_truth(c.state().stamp_ns)
    cap = truth.caps[0]
    return np.array(next(o.pose for o in truth.objects if o.name == cap.name)), cap


def hand_over_cap(c: Cell) -> None:
    """Pinch preshape, then joint trajectories above the cap and down to the pinch pose.

    The same pose and IK as the in-process unscrew tests (``tests/test_primitive_unscrew.py``): the
    middle of the pinching fingers on the cap's axis, the wrist bent the way the twists stay clear of
    the arm's own links.
    """
    cap_pose, _ = cap_of(c)
    rot = down_rotation(unscrew_scene.GRASP_YAW_RAD[SIDE])
    centre = np.array([*FINGERS_CENTRE[(KIND_OF_SIDE[SIDE], "pinch")], 0.0])
    grasp = cap_pose[:3] + [0.0, 0.0, unscrew_scene.GRASP_HEIGHT_M[SIDE]] - rot @ centre
    c.hand(HandCommand(stamp_ns=0, tick=0, mode="preshape", preshape="pinch",
                       aperture=UnscrewParams().release_aperture))
    home = np.array(c.state().q)
    pref = home.copy()
    pref[5] = unscrew_scene.PREFERRED_J6_RAD
    q = unscrew_scene.solve_ik(c.kin, home, grasp, rot, pref)
    above = grasp + [0.0, 0.0, unscrew_scene.PRE_GRASP_LIFT_M]
    c.trajectory(unscrew_scene.solve_ik(c.kin, q, above, rot, pref))
    c.trajectory(q)
    reached = np.array(c.state().ee_pose[:3])
    assert np.linalg.norm(reached - grasp) < 0.003, f"hand at {reached}, not at {grasp}"


#: Bottle 2 over Zenoh ended ``cap_lost`` (4 losses in a row) in CI on 2026-12-13 and once before, and passed
#: 4 of 4 runs here since; in process it passes from 8 perturbed starts (+-1, +-2 mm, 0 or 7 idle ticks). The
#: failure message now says where the last loss happened and how far the re-centring moved the hand.
UNSTABLE_BOTTLE_2 = pytest.mark.unstable


#: Bottle 5 is unscrewed in process on the left hand (tests/test_primitive_unscrew.py); over Zenoh it
#: added 3 min to CI.
# (329 s in CI on Dec. 22: the unscrew over the bus runs in tests/test_experiment_runs.py)
@pytest.mark.long
@pytest.mark.parametrize("bottle", ["held_bottle_1",
                                    pytest.param("held_bottle_2", marks=UNSTABLE_BOTTLE_2)])
def test_unscrew_removes_the_cap(cell, bottle):
    cell.reset(bottle)
    hand_over_cap(cell)
    result = cell.run("unscrew", timeout_s=200.0)
    assert result.event == "success", f"{result.message}; outputs {result.outputs_json}"
    _, cap = cap_of(cell)
    assert cap.free and cap.rise_m > REMOVED_RISE_M, cap
    outputs = json.loads(result.outputs_json)
    assert outputs["twist_moves"] >= math.floor(cap.turns_to_free * 360.0 / 30.0)
    cell.run("release", timeout_s=20.0)


# ------------------------------------------------------------------ a plan


#: B is 15 cm from A along base y, toward the torso's midline
PLACE_SHIFT_M = {"right": (0.0, 0.15, 0.0), "left": (0.0, -0.15, 0.0), "arm": (0.0, 0.15, 0.0)}
PLACE_TOL_M = 0.02  # the object stands this close to B (m, in the table plane)
#: The cylinder's scenario seed per side: on that hand's half of the table
CYLINDER_SEED = {"right": 0, "left": 3, "arm": 0}
#: The plan's ``grasp_preshape`` per side (others: the plan's default, the hand's own preshape).  The SDH2's
#: finger circle (5.2 cm across inside) is narrower than the 7 cm cylinder: closed from its cylindrical
#: preshape, the thumb and the two fingers rest unevenly on the rim and push the cylinder off; the pinch
#: (F1 and F3 opposed) clamps the rim between them, its middle (FINGERS_CENTRE) over the cylinder's axis.
GRASP_PRESHAPE = {"left": "pinch"}


def pick_and_place_a_to_b(cell: Cell) -> None:
    """``mp plan run plans/pick_and_place.yaml`` on ``cell.side``: validated against the executor's
    vocabulary, walked node by node over the bus; the cylinder ends standing at B."""
    cell.reset("grasp_cylinder", seed=CYLINDER_SEED[cell.side])
    a = cell.object_pose()
    preshape = GRASP_PRESHAPE.get(cell.side)
    centre = FINGERS_CENTRE[(KIND_OF_SIDE[cell.side], preshape)] if preshape else (0.0, 0.0)
    approach = top_approach(cell, "grasp_cylinder", offset_m=-centre[0])
    above = [*(np.array(approach[:3]) + [0, 0, ABOVE_M]), *approach[3:]]
    shift = PLACE_SHIFT_M[cell.side]
    place = [*(np.array(approach[:3]) + shift + [0, 0, 0.02]), *approach[3:]]
    env = {**os.environ, "MP_CONNECT": cell.endpoint, "MP_CELL": CELL}
    args = ["plan", "run", "plans/pick_and_place.yaml", "--embodiment", cell.embodiment,
            "--input", f"object_approach={json.dumps(approach)}",
            "--input", f"place_approach={json.dumps(place)}",
            "--input", f"approach_waypoints={json.dumps([above])}",
            "--input", f"carry_waypoints={json.dumps([above])}"]
    if preshape:
        args += ["--input", f"grasp_preshape={preshape}"]
    out = subprocess.run([sys.executable, "-m", "common.cli", *args], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=1200)
    assert out.returncode == 0, out.stdout + out.stderr
    entered = [line.split(": ")[-1] for line in out.stdout.splitlines() if line.startswith("entered")]
    assert entered == ["to_object", "grasp", "carry", "put_down", "let_go"], out.stdout
    assert "outcome: success" in out.stdout
    b = cell.object_pose()
    target = np.array(a[:3]) + shift
    assert np.linalg.norm(b[:2] - target[:2]) < PLACE_TOL_M, f"at {b[:3]}, B at {target}"
    assert abs(b[2] - a[2]) < 0.005, "the cylinder stands on the table"


@pytest.mark.long  # 351 s in CI on Dec. 22: the same plan runs over the bus on the left arm and the panda
def test_the_pick_and_place_plan_moves_the_cylinder_from_a_to_b(cell):
    pick_and_place_a_to_b(cell)
