"""``python -m services.sim``: the simulator of one cell on the bus.

Each tick it publishes a :class:`ClockTick`, then every arm's :class:`ArmHwState` and every hand's
:class:`HandHwState`; in ``lockstep`` it waits for every member of the ``sim`` scope (the drivers) to
ack the tick, in ``realtime`` it paces ticks to the wall clock; then it applies the latest hardware
commands and steps one control period.  Queries are served between ticks, in the loop thread that
owns MjData: a reset runs there; a camera snapshot is drawn by the camera worker thread from a copy of
the data taken there, so the ticks go on while it renders.
"""

from __future__ import annotations

import argparse
import collections
import logging
import queue
import threading
import time

import zenoh

import common.log
from common import codec, keys
from common.clock import NS, TickBarrier, s_to_ns
from common.config import add_common_args, config_from_args
from common.messages import (
    ArmHwCommand,
    ArmHwState,
    CameraRequest,
    CameraSnapshot,
    ClockTick,
    HandHwCommand,
    HandHwState,
    ResetReply,
    ResetRequest,
    ResumeReply,
    SimEvent,
    SimInfo,
)
from common.service import Bus, alive, reply, reply_error, stop_event
from services.sim import scenarios
from services.sim.camera import HEAD_CAMERA, CameraWorker
from services.sim.world import CommandError, World

NAME = "sim"
#: Realtime: a tick later than this behind the wall clock is not caught up, the pace restarts.
MAX_LAG_NS = 100_000_000
#: Slice of every blocking wait, so that SIGINT is seen promptly.
POLL_S = 0.05
#: Bounds of a reset's settle (sim s) and hold (wall s).
MAX_SETTLE_S = 10.0
MAX_HOLD_S = 60.0

log = logging.getLogger(NAME)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.sim", description=__doc__.split("\n\n")[0])
    p.add_argument("--cell-model", default="torso",
                   help="cell model name (models/<name>.xml) or an MJCF path")
    p.add_argument("--scenario", default="empty", help="scenario name (models/scenarios/<name>.yaml)")
    p.add_argument("--seed", type=int, default=0, help="seed of the scenario's randomisation")
    p.add_argument("--clock", choices=["realtime", "lockstep"], default="realtime")
    p.add_argument("--period-ms", type=float, default=2.0, help="control period, ms (whole physics steps)")
    p.add_argument("--lockstep-timeout-s", type=float, default=10.0,
                   help="lockstep: wall seconds to wait for the members' acks of a tick (above the drivers' "
                        "own waits for their commanders, 5 s; a member that dies is dropped at once through "
                        "its liveliness, so this bounds only a live member that hangs)")
    p.add_argument("--wait-members", type=int, default=0,
                   help="do not start ticking before this many lockstep members are registered")
    p.add_argument("--camera-stream-hz", type=float, default=0.0,
                   help="publish head camera frames at this rate of sim time, Hz (0: never)")
    p.add_argument("--truth-every", type=int, default=10,
                   help="publish the ground truth every N ticks (0: never)")
    p.add_argument("--camera-renderer", choices=["auto", "gl", "raycast"], default="auto",
                   help="auto: OpenGL (MUJOCO_GL) if a context can be made, else ray casting")
    return add_common_args(p)


class SimService:
    """The sim's bus side around a :class:`World`; :meth:`run` is the loop thread."""

    def __init__(self, session: zenoh.Session, args: argparse.Namespace, world: World):
        self.session = session
        self.bus = Bus(session)
        self.cell = args.cell
        self.args = args
        self.mode = args.clock
        self.world = world
        self.period_ns = world.control_period_ns
        self.commands_after_ack = 0  # ticks whose command arrived after the driver's ack
        self._lock = threading.Condition()  # guards the pending commands; notified on each
        self._pending_arm: dict[str, ArmHwCommand] = {}
        self._pending_hand: dict[str, HandHwCommand] = {}
        self._requests: queue.Queue = queue.Queue()
        self._deferred: collections.deque = collections.deque()  # resets that came inside a lockstep tick
        # after a reset with a hold: (the tick to hold at, wall s, the reset's query, its request)
        self._hold: tuple[int, float, zenoh.Query, ResetRequest] | None = None
        self._holding = False
        self._resume = threading.Event()
        self._reset_tick = 0  # the tick of the last reset: the truth is published every N ticks from it
        self._worker = CameraWorker(args.camera_renderer)
        self._watchdog_seen: dict[str, bool] = {}
        self._last_bad_log = -1e9
        self._info = self._make_info()
        self._barrier = None
        if self.mode == "lockstep":
            self._barrier = TickBarrier(session, self.cell, keys.SIM_SCOPE, timeout_s=args.lockstep_timeout_s)
        self._decls = self._declare()

    # -------------------------------------------------- bus declarations

    def _declare(self) -> list:
        decls = []
        for side in self.world.arms:
            decls.append(self.bus.subscribe(keys.hw_arm_cmd(self.cell, side), ArmHwCommand,
                                            self._arm_cmd_cb(side), self._bad_payload))
        for side in self.world.hands:
            decls.append(self.bus.subscribe(keys.hw_hand_cmd(self.cell, side), HandHwCommand,
                                            self._hand_cmd_cb(side), self._bad_payload))
        s = self.session
        for cam in self.world.cameras:
            decls.append(s.declare_queryable(keys.camera_snapshot(self.cell, cam),
                                             self._on_camera_query(cam)))
        decls.append(s.declare_queryable(keys.sim_reset(self.cell), self._on_reset_query))
        decls.append(s.declare_queryable(keys.sim_info(self.cell), self._on_info_query))
        decls.append(s.declare_queryable(keys.sim_resume(self.cell), self._on_resume_query))
        return decls

    def event(self, kind: str, message: str, members: tuple[str, ...] = ()) -> None:
        self.bus.put(keys.sim_event(self.cell),
                     SimEvent(stamp_ns=self.world.stamp_ns, kind=kind, message=message, members=members))

    def bad_command(self, text: str) -> None:
        """Report a refused command: an event every time, a log line at most once a second."""
        now = time.monotonic()
        if now - self._last_bad_log >= 1.0:
            self._last_bad_log = now
            log.warning("refused command: %s", text)
        self.event("bad_command", text)

    def _bad_payload(self, key: str, err: Exception) -> None:
        self.bad_command(f"{key}: {err}")

    def _arm_cmd_cb(self, side: str):
        def cb(cmd: ArmHwCommand, key: str) -> None:
            if cmd.side != side:
                self.bad_command(f"{key}: side {cmd.side!r} on the key of arm {side!r}")
                return
            with self._lock:
                self._pending_arm[side] = cmd
                self._lock.notify_all()
        return cb

    def _hand_cmd_cb(self, side: str):
        def cb(cmd: HandHwCommand, key: str) -> None:
            if cmd.side != side:
                self.bad_command(f"{key}: side {cmd.side!r} on the key of hand {side!r}")
                return
            with self._lock:
                self._pending_hand[side] = cmd
                self._lock.notify_all()
        return cb

    def _on_camera_query(self, cam: str):
        def cb(query: zenoh.Query) -> None:
            try:
                req = codec.decode(query.payload, CameraRequest) if query.payload else CameraRequest()
            except codec.CodecError as e:
                reply_error(query, f"bad CameraRequest: {e}")
                return
            self._requests.put(("camera", query, (cam, req)))
        return cb

    def _on_reset_query(self, query: zenoh.Query) -> None:
        try:
            if query.payload is None:
                raise codec.CodecError("a ResetRequest payload is required")
            req = codec.decode(query.payload, ResetRequest)
        except codec.CodecError as e:
            reply(query, ResetReply(ok=False, error=f"bad ResetRequest: {e}", stamp_ns=self.world.stamp_ns,
                                    scenario="", seed=0))
            return
        self._requests.put(("reset", query, req))

    def _on_info_query(self, query: zenoh.Query) -> None:
        reply(query, self._info)

    def _on_resume_query(self, query: zenoh.Query) -> None:
        if not self._holding:
            reply(query, ResumeReply(ok=False, message="the clock is not held", stamp_ns=self.world.stamp_ns))
            return
        self._resume.set()
        reply(query, ResumeReply(ok=True, message="resumed", stamp_ns=self.world.stamp_ns))

    def _make_info(self) -> SimInfo:
        w = self.world
        return SimInfo(cell=self.cell, model=self.args.cell_model, mode=self.mode,
                       physics_dt_ns=w.physics_dt_ns, period_ns=w.control_period_ns, arms=w.arms,
                       hands=w.hands, cameras=w.cameras,
                       scenario=w.scenario, seed=w.seed)

    # -------------------------------------------------- requests (loop thread)

    def serve_requests(self, snapshots_only: bool = False) -> None:
        """Queries queued since the last tick: resets run here, snapshots go to the camera worker.

        Args:
            snapshots_only: inside a lockstep tick, the world as its states were published and not yet
                stepped: snapshots are drawn (an executor may hold the tick until its detection is in),
                a reset waits for the tick's end.
        """
        while True:
            if not snapshots_only and self._deferred:
                kind, query, payload = self._deferred.popleft()
            else:
                try:
                    kind, query, payload = self._requests.get_nowait()
                except queue.Empty:
                    return
                if snapshots_only and kind != "camera":
                    self._deferred.append((kind, query, payload))
                    continue
            try:
                if kind == "camera":
                    cam, req = payload
                    w = self.world
                    self._worker.submit(w.model, w.data, w.stamp_ns, cam, req, self._answer(query))
                    continue  # answered by the worker
                if not self._serve_reset(query, payload):
                    continue  # answered when the clock is held, after the settle
            except Exception as e:  # noqa: BLE001 -- a failed request must not stop the cell
                log.exception("%s request failed", kind)
                reply_error(query, f"{kind} failed: {e}")
            query.drop()

    @staticmethod
    def _answer(query: zenoh.Query):
        def done(result) -> None:
            try:
                if isinstance(result, Exception):
                    reply_error(query, f"camera snapshot failed: {result}")
                else:
                    reply(query, result)
            finally:
                query.drop()
        return done

    def _stream_frame(self) -> None:
        if self._worker.busy:  # still drawing the last one: drop this frame rather than queue up
            return
        key = keys.camera_stream(self.cell, HEAD_CAMERA)
        # a frame is megabytes: dropped rather than blocking the sim when the network is congested
        pub = self.bus.publisher(key, CameraSnapshot, reliable=False)

        def done(result) -> None:
            if isinstance(result, CameraSnapshot):
                pub.put(codec.encode(result))

        w = self.world
        self._worker.submit(w.model, w.data, w.stamp_ns, HEAD_CAMERA, CameraRequest(), done)

    def _serve_reset(self, query: zenoh.Query, req: ResetRequest) -> bool:
        """Reset; False when the reply waits for the hold after the settle (lockstep, ``hold_s`` > 0)."""
        error = scenarios.check_scenario(req.scenario)
        # (the codec has refused NaN already)
        if error is None and not (0.0 <= req.settle_s <= MAX_SETTLE_S and 0.0 <= req.hold_s <= MAX_HOLD_S):
            error = (f"ResetRequest.settle_s = {req.settle_s}, hold_s = {req.hold_s}: each must be in "
                     f"[0, {MAX_SETTLE_S}] and [0, {MAX_HOLD_S}] s")
        if error is None:
            try:
                self.reset(req.scenario, req.seed)
            except Exception as e:  # noqa: BLE001 -- the old world is kept, the caller is told why
                log.exception("reset failed")
                error = f"reset to {req.scenario!r} failed: {e}"
        if error is None and req.hold_s > 0 and self.mode == "lockstep":
            self._hold = (self.world.tick + round(req.settle_s * 1e9 / self.period_ns), req.hold_s, query,
                          req)
            return False
        reply(query, ResetReply(ok=error is None, error=error or "", stamp_ns=self.world.stamp_ns,
                                scenario=req.scenario, seed=req.seed))
        return True

    def hold_clock(self, stop: threading.Event) -> None:
        """The settle after a reset is done: answer the reset, then hold the clock at this tick (serving
        snapshots and resets) until a resume, the hold's wall seconds, or a new reset."""
        _, hold_s, query, req = self._hold
        self._hold = None
        self._resume.clear()
        self._holding = True
        try:
            reply(query, ResetReply(ok=True, error="", stamp_ns=self.world.stamp_ns, scenario=req.scenario,
                                    seed=req.seed))
        finally:
            query.drop()
        deadline = time.monotonic() + hold_s
        while not stop.is_set() and not self._resume.is_set() and self._hold is None:
            if time.monotonic() >= deadline:
                self.event("hold_timeout", f"tick {self.world.tick}: no resume within {hold_s} s of the "
                                           "hold after the reset; going on")
                break
            self._resume.wait(POLL_S)
            self.serve_requests()
        self._holding = False

    def reset(self, scenario: str, seed: int) -> None:
        self.world.reset(scenario, seed)
        self._reset_tick = self.world.tick
        with self._lock:
            self._pending_arm.clear()
            self._pending_hand.clear()
        self._watchdog_seen.clear()
        self._info = self._make_info()
        self.event("reset", f"scenario {scenario!r} seed {seed}")
        log.info("reset: scenario %s seed %d", scenario, seed)

    # -------------------------------------------------- the tick

    def publish_tick(self, members: set[str] = frozenset()) -> None:
        """The tick's clock, device states and truth.

        Args:
            members: the lockstep members the tick waits for.  A device's state is built and sent
                when its driver is one of them or anything subscribes to it: a cell that runs one
                arm's drivers (the experiment's) does not build the other arm's states for no one.
        """
        w = self.world
        self.bus.put(keys.clock(self.cell), ClockTick(stamp_ns=w.tick * self.period_ns, tick=w.tick,
                                                      period_ns=self.period_ns, mode=self.mode))
        for side in w.arms:
            key = keys.hw_arm_state(self.cell, side)
            if keys.service("arm", side) in members or self.bus.has_subscribers(key, ArmHwState):
                self.bus.put(key, w.arm_hw_state(side))
        for side in w.hands:
            key = keys.hw_hand_state(self.cell, side)
            if keys.service("hand", side) in members or self.bus.has_subscribers(key, HandHwState):
                self.bus.put(key, w.hand_hw_state(side))
        every = self.args.truth_every
        if every > 0 and (w.tick - self._reset_tick) % every == 0:  # counted from the reset: a trial repeats
            self.bus.put(keys.truth(self.cell, "state"), w.truth())
        stream_every = self._stream_every()
        if stream_every and w.tick % stream_every == 0:
            self._stream_frame()

    def _stream_every(self) -> int:
        hz = self.args.camera_stream_hz
        if hz <= 0:
            return 0
        return max(1, round(NS / (hz * self.period_ns)))

    def apply_commands(self) -> None:
        with self._lock:
            arms, hands = self._pending_arm, self._pending_hand
            self._pending_arm, self._pending_hand = {}, {}
        for cmd in list(arms.values()) + list(hands.values()):
            try:
                if isinstance(cmd, ArmHwCommand):
                    self.world.apply_arm(cmd)
                else:
                    self.world.apply_hand(cmd)
            except CommandError as e:
                self.bad_command(str(e))

    def _report_watchdogs(self) -> None:
        for side, tripped in self.world.watchdog_tripped.items():
            if tripped and not self._watchdog_seen.get(side):
                ms = self.world.watchdog_ns / 1e6
                self.event("arm_watchdog", f"arm {side}: no command for {ms:.0f} ms of sim time, "
                                           "velocity set to zero")
            self._watchdog_seen[side] = tripped

    def wait_acks(self, stop: threading.Event, members: set[str]) -> list[str]:
        """Lockstep: block until every member acked the current tick, or the timeout.

        Args:
            members: the members registered when the tick was published.  One that joined since has
                not seen this tick's ClockTick and cannot ack it: it is waited for from the next tick on.
        """
        b, tick = self._barrier, self.world.tick
        deadline = time.monotonic() + self.args.lockstep_timeout_s
        while True:
            left = deadline - time.monotonic()
            b.timeout_s = max(0.0, min(POLL_S, left))  # slices: SIGINT is seen while a member is late
            missing = b.wait(tick, members)
            if not missing or stop.is_set():
                return missing
            self.serve_requests(snapshots_only=True)  # a member may be waiting for a snapshot of this tick
            if left <= 0:
                break
        log.warning("tick %d: lockstep timeout, missing %s", tick, missing)
        self.event("lockstep_timeout", f"tick {tick}: no ack within {self.args.lockstep_timeout_s} s from "
                                       f"{', '.join(missing)}", members=tuple(missing))
        return missing

    def wait_commands(self, members: set[str], stop: threading.Event | None = None) -> None:
        """Lockstep: wait for the command of this tick from every driver that acked it.

        A driver sends its command and then its ack, but the two are different publications
        and may be delivered out of order; applying the previous tick's command would break
        bit-for-bit determinism, so the sim waits for the command stamped with this tick.
        """
        tick = self.world.tick
        wanted = [(self._pending_arm, m[4:], m) for m in members if m.startswith("arm-")]
        wanted += [(self._pending_hand, m[5:], m) for m in members if m.startswith("hand-")]
        deadline = time.monotonic() + self.args.lockstep_timeout_s
        with self._lock:
            first = True
            while True:
                live = self._barrier.members  # a driver that left (stopped, died) sends nothing more
                late = [side for pending, side, member in wanted
                        if (pending.get(side) is None or pending[side].tick < tick) and member in live]
                if late and first:
                    self.commands_after_ack += 1
                first = False
                left = deadline - time.monotonic()
                if not late or left <= 0 or (stop is not None and stop.is_set()):
                    break
                self._lock.wait(min(left, POLL_S))  # slices: SIGINT is seen while a command is late
        if late:
            self.event("lockstep_timeout", f"tick {tick}: acked but no command of this tick from {late}",
                       members=tuple(late))

    def wait_members(self, stop: threading.Event) -> None:
        n = self.args.wait_members
        if n > 0 and self.mode != "lockstep":
            # Drivers join the barrier only in lockstep; in realtime the clock runs like hardware's.
            log.warning("--wait-members %d ignored: the realtime clock does not wait for anyone", n)
            return
        if n <= 0:
            return
        log.info("waiting for %d lockstep member(s)", n)
        while not stop.is_set() and not self._barrier.wait_members(n, POLL_S):
            self.serve_requests()
        log.info("members: %s", sorted(self._barrier.members))

    def run(self, stop: threading.Event) -> None:
        self.wait_members(stop)
        t0 = time.monotonic_ns()
        paced_from = self.world.tick
        while not stop.is_set():
            self.serve_requests()
            if self._hold is not None and self.world.tick >= self._hold[0]:
                self.hold_clock(stop)
                continue  # a reset may have come in the hold
            members = self._barrier.members if self.mode == "lockstep" else set()
            self.publish_tick(members)
            if self.mode == "lockstep":
                missing = self.wait_acks(stop, members)
                self.wait_commands(members - set(missing), stop)
            else:
                t0, paced_from = self._pace(t0, paced_from)
            self.apply_commands()
            self.world.step_tick()
            self._report_watchdogs()
            for cap in self.world.pop_freed_caps():
                self.event("cap_free", f"{cap} is unscrewed and free")

    def _pace(self, t0: int, paced_from: int) -> tuple[int, int]:
        """Realtime: sleep until the wall time of the next tick; restart the pace when far behind."""
        due = t0 + (self.world.tick + 1 - paced_from) * self.period_ns
        now = time.monotonic_ns()
        if now - due > MAX_LAG_NS:
            log.debug("tick %d: %.0f ms behind the wall clock, pace restarted", self.world.tick,
                      (now - due) / 1e6)
            return now, self.world.tick + 1
        if due > now:
            time.sleep((due - now) / NS)
        return t0, paced_from

    def close(self) -> None:
        for d in self._decls:
            d.undeclare()
        if self._barrier is not None:
            self._barrier.close()
        self._worker.close()
        self.bus.close()


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    common.log.setup(NAME, args.log_level)
    stop = stop_event()
    period_ns = s_to_ns(args.period_ms / 1000)
    try:
        world = World(cell=args.cell_model, scenario=args.scenario, seed=args.seed,
                      control_period_ns=period_ns)
    except (ValueError, FileNotFoundError) as e:
        log.error("cannot build the cell: %s", e)
        return 2
    log.info("cell %s model %s scenario %s seed %d: arms %s hands %s, %d physics steps per %.1f ms tick, %s",
             args.cell, args.cell_model, args.scenario, args.seed, world.arms, world.hands, world.substeps,
             args.period_ms, args.clock)
    with zenoh.open(config_from_args(args)) as session:
        sim = SimService(session, args, world)
        try:
            # the token last: whoever sees the sim alive finds its queryables and subscribers declared
            with alive(session, args.cell, NAME):
                sim.run(stop)
        finally:
            sim.close()
    log.info("stopped at tick %d (lockstep: %d ticks waited for a command sent before its ack)",
             world.tick, sim.commands_after_ack)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
