"""``python -m services.arm --side right|left``: the driver of one PA-10 arm.

Per hardware state from the sim (worked off a queue in a worker thread, never in Zenoh's callback
thread): publish the :class:`ArmState`; in ``lockstep``, wait until the arm's commanders (scope
``arm/<side>``) have acked the tick; compute and publish the :class:`ArmHwCommand`; in ``lockstep``,
ack the tick in the sim's scope.  Commands (twist, joint velocity, trajectory) are applied in the
subscriber callbacks; a command that does not decode is refused like any other bad command.
"""

from __future__ import annotations

import argparse
import logging
import math
import queue
import sys
import threading
import time

import zenoh

import common.log
from common import codec, keys
from common.clock import LockstepMember, TickBarrier
from common.config import add_common_args, config_from_args
from common.messages import (
    ArmHwCommand,
    ArmHwState,
    ArmState,
    DriverEvent,
    JointTrajectoryCommand,
    JointVelocityCommand,
    TareRequest,
    TwistCommand,
)
from common.service import Bus, alive, reply, reply_error, stop_event
from services.arm.driver import ArmDriver, DriverConfig
from services.arm.kinematics import ArmKinematics

#: Seconds between two log lines about the same recurring problem.
LOG_EVERY_S = 5.0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.arm", description=__doc__.split("\n\n")[0])
    p.add_argument("--side", choices=keys.ALL_SIDES, required=True)
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime",
                   help="lockstep: wait for the arm's commanders each tick and ack the sim's barrier")
    p.add_argument("--cell-model", default="torso", help="cell model name, models/<name>.xml (as the sim)")
    p.add_argument("--max-linear-m-s", type=float, default=0.5, help="twists faster than this are refused")
    p.add_argument("--max-angular-rad-s", type=float, default=1.5, help="twists faster than this are refused")
    p.add_argument("--watchdog-ms", type=float, default=50.0,
                   help="sim ms after which a streaming command no longer moves the arm")
    p.add_argument("--barrier-timeout-s", type=float, default=5.0,
                   help="lockstep: wall seconds to wait for the commanders of one tick; keep it above the "
                        "executor's hold of a tick for a query or a plan (3 s) and below the sim's "
                        "--lockstep-timeout-s, so that the sim never gives up on the arm first")
    add_common_args(p)
    return p


class _Throttle:
    """Lets a message through once per ``every_s`` per key, counting the ones it held back."""

    def __init__(self, log: logging.Logger, every_s: float = LOG_EVERY_S):
        self.log, self.every_s = log, every_s
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def warning(self, key: str, text: str) -> None:
        now = time.monotonic()
        if now - self._last.get(key, -1e9) < self.every_s:
            self._held[key] = self._held.get(key, 0) + 1
            return
        held = self._held.pop(key, 0)
        self._last[key] = now
        self.log.warning("%s%s", text, f" (+{held} more like it)" if held else "")


class ArmService:
    """The bus side of one arm driver: subscriptions, the tick worker, the lockstep handshakes."""

    def __init__(self, session: zenoh.Session, args: argparse.Namespace, driver: ArmDriver,
                 log: logging.Logger):
        self.session, self.args, self.driver, self.log = session, args, driver, log
        self.cell, self.side = args.cell, args.side
        self.lockstep = args.clock == "lockstep"
        self.bus = Bus(session)
        self.throttle = _Throttle(log)
        self.states: queue.Queue[ArmHwState] = queue.Queue()
        self.name = keys.service("arm", self.side)
        self.barrier = TickBarrier(session, self.cell, keys.arm_scope(self.side), args.barrier_timeout_s) \
            if self.lockstep else None
        for key, cls in ((keys.arm_state(self.cell, self.side), ArmState),
                         (keys.hw_arm_cmd(self.cell, self.side), ArmHwCommand),
                         (keys.arm_event(self.cell, self.side), DriverEvent)):
            self.bus.publisher(key, cls)
        self._subs = [
            self.bus.subscribe(keys.hw_arm_state(self.cell, self.side), ArmHwState,
                               lambda st, _k: self.states.put(st), self._bad_state),
            self._command_sub("twist", TwistCommand, driver.set_twist),
            self._command_sub("joint_velocity", JointVelocityCommand, driver.set_joint_velocity),
            self._command_sub("trajectory", JointTrajectoryCommand, driver.set_trajectory),
        ]
        self._tare = session.declare_queryable(keys.arm_tare(self.cell, self.side), self._on_tare)
        # last: the sim waits for a member from the moment it sees it, so be ready for its states first
        self.member = LockstepMember(session, self.cell, keys.SIM_SCOPE, self.name) if self.lockstep else None

    # ------------------------------------------------------------ callbacks (Zenoh threads)

    def _bad_state(self, key: str, error: Exception) -> None:
        self.throttle.warning("hw_state", f"ignored a hardware state on {key}: {error}")

    def _command_sub(self, kind: str, cls: type, apply) -> zenoh.Subscriber:
        def on_command(cmd, _key: str) -> None:
            apply(cmd)
            if self.barrier is not None:  # applied: the commander's tick may go on
                self.barrier.note(cmd.source, cmd.tick)
            self.publish_events()

        def on_error(key: str, error: Exception) -> None:
            self.driver.refuse(f"{kind} command on {key} does not decode: {error}")
            self.publish_events()

        return self.bus.subscribe(keys.arm_cmd(self.cell, self.side, kind), cls, on_command, on_error)

    def _on_tare(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload
            request = codec.decode(payload, TareRequest) if payload is not None and len(payload.to_bytes()) \
                else TareRequest()
        except codec.CodecError as e:
            reply_error(query, f"tare: {e}")
            return
        answer = self.driver.tare(request)
        reply(query, answer)
        self.log.info("tare (reset=%s): ok=%s offset=%s", request.reset, answer.ok,
                      [round(v, 4) for v in answer.offset])

    def publish_events(self) -> None:
        for event in self.driver.pop_events():
            (self.log.warning if event.kind in ("refused", "watchdog", "stale") else self.log.info)(
                "%s: %s", event.kind, event.message)
            self.bus.put(keys.arm_event(self.cell, self.side), event)

    # ------------------------------------------------------------ the tick worker

    def _latest_state(self, stop: threading.Event) -> ArmHwState | None:
        """The newest queued state (older ones are stale: the sim has moved on), or None on stop."""
        while not stop.is_set():
            try:
                st = self.states.get(timeout=0.1)
            except queue.Empty:
                continue
            while True:
                try:
                    st = self.states.get_nowait()
                except queue.Empty:
                    return st
        return None

    def tick(self, st: ArmHwState) -> None:
        """One control tick: state out, (lockstep) the commanders' acks, command out."""
        try:
            arm_state = self.driver.on_hw_state(st)
        except ValueError as e:
            self.throttle.warning("hw_state", f"ignored a hardware state: {e}")
            return
        members = self.barrier.members if self.barrier is not None else set()
        self.bus.put(keys.arm_state(self.cell, self.side), arm_state)
        if self.barrier is not None:
            missing = self.barrier.wait(st.tick, members)
            if missing:
                self.throttle.warning("barrier", f"tick {st.tick}: no ack from {missing} within "
                                                 f"{self.barrier.timeout_s} s; going on without")
        command = self.driver.command(st.tick)
        self.bus.put(keys.hw_arm_cmd(self.cell, self.side), command)
        self.publish_events()

    def run(self, stop: threading.Event) -> None:
        while (st := self._latest_state(stop)) is not None:
            try:
                self.tick(st)
            except Exception:  # a bug in one tick must not end the driver: log it, go on
                self.log.exception("tick %d failed", st.tick)
            finally:
                # even a tick without output is done: the sim must not wait for it
                if self.member is not None:
                    self.member.ack(st.tick, st.stamp_ns)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._tare.undeclare()
        if self.barrier is not None:
            self.barrier.close()
        if self.member is not None:
            self.member.close()
        self.bus.close()


def _check_args(p: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    for flag in ("max_linear_m_s", "max_angular_rad_s", "watchdog_ms", "barrier_timeout_s"):
        value = getattr(args, flag)
        if not math.isfinite(value) or value <= 0:
            p.error(f"--{flag.replace('_', '-')} {value}: must be a positive number")


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    _check_args(p, args)
    name = keys.service("arm", args.side)
    log = common.log.setup(name, args.log_level)
    stop = stop_event()
    try:
        kin = ArmKinematics.from_cell(args.side, args.cell_model)
    except (ValueError, FileNotFoundError) as e:
        log.error("cannot load the %s arm of model %r: %s", args.side, args.cell_model, e)
        return 2
    config = DriverConfig(max_linear_m_s=args.max_linear_m_s, max_angular_rad_s=args.max_angular_rad_s,
                          watchdog_ns=int(args.watchdog_ms * 1e6))
    driver = ArmDriver(kin, config)
    with zenoh.open(config_from_args(args)) as session, alive(session, args.cell, name):
        service = ArmService(session, args, driver, log)
        worker = threading.Thread(target=service.run, args=(stop,), name=f"{name}-tick", daemon=True)
        worker.start()
        log.info("up: cell %s, %s clock, hand load %.3f kg, velocity limits %s rad/s", args.cell, args.clock,
                 kin.hand_load.mass_kg, kin.velocity_limit.round(3).tolist())
        while not stop.wait(0.5):
            pass
        worker.join(timeout=5.0)
        service.close()
    log.info("stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
