"""``python -m services.hand --side right|left``: the driver process of one hand.

Per :class:`~common.messages.HandHwState` from the sim (handled in a worker
thread, never in Zenoh's callback thread): publish the
:class:`~common.messages.HandState`; in ``lockstep`` wait for the hand's
commanders (scope ``hand/<side>``) to ack this tick; publish the
:class:`~common.messages.HandHwCommand`; in ``lockstep`` ack the sim's scope.
Commands arrive on ``keys.hand_cmd``; refusals and other events go out on
``keys.hand_event``.
"""

from __future__ import annotations

import argparse
import queue
import threading

import zenoh

from common import keys
from common import log as logs
from common.cell import build_cell
from common.clock import LockstepMember, TickBarrier
from common.config import add_common_args, config_from_args
from common.messages import DriverEvent, HandCommand, HandHwCommand, HandHwState, HandState
from common.service import Bus, alive, stop_event
from services.hand.driver import HandDriver


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.hand", description=__doc__.splitlines()[0])
    p.add_argument("--side", required=True, choices=keys.ALL_SIDES, help="which arm's hand")
    p.add_argument("--clock", default="realtime", choices=["realtime", "lockstep"],
                   help="lockstep: wait for the hand's commanders each tick and ack the sim")
    p.add_argument("--cell-model", default="torso", help="cell model used for the taxel kinematics")
    p.add_argument("--lockstep-timeout-s", type=float, default=5.0,
                   help="wall seconds to wait for the hand's commanders each tick (above the executor's "
                        "hold of a tick for a query or a plan, 3 s; below the sim's --lockstep-timeout-s)")
    return add_common_args(p)


class HandService:
    """The bus side of one hand driver.

    Args:
        session: open Zenoh session.
        cell: cell id.
        driver: the driver logic.
        lockstep: take part in the sim's tick barrier and own the hand's.
        timeout_s: lockstep wait for the hand's commanders, wall seconds.
    """

    def __init__(self, session: zenoh.Session, cell: str, driver: HandDriver, lockstep: bool,
                 timeout_s: float, log):
        self.cell, self.driver, self.side, self.log = cell, driver, driver.side, log
        self.name = driver.source
        self.bus = Bus(session)
        self._lock = threading.Lock()  # the driver is shared by the worker and the command callback
        self._states: queue.Queue[HandHwState] = queue.Queue()
        self.lockstep = lockstep
        self.barrier = TickBarrier(session, cell, keys.hand_scope(self.side), timeout_s) if lockstep else None
        self.member = LockstepMember(session, cell, keys.SIM_SCOPE, self.name) if lockstep else None
        self._subs = [
            self.bus.subscribe(keys.hw_hand_state(cell, self.side), HandHwState,
                               lambda m, _k: self._states.put(m), self._bad_state),
            self.bus.subscribe(keys.hand_cmd(cell, self.side), HandCommand, self._on_command,
                               self._bad_command),
        ]

    # ------------------------------------------------------------------ callbacks (Zenoh's threads)

    def _publish_event(self, kind: str, message: str) -> None:
        ev = DriverEvent(stamp_ns=self.driver.last_stamp_ns, source=self.name, kind=kind, message=message)
        self.log.warning("%s: %s", kind, message)
        self.bus.put(keys.hand_event(self.cell, self.side), ev)

    def _on_command(self, cmd: HandCommand, _key: str) -> None:
        try:
            with self._lock:
                ev = self.driver.set_command(cmd)
        except Exception as e:  # a bug must not take the hand down: report it, keep serving
            self.log.exception("command %s failed", cmd.mode)
            self._publish_event("error", f"command {cmd.mode!r}: {type(e).__name__}: {e}")
            return
        finally:
            if self.barrier is not None:  # handled: the commander's tick may go on
                self.barrier.note(cmd.source, cmd.tick)
        if ev is not None:
            self.log.warning("refused: %s", ev.message)
            self.bus.put(keys.hand_event(self.cell, self.side), ev)

    def _bad_command(self, key: str, err: Exception) -> None:
        with self._lock:
            self.driver.set_command(HandCommand(stamp_ns=self.driver.last_stamp_ns, tick=0, mode="stop"))
        self._publish_event("refused", f"{key}: {err}")

    def _bad_state(self, key: str, err: Exception) -> None:
        self._publish_event("bad_state", f"{key}: {err}")

    # ------------------------------------------------------------------ worker

    def _next_state(self, timeout_s: float) -> HandHwState | None:
        """The next state; in realtime only the newest of a backlog (stale states are worthless)."""
        try:
            hw = self._states.get(timeout=timeout_s)
        except queue.Empty:
            return None
        if not self.lockstep:
            while True:
                try:
                    hw = self._states.get_nowait()
                except queue.Empty:
                    break
        return hw

    def handle(self, hw: HandHwState) -> None:
        """One tick: state out, wait for the commanders, command out, ack."""
        try:
            with self._lock:
                state: HandState = self.driver.on_hw_state(hw)
        except ValueError as e:
            self._publish_event("bad_state", str(e))
            state = None
        if state is not None:
            members = self.barrier.members if self.barrier is not None else set()
            self.bus.put(keys.hand_state(self.cell, self.side), state)
            if self.barrier is not None:
                missing = self.barrier.wait(hw.tick, members)
                if missing:
                    self._publish_event("lockstep_timeout", f"tick {hw.tick}: no ack from {missing}")
            with self._lock:
                cmd: HandHwCommand = self.driver.command(hw.tick)
                events = self.driver.pop_events()
            self.bus.put(keys.hw_hand_cmd(self.cell, self.side), cmd)
            for ev in events:
                self.log.info("%s: %s", ev.kind, ev.message)
                self.bus.put(keys.hand_event(self.cell, self.side), ev)
        if self.member is not None:
            self.member.ack(hw.tick, hw.stamp_ns)

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            hw = self._next_state(0.1)
            if hw is None:
                continue
            try:
                self.handle(hw)
            except Exception as e:  # a bug must not take the hand down: report it, keep serving
                self.log.exception("tick %d failed", hw.tick)
                self._publish_event("error", f"tick {hw.tick}: {type(e).__name__}: {e}")
                if self.member is not None:
                    self.member.ack(hw.tick, hw.stamp_ns)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        if self.barrier is not None:
            self.barrier.close()
        if self.member is not None:
            self.member.close()
        self.bus.close()


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    name = keys.service("hand", args.side)
    log = logs.setup(name, args.log_level)
    stop = stop_event()
    driver = HandDriver(build_cell(args.cell_model), args.side)
    with zenoh.open(config_from_args(args)) as session, alive(session, args.cell, name):
        service = HandService(session, args.cell, driver, args.clock == "lockstep",
                              args.lockstep_timeout_s, log)
        log.info("up: %s hand, %d actuators, clock %s", driver.kind.name, driver.layout.n_act, args.clock)
        try:
            service.run(stop)
        finally:
            service.close()
    log.info("stopped")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
