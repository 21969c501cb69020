"""``python -m services.executor --embodiment torso/right``: runs primitives on one arm and hand.

Serves the embodiment's vocabulary (``services.executor.vocabulary``) over the bus: ``run``,
``cancel`` and ``vocabulary`` queryables, feedback and result streams (see
``services.executor.service``).  Liveliness: ``alive(cell, "executor-<side>")`` and the
vocabulary token ``keys.vocabulary_token(cell, side)``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import threading
import time

import zenoh

import common.log
from common import keys
from common.clock import ns_to_s, wait_clock
from common.config import add_common_args, config_from_args
from common.messages import ClockTick
from common.service import alive, stop_event
from services.executor import vocabulary
from services.executor.queries import BusQueryPort
from services.executor.service import HOLD_S, ExecutorService


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.executor", description=__doc__.split("\n\n")[0])
    p.add_argument("--embodiment", required=True, help="torso/right | torso/left | panda/arm")
    p.add_argument("--period-ms", type=float, default=0.0,
                   help="control period of the cell, ms (default 0: read it from the cell's clock)")
    p.add_argument("--clock-wait-s", type=float, default=120.0,
                   help="wall seconds to wait for the cell's clock when --period-ms is 0 or --clock auto")
    p.add_argument("--clock", choices=("auto", "lockstep", "realtime"), default="auto",
                   help="the cell's clock mode (default auto: read it from the cell's clock); lockstep: hold "
                        "a tick while a query or a plan is open, so it takes one tick of sim time")
    p.add_argument("--feedback-every", type=int, default=25, help="ticks between two feedback messages")
    add_common_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    if not (args.period_ms >= 0 and args.feedback_every > 0 and args.clock_wait_s > 0):
        p.error("--period-ms must be >= 0, --feedback-every and --clock-wait-s positive")
    try:
        emb = vocabulary.embodiment_for(args.embodiment, args.cell, args.period_ms * 1e-3 or 1e-3)
    except ValueError as e:
        p.error(str(e))
    name = keys.service("executor", emb.side)
    log = common.log.setup(name, args.log_level)
    stop = stop_event()
    with zenoh.open(config_from_args(args)) as session:
        mode = args.clock
        if args.period_ms == 0 or mode == "auto":
            tick = clock_tick(session, args.cell, args.clock_wait_s, stop)
            if tick is None:
                log.error("no clock tick on %s within %.0f s: is the sim (or the cell's clock) up?",
                          keys.clock(args.cell), args.clock_wait_s)
                return 0 if stop.is_set() else 1
            if args.period_ms == 0:
                emb = dataclasses.replace(emb, period_s=ns_to_s(tick.period_ns))
            if mode == "auto":
                mode = tick.mode
        log.info("control period %.3f ms, clock %s", emb.period_s * 1e3, mode)
        port = BusQueryPort(session)  # perceptual primitives ask perception through it
        try:
            serve(session, args, dataclasses.replace(emb, queries=port), name, log, stop,
                  hold_s=HOLD_S if mode == "lockstep" else 0.0)
        finally:
            port.close()
    log.info("stopped")
    return 0


def clock_tick(session: zenoh.Session, cell: str, wait_s: float, stop: threading.Event) -> ClockTick | None:
    """The cell clock's first tick (its period and mode), waiting up to ``wait_s`` wall seconds; None on
    timeout or stop."""
    deadline = time.monotonic() + wait_s
    while not stop.is_set() and time.monotonic() < deadline:
        try:
            return wait_clock(session, cell, min(1.0, max(deadline - time.monotonic(), 0.01)))
        except TimeoutError:
            continue
    return None


def serve(session: zenoh.Session, args: argparse.Namespace, emb, name: str, log, stop,
          hold_s: float = 0.0) -> None:
    """Build the vocabulary for the embodiment and serve it until ``stop`` (``hold_s``: see
    :class:`ExecutorService`)."""
    voc = vocabulary.build(emb)
    with alive(session, args.cell, name):
        service = ExecutorService(session, args.cell, voc, log, feedback_every=args.feedback_every,
                                  hold_s=hold_s)
        worker = threading.Thread(target=service.run, args=(stop,), name=f"{name}-tick", daemon=True)
        worker.start()
        log.info("up: %s, primitives %s (modules %s; skipped %s)", emb.name, voc.registry.names(),
                 list(voc.modules), list(voc.skipped))
        while not stop.wait(0.5):
            pass
        worker.join(timeout=5.0)
        service.close()


if __name__ == "__main__":
    sys.exit(main())
