"""One grasp trial (Sec. 3.4.1) on one cell over the bus, judged from the sim's ground truth.

The harness is one more peer of the cell.  It drives the right executor primitive by primitive (as
``mp run`` does) and reads what any peer may: results, the arm's states, and -- as the evaluator, never
passed to a primitive -- the cell's truth stream ``mp/<cell>/truth/state``:

1. a recorder for this trial alone (its MCAP file is the trial's trace), the hand opened, the sim reset
   to ``grasp_<object>`` with the trial's scenario seed (the arm back at home);
2. ``approach_vector`` (strategy ``vision``: the head camera, perception's clusters and approach vectors,
   the trial's seed; ``error`` per the condition);
3. ``transport`` to the waypoint above the approach (planned), then down onto the approach (on-line);
   a contact on the way down ends that move early, and the grasp starts where the hand stopped;
4. the grasp (``grasp`` with the condition's switches, or ``naive_grasp``), the chapter's defaults;
5. ``transport`` straight up :data:`~services.experiment.protocol.LIFT_M`, then the hand held still
   :data:`~services.experiment.protocol.HOLD_S` of sim time;
6. the verdict: stable when the object's origin, in the hand frame, stayed within
   :data:`~services.experiment.protocol.STABLE_REL_M` of where it was when the lift began, over the lift
   and the hold (and the hand did rise);
7. ``release``; the recorder stopped, its file named after the trial.

A cell that dies under a trial (a liveliness token gone, an executor that stops answering) raises
:class:`CellDied`: the harness restarts the cell and runs the trial again.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from common import codec, keys
from common.geometry import down_rotation, quat_to_rot, rot_to_quat, yaw_of
from common.messages import (
    ArmState,
    HandCommand,
    PrimitiveResult,
    ResetReply,
    ResetRequest,
    ResumeReply,
    TruthState,
)
from common.scenario import cell_table
from common.service import Bus
from services.broker.bus_executor import BusExecutor
from services.broker.runner import NodeResult, PlanRun
from services.executor.cli import run_primitive
from services.executor.primitives import approach_error
from services.experiment import empty_box, protocol
from services.experiment.box_truth import box_judge
from services.experiment.cells import EMBODIMENT, ROOT, SIDE, AliveWatch, child_env
from services.experiment.empty_box import Supervisor

log = logging.getLogger(__name__)

#: Wall seconds to wait for one primitive's result (lockstep runs at a fraction of real time here).
PRIMITIVE_WALL_S = 900.0
#: Sim seconds each primitive may take (its ``timeout_s``).
APPROACH_VECTOR_S = 60.0
TRANSPORT_S = 40.0
GRASP_S = 60.0
RELEASE_S = 10.0
#: Starts of the transport to the waypoint over the approach (a planned path may brush the table or the
#: object, which the planner does not know: measured, 30.8 N on the way to an approach tilted by the error).
TRANSPORT_ATTEMPTS = 2
#: The lift's position tolerance, m (transport's default 5 mm would stop it at 9.5 cm).
LIFT_TOL_M = 0.001
#: The waypoint over the approach, m above it (``approach_vector``'s ``above_m``): the hand comes down onto
#: the approach from there, straight, on-line.
ABOVE_M = 0.10
#: The waypoints tried, in turn, when the one over the approach has no IK (the spray can's approach tilted
#: 21 deg by the error, near the right shoulder: out of reach above 7 cm over it, and at 5 cm its open
#: fingers are within the clearance of the can): these fractions of the way from the approach to it.
NEARER_WAYPOINT_FRACTIONS = (0.7, 0.5)
#: The unscrew trial (Sec. 3.4.2, one arm: the bottle held by its scenario's fixture): the sim seconds
#: allowed the unscrew (the chapter's 30 deg twists: 17-23 of them measured on bottles 1, 2 and 5) and the
#: cap's carry, put-down and let-go.
UNSCREW_S = 240.0
PLACE_S = 30.0
#: The turner's grasp yaw at the cap (rad; tests/test_primitive_unscrew.py's GRASP_YAW_RAD for the right
#: hand: the twists turn it up to 45 deg further, a sweep in which the wrist's links stay clear).
CAP_YAW_RAD = math.radians(120.0)
#: detect_cap's search radius around the bottle's top (m): the bottle's neck and cap, not its shoulders.
CAP_RADIUS_M = 0.05
#: Where the cap goes (m, base frame): over the table's right half, well away from the held bottle on the
#: left half; ``place`` comes down from there (plans/unscrew_bottle.yaml's cap_place_approach).
CAP_PLACE_M = (0.45, -0.20, 0.95)
#: The carry first lifts the freed cap this much straight up (m, the on-line controller): the planned
#: joint path to CAP_PLACE_M dips as it swings, and from the unscrew's 4 cm pull it dipped 28 mm and
#: knocked the cap against the bottle's neck at 40-49 N (bottle 2/01, both conditions, d02c507).
CAP_LIFT_M = 0.06
#: Wall seconds for one node of the empty_box plan.
NODE_WALL_S = 900.0
#: The perceived object as the planner's obstacle on the way to the waypoint over it: its footprint's
#: circumscribed square and its height, this much larger each way (m).  The planner knew only the table: a
#: path to the waypoint met the speaker at 122 N (Dec. 2026).
OBJECT_OBSTACLE_MARGIN_M = 0.01
#: Wall seconds for a query (reset, ...) and for the recorder to start and stop.
QUERY_S = 60.0
#: Sim seconds the scene settles after a reset before the clock is held for the first primitive: at least
#: one truth sample (the sim publishes one every 10 ticks) falls in it at any control period up to 10 ms.
RESET_SETTLE_S = 0.1
#: Wall seconds the held clock waits for the first primitive before it goes on by itself.
RESET_HOLD_S = 10.0
#: A truth sample this much older than the newest state (ns) still tells what the supervisor asks (which
#: objects are in the box): the sim publishes one every 10 ticks, and the cell may be held at a result's
#: tick (the executor keeps it for the next node), so a newer one may not come before the next node.
TRUTH_LAG_NS = 100_000_000
RECORDER_UP_S = 60.0
RECORDER_STOP_S = 30.0
#: Wall seconds for a fresh state or truth sample.
STATE_WAIT_S = 120.0
#: The recorder leaves out the lockstep acks, the device level and the clock: the driver states carry the
#: same motion at the same rate, at a fraction of the file.  It subscribes to the other groups rather than to
#: everything less these (``--exclude``): Zenoh would still deliver the 4 in 5 samples it drops, and that
#: delivery was most of its CPU (the liveliness tokens, ``alive``, it records by a subscriber of their own).
TRACE_LEFT_OUT = ("lockstep", "hw", "clock", "alive")


def trace_topics(cell: str) -> list[str]:
    """The key expressions a trial's recorder subscribes to: every group of the cell's key space but
    :data:`TRACE_LEFT_OUT`."""
    return [keys.group(cell, g) for g in keys.GROUPS if g not in TRACE_LEFT_OUT]


#: The outcomes that are a success: the grasp's, and the whole unscrew task's.
SUCCESSES = ("stable", "cap_placed", "emptied")
#: Arm states kept for the verdict (at 250 Hz: over a minute of sim time).
STATES_KEPT = 20_000

_NS = 1_000_000_000


class CellDied(RuntimeError):
    """The cell stopped answering or one of its services went away under a trial."""


class TrialRecorder:
    """``python -m services.recorder`` for one trial: ``<traces>/<trial>.mcap``.

    Every recorder not yet stopped is in :attr:`live`, so that a run interrupted while its worker threads
    are inside trials stops them too (:func:`stop_live_recorders`): each runs in its own process group, out
    of reach of the signal that stopped the run, and a daemon worker thread dies without its ``finally``.
    """

    live: set[TrialRecorder] = set()
    _live_lock = threading.Lock()

    def __init__(self, session: zenoh.Session, endpoint: str, cell: str, traces: Path, stem: str,
                 scenario: str, seed: int, log: Path):
        self.traces, self.stem = traces, stem
        self._stopped, self._trace = False, None  # stop()'s: once, and its trace's path
        self._stop_lock = threading.Lock()
        self.tmp_dir = traces / f".{stem}"
        self.tmp_dir.mkdir(parents=True, exist_ok=True)
        self._log = open(log, "ab")  # noqa: SIM115 -- closed in stop()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.recorder", "--output-dir", str(self.tmp_dir), "--scenario",
             scenario, "--seed", str(seed), "--topics", *trace_topics(cell)],
            cwd=ROOT, env=child_env({"MP_CELL": cell, "MP_CONNECT": endpoint}),
            stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True)
        with TrialRecorder._live_lock:
            TrialRecorder.live.add(self)
        deadline = time.monotonic() + RECORDER_UP_S
        while not _alive(session, cell, "recorder"):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise CellDied(f"the trial's recorder did not come up (exit {self.proc.returncode})")
            time.sleep(0.2)

    def stop(self) -> Path | None:
        """Stop it (SIGINT: the file is finished whole) and move the file to ``<traces>/<stem>.mcap``; the
        file's path (None without one).  Again, from any thread: nothing more, the same path."""
        with self._stop_lock:
            if not self._stopped:
                self._trace = self._stop()
                self._stopped = True
                with TrialRecorder._live_lock:
                    TrialRecorder.live.discard(self)
            return self._trace

    def _stop(self) -> Path | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(RECORDER_STOP_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        files = sorted(self.tmp_dir.glob("*.mcap"))
        out = None
        if files:
            out = self.traces / f"{self.stem}.mcap"
            files[-1].replace(out)
        for f in self.tmp_dir.iterdir():
            f.unlink()
        self.tmp_dir.rmdir()
        return out


def stop_live_recorders() -> int:
    """Stop every trial recorder not yet stopped (a run interrupted mid-trial); how many were."""
    with TrialRecorder._live_lock:
        recorders = list(TrialRecorder.live)
    for r in recorders:
        r.stop()
    return len(recorders)


def _alive(session: zenoh.Session, cell: str, name: str) -> bool:
    return any(r.ok is not None for r in session.liveliness().get(keys.alive(cell, name), timeout=1.0))


class Observer:
    """The arm's states and the truth of one cell, as the verdict needs them (stamp-matched)."""

    def __init__(self, session: zenoh.Session, cell: str):
        self._lock = threading.Lock()
        self.poses: collections.OrderedDict[int, tuple[float, ...]] = collections.OrderedDict()
        self.last_state: ArmState | None = None
        self.truths: list[TruthState] = []
        bus = Bus(session)
        self._subs = [bus.subscribe(keys.arm_state(cell, SIDE), ArmState, self._on_state),
                      bus.subscribe(keys.truth(cell, "state"), TruthState, self._on_truth)]

    def _on_state(self, m: ArmState, _k: str) -> None:
        with self._lock:
            self.last_state = m
            self.poses[m.stamp_ns] = m.ee_pose
            while len(self.poses) > STATES_KEPT:
                self.poses.popitem(last=False)

    def _on_truth(self, m: TruthState, _k: str) -> None:
        with self._lock:
            self.truths.append(m)
            if len(self.truths) > 4 * STATES_KEPT:
                del self.truths[: STATES_KEPT]

    def state(self) -> ArmState | None:
        with self._lock:
            return self.last_state

    @staticmethod
    def _poll(get, abort: threading.Event, missing: str):
        """``get()`` once it is not None (polled), or CellDied saying ``missing`` after STATE_WAIT_S."""
        deadline = time.monotonic() + STATE_WAIT_S
        while True:
            got = get()
            if got is not None:
                return got
            if abort.is_set() or time.monotonic() > deadline:
                raise CellDied(missing)
            time.sleep(0.02)

    def wait_state_after(self, stamp_ns: int, abort: threading.Event) -> ArmState:
        def newer():
            st = self.state()
            return st if st is not None and st.stamp_ns > stamp_ns else None
        return self._poll(newer, abort, f"no arm state after sim time {stamp_ns / _NS:.3f} s")

    def wait_truth_after(self, stamp_ns: int, abort: threading.Event) -> TruthState:
        def newer():
            with self._lock:
                t = self.truths[-1] if self.truths else None
            return t if t is not None and t.stamp_ns > stamp_ns else None
        return self._poll(newer, abort, f"no truth after sim time {stamp_ns / _NS:.3f} s")

    def pose_at(self, stamp_ns: int, abort: threading.Event) -> tuple[float, ...]:
        """The hand pose (7,) of the arm state stamped ``stamp_ns`` (e.g. a primitive's last tick), waiting
        for it: not the newest state, which is a tick or more later or earlier as the wall time goes."""
        def exact():
            with self._lock:
                return self.poses.get(stamp_ns)
        return self._poll(exact, abort, f"no arm state at sim time {stamp_ns / _NS:.3f} s")

    def pairs(self, t0_ns: int, t1_ns: int, name: str) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """(stamp, hand pose (7,), object pose (7,)) for every truth sample in [t0, t1] with an arm state of
        the same stamp."""
        with self._lock:
            truths = [t for t in self.truths if t0_ns <= t.stamp_ns <= t1_ns]
            poses = dict(self.poses)
        out = []
        for t in truths:
            hand = poses.get(t.stamp_ns)
            obj = object_pose(t, name)
            if hand is not None and obj is not None:
                out.append((t.stamp_ns, np.array(hand, dtype=float), obj))
        return out

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def object_pose(truth: TruthState, name: str) -> np.ndarray | None:
    """(7,) pose of the object ``name`` in ``truth`` (its only object if none has that name)."""
    objs = [o for o in truth.objects if o.name == name] or list(truth.objects[:1])
    return np.array(objs[0].pose, dtype=float) if objs else None


def in_hand(hand: np.ndarray, obj: np.ndarray) -> np.ndarray:
    """The object's origin (3,) in the hand frame, m, from the hand's and the object's poses (7,)."""
    return quat_to_rot(hand[3:]).T @ (obj[:3] - hand[:3])


def judge(pairs: list[tuple[int, np.ndarray, np.ndarray]]) -> dict[str, float]:
    """The verdict's measurements over the lift and hold: ``rel_motion_m`` (the largest distance of the
    object, in the hand frame, from where it was at the first sample), ``hand_rise_m`` and
    ``object_rise_m`` (last sample minus first, base z), ``samples``.

    Raises:
        ValueError: fewer than two samples.
    """
    if len(pairs) < 2:
        raise ValueError(f"{len(pairs)} stamp-matched truth samples over the lift: too few to judge")
    rel0 = in_hand(pairs[0][1], pairs[0][2])
    rel = max(float(np.linalg.norm(in_hand(h, o) - rel0)) for _, h, o in pairs)
    return {"rel_motion_m": rel, "hand_rise_m": float(pairs[-1][1][2] - pairs[0][1][2]),
            "object_rise_m": float(pairs[-1][2][2] - pairs[0][2][2]), "samples": float(len(pairs))}


def verdict(m: dict[str, float]) -> tuple[bool, str]:
    """(stable, outcome) from :func:`judge`'s measurements."""
    if m["hand_rise_m"] < protocol.LIFT_MIN_M:
        return False, "lift_failed"
    if m["rel_motion_m"] < protocol.STABLE_REL_M:
        return True, "stable"
    if m["object_rise_m"] < protocol.STABLE_REL_M:
        return False, "not_lifted"
    return False, "moved_in_hand"


def _stepper(steps: list[dict[str, Any]]):
    """A function that records a primitive's result as a trial step (in ``steps``) and returns it."""
    def step(name: str, result: PrimitiveResult) -> PrimitiveResult:
        steps.append({"step": name, "primitive": result.primitive, "event": result.event,
                      "message": result.message, "sim_s": result.duration_s,
                      "outputs": json.loads(result.outputs_json or "{}")})
        return result
    return step


def cap_state(truth: TruthState) -> dict[str, Any]:
    """The held bottle's cap in ``truth``: ``free`` (off its thread), ``rise_m`` over its seat, ``away_m``
    (its body from the bottle's axis, across, m), ``xyz_m`` (its body's position, m), ``turned_rad``.

    Raises:
        ValueError: no cap, or no bottle, in ``truth``.
    """
    if not truth.caps:
        raise ValueError("the truth has no cap")
    cap = truth.caps[0]
    body = next((o for o in truth.objects if o.name == cap.name), None)
    bottle = next((o for o in truth.objects if o.name != cap.name), None)
    if body is None or bottle is None:
        raise ValueError(f"the truth lacks the cap's body {cap.name!r} or the bottle")
    return {"free": bool(cap.free), "rise_m": float(cap.rise_m),
            "away_m": math.dist(body.pose[:2], bottle.pose[:2]), "xyz_m": [float(v) for v in body.pose[:3]],
            "turned_rad": float(cap.angle_rad)}


def cap_away_params(ee_pose: Sequence[float]) -> dict:
    """The carry of a freed cap from the hand pose ``ee_pose`` (7,) m, wxyz: straight up CAP_LIFT_M,
    then to CAP_PLACE_M, the hand pointing down at the yaw it holds the cap with."""
    quat = rot_to_quat(down_rotation(yaw_of(ee_pose[3:]))).tolist()
    lift = [ee_pose[0], ee_pose[1], ee_pose[2] + CAP_LIFT_M, *quat]
    return {"target": [*CAP_PLACE_M, *quat], "waypoints": [lift], "online_legs": 1}


def unscrew_verdict(after_turn: dict[str, Any], at_end: dict[str, Any], place_xy, table_z: float
                    ) -> tuple[bool, str]:
    """(cap unscrewed, outcome) from :func:`cap_state` after the unscrew and at the trial's end.

    The chapter's measures (Sec. 3.4.2): "cap unscrewed" when the cap is off the thread (the sim's cap
    mechanism: free), after the unscrew or at the end; "success" when the robot also put it on the table
    itself: the cap lies on the table within :data:`~services.experiment.protocol.CAP_PLACE_TOL_M` of where it
    was carried (a cap that fell on the way is not a success), away from the bottle.  Outcomes: ``cap_placed``
    (success), ``cap_unscrewed`` (off, not put down there), ``cap_on`` (still on its thread).
    """
    if not (after_turn["free"] or at_end["free"]):
        return False, "cap_on"
    x, y, z = at_end["xyz_m"]
    placed = (abs(z - table_z) < protocol.CAP_ON_TABLE_TOL_M and math.dist((x, y), place_xy[:2])
              < protocol.CAP_PLACE_TOL_M and at_end["away_m"] > protocol.CAP_AWAY_M)
    return True, "cap_placed" if placed else "cap_unscrewed"


def trial_error(trial: protocol.Trial) -> list[float] | None:
    """The approach error of ``trial`` (its condition's), drawn from its approach seed alone: (dx, dy, dz)
    m then a rotation vector (3,) rad, as ``approach_vector``'s ``error_offset``; None without one.  Drawn
    here, not by the primitive from its seed and the sim's stamp, so that the trial run again alone has
    the same error."""
    if trial.spec.error == "none":
        return None
    dp, dr = approach_error.draw(np.random.default_rng(trial.approach_seed), trial.spec.error)
    return [*dp.tolist(), *dr.tolist()]


def nearer_waypoint(approach: list[float], above: list[float], f: float) -> list[float]:
    """The pose ``f`` of the way from ``approach`` to ``above`` (both (x, y, z, qw, qx, qy, qz), m; the
    same orientation), in ``above``'s orientation."""
    return [a + f * (b - a) for a, b in zip(approach[:3], above[:3], strict=True)] + list(above[3:])


def object_obstacle(centroid, extent, top_z: float, table_z: float,
                    margin_m: float = OBJECT_OBSTACLE_MARGIN_M) -> dict[str, Any]:
    """A perceived object as a transport obstacle: the box from the table to its top over the square that
    circumscribes its footprint (its extent's x and y are along its own axes, turned any way), each side
    ``margin_m`` larger.

    Args:
        centroid: (3,) m; extent: (3,) m, along the cluster's axes (the largest two span its footprint);
        top_z, table_z: m.
    """
    half_xy = 0.5 * math.hypot(*sorted(extent)[-2:]) + margin_m
    half_z = 0.5 * max(top_z - table_z, 0.0) + margin_m
    return {"type": "box", "center": [float(centroid[0]), float(centroid[1]), 0.5 * (top_z + table_z)],
            "half_size": [half_xy, half_xy, half_z]}


class TrialRunner:
    """Runs trials on one cell (one at a time), over an open session."""

    def __init__(self, session: zenoh.Session, endpoint: str, cell: str, traces: Path, logs: Path,
                 looks: int | None = None):
        self.session, self.endpoint, self.cell, self.traces, self.logs = session, endpoint, cell, traces, logs
        self.looks = looks  # empty_box: the plan's max_attempts; None: the strategy's default
        self.bus = Bus(session)
        self.observer = Observer(session, cell)
        self._held = False  # the sim holds its clock after the reset until the first primitive is taken

    def close(self) -> None:
        self.observer.close()

    # -------------------------------------------------------------- steps

    def _run(self, abort: threading.Event, primitive: str, **params) -> PrimitiveResult:
        resume, self._held = (self._resume_clock if self._held else None), False
        try:
            answer, result = run_primitive(self.session, self.cell, SIDE, primitive, params, PRIMITIVE_WALL_S,
                                           abort=abort, on_accepted=resume)
        except (TimeoutError, RuntimeError, codec.CodecError) as e:
            raise CellDied(f"{primitive}: {e}") from e
        if not answer.accepted:
            raise CellDied(f"{primitive}: refused: {answer.reason}")
        if result is None:
            raise CellDied(f"{primitive}: no result" + (" (the cell lost a service)" if abort.is_set() else
                                                        f" within {PRIMITIVE_WALL_S:.0f} s"))
        return result

    def reset(self, scenario: str, seed: int, abort: threading.Event, hold: bool = True) -> int:
        """The hand opened, the sim reset and settled; the sim stamp (ns) after the settle.

        Args:
            hold: the sim holds its clock there until the first primitive is taken (:meth:`_run` lets it
                go on), so that it starts at the same tick in every run; False for runs whose first node
                does not go through :meth:`_run` (the empty_box plan's, walked by a ``BusExecutor``).
        """
        self.bus.put(keys.hand_cmd(self.cell, SIDE),
                     HandCommand(stamp_ns=0, tick=0, mode="position", targets=(0.0, 0.0, 0.0),
                                 source="experiment"))
        try:
            # the reply comes once the settle is done and the clock is held: the first primitive is taken in
            # the hold and starts at its tick, the same in every run of the trial (see _run)
            reply = self.bus.query(keys.sim_reset(self.cell), ResetRequest(
                scenario=scenario, seed=seed, settle_s=RESET_SETTLE_S, hold_s=RESET_HOLD_S if hold else 0.0),
                ResetReply, timeout_s=QUERY_S)
        except (TimeoutError, RuntimeError, codec.CodecError) as e:
            raise CellDied(f"reset: {e}") from e
        if not reply.ok:
            raise ValueError(f"reset to {scenario} seed {seed}: {reply.error}")
        self._held = hold
        if hold:  # the settle's states came: the observer follows the new scene
            self.observer.wait_state_after(reply.stamp_ns - round(RESET_SETTLE_S * _NS), abort)
        else:  # the reply came at the reset: wait out the settle
            self.observer.wait_truth_after(reply.stamp_ns, abort)
            self.observer.wait_state_after(reply.stamp_ns + round(RESET_SETTLE_S * _NS), abort)
        return reply.stamp_ns

    def _resume_clock(self) -> None:
        try:
            answer = self.bus.query(keys.sim_resume(self.cell), None, ResumeReply, timeout_s=QUERY_S)
        except (TimeoutError, RuntimeError, codec.CodecError) as e:
            raise CellDied(f"resume: {e}") from e
        if not answer.ok:  # the hold ran out first (a slow machine): the run started a few ticks late
            log.warning("%s: resume after the reset: %s", self.cell, answer.message)

    def hold(self, since_ns: int, seconds: float, abort: threading.Event) -> int:
        """Wait ``seconds`` of sim time with the arm idle, from ``since_ns`` (the last primitive's result);
        the stamp (ns) at the end: ``since_ns`` plus ``seconds``, not the stamp of the state that ended the
        wait (a few ticks later or not as the wall time goes), so that a verdict on the window repeats in
        every run."""
        end = since_ns + round(seconds * _NS)
        self.observer.wait_state_after(end, abort)
        return end

    # -------------------------------------------------------------- the trial

    def run(self, trial: protocol.Trial) -> dict[str, Any]:
        """Run ``trial`` once; its result record (see :func:`services.experiment.results.record`).

        Raises:
            CellDied: the cell died under it (the harness restarts the cell and runs it again).
        """
        watch = AliveWatch(self.session, self.cell)
        t_wall = time.monotonic()
        recorder = TrialRecorder(self.session, self.endpoint, self.cell, self.traces, trial.file_stem(),
                                 trial.scenario, trial.scenario_seed, self.logs / f"recorder-{self.cell}.log")
        trace = None
        run_steps = {"unscrew": self._unscrew_steps, "empty_box": self._empty_box_steps}.get(
            trial.experiment, self._grasp_steps)
        try:
            steps, metrics, outcome = run_steps(trial, watch.lost)
        finally:
            trace = recorder.stop()
            watch.close()
        if watch.lost.is_set():
            raise CellDied(f"service(s) {', '.join(watch.gone)} of cell {self.cell} went away")
        metrics["wall_s"] = time.monotonic() - t_wall
        return {"outcome": outcome, "success": outcome in SUCCESSES, "metrics": metrics, "steps": steps,
                "trace": str(trace) if trace else None, "cell": self.cell}

    def _begin(self, trial: protocol.Trial, abort: threading.Event):
        """Reset the sim for ``trial``; (its steps, its metrics, a function recording a step, a function
        ending the trial with an outcome: (steps, metrics, outcome), the sim time since the reset in)."""
        steps: list[dict[str, Any]] = []
        t_reset = self.reset(trial.scenario, trial.scenario_seed, abort)
        metrics: dict[str, Any] = {"reset_stamp_ns": t_reset}

        def finish(outcome: str) -> tuple[list, dict, str]:
            end = self.observer.state()
            metrics["sim_s"] = (end.stamp_ns - t_reset) / _NS if end else float("nan")
            return steps, metrics, outcome

        return steps, metrics, _stepper(steps), finish

    def _grasp_steps(self, trial: protocol.Trial, abort: threading.Event) -> tuple[list, dict, str]:
        spec = trial.spec
        steps, metrics, step, finish = self._begin(trial, abort)

        look = step("look", self._run(abort, "approach_vector", strategy="vision", seed=trial.approach_seed,
                                      error_offset=trial_error(trial), error_about=spec.error_about,
                                      above_m=ABOVE_M,
                                      timeout_s=APPROACH_VECTOR_S))
        if look.event != "found":
            return finish("no_approach")
        out = json.loads(look.outputs_json)
        approach, above = out["approach"], out["approach_waypoints"][0]
        nearer = [nearer_waypoint(approach, above, f) for f in NEARER_WAYPOINT_FRACTIONS]
        metrics["error_m"] = float(np.linalg.norm(out.get("error_m", (0.0, 0.0, 0.0))))
        metrics["error_deg"] = float(np.degrees(np.linalg.norm(out.get("error_rad", (0.0, 0.0, 0.0)))))
        metrics["approach_seed_drawn"] = out.get("seed")
        seen = [object_obstacle(out["centroid"], out["extent"], out["top_z"], cell_table().z)]
        starts = 0
        while starts < TRANSPORT_ATTEMPTS:  # a planned path that brushed something: plan again from there
            to_above = step("to_above", self._run(abort, "transport", target=above, obstacles=seen,
                                                  timeout_s=TRANSPORT_S))
            if to_above.event == "failure" and to_above.measurements.get("unreachable") and nearer:
                above = nearer.pop(0)  # out of reach (a tall object's tilted approach): come down from nearer
                continue
            if to_above.event != "collision":
                break
            starts += 1
        if to_above.event != "success":
            self._let_go(abort, steps)
            return finish("approach_failed")
        down = step("to_approach", self._run(abort, "transport", target=approach,
                                             planning_distance_limit_m=2 * ABOVE_M, timeout_s=TRANSPORT_S))
        if down.event not in ("success", "collision"):
            self._let_go(abort, steps)
            return finish("approach_failed")
        params = {**spec.params_dict(), "timeout_s": GRASP_S}
        if down.event == "success":  # else the grasp starts where the contact stopped the hand
            params["approach"] = approach
        grasp = step("grasp", self._run(abort, spec.primitive, **params))
        metrics["grasp_event"] = grasp.event
        corrections = json.loads(grasp.outputs_json or "{}").get("corrections")
        if corrections:
            metrics["corrections"] = corrections
        t0 = grasp.stamp_ns  # the grasp's last tick (the newest state may be another as the wall time goes)
        hand = np.array(self.observer.pose_at(t0, abort))
        hand[2] += protocol.LIFT_M
        lift = step("lift", self._run(abort, "transport", target=hand.tolist(), planning_distance_limit_m=1.0,
                                      position_tolerance_m=LIFT_TOL_M, timeout_s=TRANSPORT_S))
        t1 = self.hold(lift.stamp_ns, protocol.HOLD_S, abort)
        try:
            judged = judge(self.observer.pairs(t0, t1, trial.object))
        except ValueError as e:
            raise CellDied(f"verdict: {e}") from e
        metrics.update(judged)
        _, outcome = verdict(judged)
        self._let_go(abort, steps)
        return finish(outcome)

    def _let_go(self, abort: threading.Event, steps: list) -> None:
        r = self._run(abort, "release", timeout_s=RELEASE_S)
        steps.append({"step": "let_go", "primitive": r.primitive, "event": r.event, "message": r.message,
                      "sim_s": r.duration_s})

    # -------------------------------------------------------------- the unscrew trial (Sec. 3.4.2)

    def _unscrew_steps(self, trial: protocol.Trial, abort: threading.Event) -> tuple[list, dict, str]:
        """Find the bottle and its cap (perception), come over the cap, unscrew it (the condition's
        ``reactive``, the cap's approach with the condition's noise), carry the cap over the table's right
        half, put it down, let go; judged on the truth after the unscrew and at the end."""
        spec = trial.spec
        steps, metrics, step, finish = self._begin(trial, abort)

        look = step("look", self._run(abort, "detect_objects", pick="largest", timeout_s=APPROACH_VECTOR_S,
                                      query_timeout_s=QUERY_S))
        if look.event != "found":
            return finish("no_bottle")
        seen = json.loads(look.outputs_json)
        near = [*seen["centroid"][:2], seen["top_z"]]
        cap = step("find_cap", self._run(abort, "detect_cap", near=near, radius_m=CAP_RADIUS_M,
                                         yaw_rad=CAP_YAW_RAD, error=spec.error, seed=trial.approach_seed,
                                         timeout_s=APPROACH_VECTOR_S, query_timeout_s=QUERY_S))
        if cap.event != "found":
            return finish("no_cap")
        found = json.loads(cap.outputs_json)
        metrics["error_m"] = float(np.linalg.norm(found.get("error_m", (0.0, 0.0, 0.0))))
        ready = step("ready", self._run(abort, "transport", target=found["approach_waypoints"][0],
                                        timeout_s=TRANSPORT_S))
        if ready.event != "success":
            return finish("approach_failed")
        turn = step("turn", self._run(abort, "unscrew", approach=found["approach"], timeout_s=UNSCREW_S,
                                      **spec.params_dict()))
        out = json.loads(turn.outputs_json or "{}")
        metrics.update({"unscrew_event": turn.event, "time_s": float(out.get("elapsed_s", turn.duration_s)),
                        "corrections": int(out.get("corrections", 0)),
                        "twist_moves": int(out.get("twist_moves", 0)),
                        "regrasps": int(out.get("regrasps", 0)),
                        "correction_m": float(out.get("correction_m", 0.0))})
        after_turn = cap_state(self.observer.wait_truth_after(self.observer.state().stamp_ns, abort))
        if turn.event == "success":
            away = step("cap_away", self._run(abort, "transport", timeout_s=TRANSPORT_S,
                                              **cap_away_params(self.observer.state().ee_pose)))
            if away.event == "success":
                step("put_cap", self._run(abort, "place", timeout_s=PLACE_S))
        self._let_go(abort, steps)
        at_end = cap_state(self.observer.wait_truth_after(self.observer.state().stamp_ns, abort))
        metrics.update({f"cap_{k}_after_turn": v for k, v in after_turn.items()})
        metrics.update({f"cap_{k}": v for k, v in at_end.items()})
        unscrewed, outcome = unscrew_verdict(after_turn, at_end, CAP_PLACE_M, cell_table().z)
        metrics["cap_unscrewed"] = unscrewed
        return finish(outcome)

    # -------------------------------------------------------------- the empty_box trial (Sec. 3.4.3)

    def _empty_box_steps(self, trial: protocol.Trial, abort: threading.Event) -> tuple[list, dict, str]:
        """``plans/empty_box.yaml`` with the condition's strategy, walked here node by node on the cell's
        executor (as the broker walks it), the supervisor between the nodes: it reads the truth, counts the
        grasp attempts and ends the plan once the box is empty (the chapter's "human supervisor": the
        random strategy never ends by itself).  ``emptied`` when the box is empty at the end."""
        strategy = trial.spec.params_dict()["strategy"]
        steps: list[dict[str, Any]] = []
        t_reset = self.reset(trial.scenario, trial.scenario_seed, abort, hold=False)
        judge = box_judge(trial.scenario_seed, trial.scenario)
        bus = BusExecutor(self.session, self.cell, EMBODIMENT, wall_timeout_s=NODE_WALL_S)

        def run_node(primitive: str, params: dict[str, Any], role: str) -> NodeResult:
            if abort.is_set():
                return NodeResult("preempted", "the cell lost a service")
            r = bus.run(primitive, params, role)
            steps.append({"step": len(steps), "primitive": primitive, "event": r.event,
                          "message": r.message[:200]})
            return r

        def left() -> list[str]:
            truth = self.observer.wait_truth_after(self.observer.state().stamp_ns - TRUTH_LAG_NS, abort)
            return judge.inside(truth)

        def now_s() -> float:
            return (self.observer.state().stamp_ns - t_reset) / _NS

        sup = Supervisor(run_node, left, now_s)
        n = len(left())
        inputs = empty_box.plan_inputs(trial.scenario_seed, strategy, self.observer.state().ee_pose[3:],
                                       self.looks)
        inputs["seed"] = trial.approach_seed  # the plan's own draws (the box is the scenario seed's)
        walk = PlanRun(*empty_box.plan_of(inputs))
        plan_outcome = walk.run(sup)
        still = sup.finish()
        end = self.observer.state()
        metrics = {"reset_stamp_ns": t_reset, "objects": n, "removed": n - len(still), "left": still,
                   "attempts": len(sup.attempts), "plan_outcome": plan_outcome, "plan_message": walk.message,
                   "per_attempt": [(a.objects_before, a.removed) for a in sup.attempts],
                   "time_s": (end.stamp_ns - t_reset) / _NS, "sim_s": (end.stamp_ns - t_reset) / _NS}
        return steps, metrics, "emptied" if not still else "not_emptied"
