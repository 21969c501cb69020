"""``mp guarded-move``: move a hand along a direction until the wrist force passes a threshold.

The core of the chapter's explore primitive (Sec. 3.3), run as a client over the
bus: it streams twist commands to the arm driver, reads the driver's wrench, and
stops at the first tick whose force norm passes the threshold.  It is a member
of the arm's lockstep scope, so in ``lockstep`` mode every tick waits for its
command and the run is deterministic; in ``realtime`` it just keeps up.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import queue
import sys
import time

import numpy as np
import zenoh

from common import codec, keys
from common.clock import LockstepMember
from common.config import add_common_args, config_from_args
from common.messages import ArmState, DriverEvent, TareReply, TareRequest, TwistCommand
from common.service import Bus


@dataclasses.dataclass(frozen=True)
class GuardedMoveResult:
    """Outcome of one guarded move.  Positions in m, base frame; forces in N."""
    event: str  # "contact" | "max_distance" | "timeout" | "arm_event"
    contact_position: tuple[float, float, float] | None
    start_position: tuple[float, float, float]
    stop_position: tuple[float, float, float]
    distance_m: float
    force_at_stop_n: float
    peak_force_n: float
    ticks: int
    sim_time_s: float
    wall_time_s: float
    message: str = ""


def parse_vector(text: str) -> np.ndarray:
    """'0,0,-1' -> unit vector (3,).  Raises ValueError naming the problem."""
    try:
        v = np.array([float(x) for x in text.split(",")], dtype=float)
    except ValueError as e:
        raise ValueError(f"--direction {text!r}: not three comma-separated numbers") from e
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) < 1e-9:
        raise ValueError(f"--direction {text!r}: need three finite numbers, not all zero")
    return v / np.linalg.norm(v)


class GuardedMove:
    """Decides, tick by tick, the twist of a guarded move (pure logic, no bus).

    Args:
        direction: (3,) unit vector, base frame.
        speed_m_s: hand speed along ``direction``.
        force_n: stop when the norm of the contact force exceeds this.
        max_distance_m: give up after this travel.
    """

    def __init__(self, direction: np.ndarray, speed_m_s: float, force_n: float, max_distance_m: float,
                 start_ns: int = 0):
        if not (0 < speed_m_s <= 0.5):
            raise ValueError(f"--speed {speed_m_s}: must be in (0, 0.5] m/s")
        if not (0 < force_n <= 200):
            raise ValueError(f"--force {force_n}: must be in (0, 200] N")
        if not (0 < max_distance_m <= 2):
            raise ValueError(f"--max-distance {max_distance_m}: must be in (0, 2] m")
        self.direction, self.speed = direction, speed_m_s
        self.force_n, self.max_distance = force_n, max_distance_m
        self.start_ns = start_ns  # hold still until this sim time: reproducible runs in lockstep
        self.start: np.ndarray | None = None
        self.peak = 0.0
        self.done: str | None = None
        self.contact: np.ndarray | None = None

    def step(self, state: ArmState) -> np.ndarray:
        """Twist (6,) to command after ``state``; sets ``done`` when the move ends."""
        pos = np.array(state.ee_pose[:3])
        if state.stamp_ns < self.start_ns:
            return np.zeros(6)
        if self.start is None:
            self.start = pos
        force = float(np.linalg.norm(state.wrench_base[:3]))
        self.peak = max(self.peak, force)
        if self.done is None:
            if force >= self.force_n:
                self.done, self.contact = "contact", pos
            elif np.linalg.norm(pos - self.start) >= self.max_distance:
                self.done = "max_distance"
        if self.done:
            return np.zeros(6)
        return np.concatenate([self.direction * self.speed, np.zeros(3)])


def run(session: zenoh.Session, cell: str, side: str, move: GuardedMove, timeout_s: float,
        settle_ticks: int = 25, tare: bool = True, log=print,
        first_state_timeout_s: float = 15.0) -> GuardedMoveResult:
    """Run a guarded move over the bus; returns when it ends (and the arm has been stopped)."""
    bus = Bus(session)
    states: queue.Queue[ArmState] = queue.Queue()
    events: queue.Queue[DriverEvent] = queue.Queue()
    name = f"guarded-move-{os.getpid()}"
    sub = bus.subscribe(keys.arm_state(cell, side), ArmState, lambda s, _k: states.put(s))
    ev_sub = bus.subscribe(keys.arm_event(cell, side), DriverEvent, lambda e, _k: events.put(e))
    twist_key = keys.arm_cmd(cell, side, "twist")
    t_wall = time.monotonic()
    member = None
    try:
        try:  # the arm is ticking (and the routes to it are known) before we tare and join its clock
            states.get(timeout=first_state_timeout_s)
        except queue.Empty:
            raise TimeoutError(f"no state from arm {side} of cell {cell} within "
                               f"{first_state_timeout_s:.0f} s (is the sim ticking?)") from None
        if tare:
            reply = bus.query(keys.arm_tare(cell, side), TareRequest(), TareReply, timeout_s=10.0)
            log(f"tared wrist wrench offset {np.round(reply.offset, 3).tolist()}")
        member = LockstepMember(session, cell, keys.arm_scope(side), name)
        first = last = None
        stop_ticks = 0
        while stop_ticks <= settle_ticks:
            wait = first_state_timeout_s if first is None else timeout_s - (time.monotonic() - t_wall)
            try:
                st = states.get(timeout=max(0.05, wait))
            except queue.Empty:
                if first is None:
                    raise TimeoutError(f"no state from arm {side} of cell {cell} within {wait:.0f} s "
                                       "(is the sim ticking?)") from None
                move.done = move.done or "timeout"
                break
            if first is None and 0 < move.start_ns < st.stamp_ns:
                raise RuntimeError(f"joined at sim time {st.stamp_ns / 1e9:.3f} s, after --start-time "
                                   f"{move.start_ns / 1e9:.3f} s: the run would not be reproducible")
            first = st if first is None else first
            # in realtime a loaded machine can leave states queued: judge the force on each, but command
            # on the newest, since a twist answering a stale state keeps the hand pressing on meanwhile
            # (in lockstep there is never more than one: the sim waits for this tick's command)
            while not states.empty():
                move.step(st)
                member.ack(st.tick, st.stamp_ns, sent=0)
                st = states.get_nowait()
            twist = move.step(st)
            if time.monotonic() - t_wall > timeout_s and not move.done:
                move.done = "timeout"
                twist = np.zeros(6)
            # the driver's own guard stops the hand a round trip sooner than this loop can (realtime)
            guard = 0.0 if move.done else move.force_n
            bus.put(twist_key, TwistCommand(stamp_ns=st.stamp_ns, tick=st.tick, twist=tuple(twist.tolist()),
                                            frame="base", source=name, stop_force_n=guard))
            member.ack(st.tick, st.stamp_ns, sent=1)
            last = st
            if move.done:
                stop_ticks += 1
            while not events.empty():
                ev = events.get()
                if ev.kind in ("refused", "watchdog") and not move.done:
                    log(f"arm event: {ev.kind}: {ev.message}")
    finally:
        if member is not None:
            member.close()
        sub.undeclare()
        ev_sub.undeclare()
    start = move.start if move.start is not None else np.zeros(3)
    stop = np.array(last.ee_pose[:3]) if last is not None else start
    return GuardedMoveResult(
        event=move.done or "timeout",
        contact_position=tuple(move.contact.tolist()) if move.contact is not None else None,
        start_position=tuple(start.tolist()), stop_position=tuple(stop.tolist()),
        distance_m=float(np.linalg.norm(stop - start)),
        force_at_stop_n=float(np.linalg.norm(last.wrench_base[:3])) if last is not None else math.nan,
        peak_force_n=move.peak, ticks=(last.tick - first.tick) if last is not None else 0,
        sim_time_s=(last.stamp_ns - first.stamp_ns) * 1e-9 if last is not None else 0.0,
        wall_time_s=time.monotonic() - t_wall)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("guarded-move",
                       help="move a hand along a direction until the wrist force passes a threshold")
    p.add_argument("--arm", choices=keys.ALL_SIDES, default="right")
    p.add_argument("--direction", default="0,0,-1", help="x,y,z in the base frame (normalised)")
    p.add_argument("--speed", type=float, default=0.005, help="m/s")
    p.add_argument("--force", type=float, default=2.0, help="N, threshold on the wrist force norm")
    p.add_argument("--max-distance", type=float, default=0.5, help="m")
    p.add_argument("--timeout", type=float, default=300.0, help="wall seconds")
    p.add_argument("--no-tare", action="store_true", help="keep the driver's current wrench zero")
    p.add_argument("--start-time", type=float, default=0.0,
                   help="sim seconds: hold still until then (lockstep runs then repeat bit for bit)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_common_args(p)
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    try:
        move = GuardedMove(parse_vector(args.direction), args.speed, args.force, args.max_distance,
                           start_ns=int(args.start_time * 1e9))
    except ValueError as e:
        print(f"mp guarded-move: {e}", file=sys.stderr)
        return 2
    with zenoh.open(config_from_args(args)) as session:
        try:
            res = run(session, args.cell, args.arm, move, args.timeout, tare=not args.no_tare,
                      log=lambda s: print(s, file=sys.stderr))
        except (TimeoutError, RuntimeError, codec.CodecError) as e:
            print(f"mp guarded-move: {e}", file=sys.stderr)
            return 1
    if args.json:
        print(json.dumps(dataclasses.asdict(res)))
    else:
        print(f"event: {res.event}")
        if res.contact_position:
            print("contact at x={:.4f} y={:.4f} z={:.4f} m (base frame)".format(*res.contact_position))
        print(f"travelled {res.distance_m * 1000:.1f} mm, force at stop {res.force_at_stop_n:.2f} N, "
              f"peak {res.peak_force_n:.2f} N, {res.ticks} ticks, {res.wall_time_s:.1f} s wall")
    return 0 if res.event == "contact" else 1
