"""Sim time vs wall time, and the lockstep tick barrier.

The cell's clock is the simulator's: ``stamp_ns = tick * period_ns``.  In
``realtime`` mode the sim paces ticks to the wall clock; in ``lockstep`` mode a
tick ends only once every *member* of the scope has acknowledged it.

Lockstep is hierarchical.  Scope ``sim`` has the device drivers as members;
scope ``arm/right`` has the arm's commanders (an executor, a CLI client) as
members, and so on.  A member

1. declares a liveliness token ``keys.lockstep_member(cell, scope, name)``
   (:class:`LockstepMember`), so the barrier knows it exists and forgets it
   the moment it dies;
2. for every tick it receives, sends its commands for that tick (stamped with
   the tick, ``source`` = its member name) and then a
   :class:`~common.messages.TickAck` on ``keys.lockstep_ack(cell, scope, name)``
   saying how many commands it sent.

The owner of the scope calls :meth:`TickBarrier.note` for each command it has
applied, and waits with :meth:`TickBarrier.wait` before it moves on: until every
member acked the tick *and* its commands of the tick have arrived.  Zenoh may
deliver a command after the ack that follows it (seen here on about 2 % of
ticks between two peers), which would otherwise break determinism.
"""

from __future__ import annotations

import threading
import time

import zenoh

from common import codec, keys
from common.messages import ClockTick, TickAck

NS = 1_000_000_000


def wall_ns() -> int:
    return time.time_ns()


def mono_ns() -> int:
    return time.monotonic_ns()


def s_to_ns(seconds: float) -> int:
    return int(round(seconds * NS))


def ns_to_s(ns: int) -> float:
    return ns / NS


def wait_clock(session: zenoh.Session, cell: str, timeout_s: float = 60.0) -> ClockTick:
    """The first valid ``ClockTick`` on ``keys.clock(cell)``: the cell's period and its mode.

    Services that do not own the clock (the executors) take the period and the mode from it rather than
    from flags that could disagree with the sim's (or a real cell's) clock.

    Raises:
        TimeoutError: no valid tick within ``timeout_s`` wall seconds (no clock in the cell).
    """
    got: list[ClockTick] = []
    ready = threading.Event()

    def on_tick(sample: zenoh.Sample) -> None:
        try:
            tick = codec.decode(sample.payload, ClockTick)
        except codec.CodecError:
            return
        if tick.period_ns > 0 and not ready.is_set():
            got.append(tick)
            ready.set()

    sub = session.declare_subscriber(keys.clock(cell), on_tick)
    try:
        if not ready.wait(timeout_s):
            raise TimeoutError(f"no clock tick on {keys.clock(cell)} within {timeout_s} s: is the sim up?")
    finally:
        sub.undeclare()
    return got[0]


def wait_period_ns(session: zenoh.Session, cell: str, timeout_s: float = 60.0) -> int:
    """The cell's control period, ns, from its first ``ClockTick`` (:func:`wait_clock`)."""
    return wait_clock(session, cell, timeout_s).period_ns


class ClockWatch:
    """The cell clock's newest stamp, for clients that stamp or show sim time.

    The clock ticks every control period: the newest tick is kept undecoded and decoded only when asked.

    Args:
        session: open Zenoh session.
        cell: cell id.
    """

    def __init__(self, session: zenoh.Session, cell: str):
        self._payload: bytes | None = None
        self._sub = session.declare_subscriber(keys.clock(cell), self._on_tick)

    def _on_tick(self, sample: zenoh.Sample) -> None:
        self._payload = sample.payload.to_bytes()

    def stamp_ns(self) -> int | None:
        """The newest tick's stamp (ns of sim time), or None before the first (or a malformed one)."""
        payload = self._payload
        if payload is None:
            return None
        try:
            return codec.decode(payload, ClockTick).stamp_ns
        except codec.CodecError:
            return None

    def close(self) -> None:
        self._sub.undeclare()


class TickBarrier:
    """Waits, tick by tick, for the acks of a dynamic set of members.

    Args:
        session: open Zenoh session.
        cell: cell id.
        scope: barrier scope, e.g. ``"sim"`` or ``keys.arm_scope("right")``.
        timeout_s: wall seconds to wait for a tick before giving up on the
            missing members (reported by :meth:`wait`).
    """

    def __init__(self, session: zenoh.Session, cell: str, scope: str, timeout_s: float = 2.0):
        self.timeout_s = timeout_s
        self._cv = threading.Condition()
        self._members: set[str] = set()
        self._acked: dict[str, int] = {}
        self._sent: dict[tuple[str, int], int] = {}  # (member, tick) -> commands the ack announced
        self._received: dict[tuple[str, int], int] = {}  # (member, tick) -> commands noted
        member_key = keys.lockstep_member(cell, scope, "*")
        # history=True: members that were alive before we subscribed count too.
        self._live_sub = session.liveliness().declare_subscriber(member_key, self._on_token, history=True)
        self._ack_sub = session.declare_subscriber(keys.lockstep_ack(cell, scope, "*"), self._on_ack)

    def _on_token(self, sample: zenoh.Sample) -> None:
        name = keys.last_chunk(sample.key_expr)
        with self._cv:
            if sample.kind == zenoh.SampleKind.PUT:
                self._members.add(name)
            else:
                self._members.discard(name)
                self._acked.pop(name, None)
            self._cv.notify_all()

    def _on_ack(self, sample: zenoh.Sample) -> None:
        try:
            ack = codec.decode(sample.payload, TickAck)
        except codec.CodecError:
            return
        with self._cv:
            if ack.tick > self._acked.get(ack.member, -1):
                self._acked[ack.member] = ack.tick
            if ack.sent:
                self._sent[(ack.member, ack.tick)] = ack.sent
            self._prune(ack.tick)
            self._cv.notify_all()

    def note(self, member: str, tick: int) -> None:
        """The owner has received (and applied) one command of ``tick`` from ``member``."""
        with self._cv:
            key = (member, tick)
            self._received[key] = self._received.get(key, 0) + 1
            self._cv.notify_all()

    def _prune(self, tick: int, keep: int = 8) -> None:
        if len(self._received) + len(self._sent) > 64:
            for d in (self._sent, self._received):
                for key in [k for k in d if k[1] < tick - keep]:
                    del d[key]

    def _done(self, member: str, tick: int) -> bool:
        acked = self._acked.get(member, -1)
        if acked < tick:
            return False
        key = (member, tick)
        return acked > tick or self._received.get(key, 0) >= self._sent.get(key, 0)

    @property
    def members(self) -> set[str]:
        with self._cv:
            return set(self._members)

    def _missing(self, tick: int, among: set[str] | None) -> list[str]:
        live = self._members if among is None else self._members & among
        return sorted(m for m in live if not self._done(m, tick))

    def wait(self, tick: int, members: set[str] | None = None) -> list[str]:
        """Block until every live member acked ``tick``; return the members that did not in time.

        Args:
            tick: the tick to wait for.
            members: wait only for these (still live) members: pass :attr:`members` as read
                *before* publishing the tick, since a member that joined afterwards never saw
                the tick and cannot ack it.  None: every live member.
        """
        deadline = time.monotonic() + self.timeout_s
        with self._cv:
            while True:
                missing = self._missing(tick, members)
                left = deadline - time.monotonic()
                if not missing or left <= 0:
                    return missing
                self._cv.wait(left)

    def wait_members(self, count: int, timeout_s: float) -> bool:
        """Block until at least ``count`` members are registered."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while len(self._members) < count:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
            return True

    def close(self) -> None:
        self._live_sub.undeclare()
        self._ack_sub.undeclare()


class LockstepMember:
    """Membership of one scope's barrier: a liveliness token and an ack publisher."""

    def __init__(self, session: zenoh.Session, cell: str, scope: str, name: str):
        self.name = name
        self._token = session.liveliness().declare_token(keys.lockstep_member(cell, scope, name))
        self._pub = session.declare_publisher(keys.lockstep_ack(cell, scope, name),
                                              encoding=codec.encoding(TickAck),
                                              congestion_control=zenoh.CongestionControl.BLOCK)
        self._lock = threading.Lock()
        self._closed = False

    def ack(self, tick: int, stamp_ns: int, sent: int = 0) -> None:
        """Done with ``tick``, after sending ``sent`` commands stamped with it."""
        payload = codec.encode(TickAck(stamp_ns=stamp_ns, tick=tick, member=self.name, sent=sent))
        with self._lock:  # an ack from another thread must not overlap close() (zenoh: "Already borrowed")
            if not self._closed:
                self._pub.put(payload)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._pub.undeclare()
            self._token.undeclare()
