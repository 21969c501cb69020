"""``python -m services.executor --embodiment torso/right``: runs primitives on one arm and hand.

Serves the embodiment's vocabulary (``services.executor.vocabulary``) over the bus: ``run``,
``cancel`` and ``vocabulary`` queryables, feedback and result streams (see
``services.executor.service``).  Liveliness: ``alive(cell, "executor-<side>")`` and the
vocabulary token ``keys.vocabulary_token(cell, side)``.
"""

from __future__ import annotations

import argparse
import sys
import threading

import zenoh

import common.log
from common.config import add_common_args, config_from_args
from common.service import alive, stop_event
from services.executor import vocabulary
from services.executor.service import ExecutorService


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.executor", description=__doc__.split("\n\n")[0])
    p.add_argument("--embodiment", required=True, help="torso/right | torso/left")
    p.add_argument("--period-ms", type=float, default=2.0, help="control period of the cell, ms")
    p.add_argument("--feedback-every", type=int, default=25, help="ticks between two feedback messages")
    add_common_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    if not (args.period_ms > 0 and args.feedback_every > 0):
        p.error("--period-ms and --feedback-every must be positive")
    try:
        emb = vocabulary.embodiment_for(args.embodiment, args.cell, args.period_ms * 1e-3)
    except ValueError as e:
        p.error(str(e))
    name = f"executor-{emb.side}"
    log = common.log.setup(name, args.log_level)
    stop = stop_event()
    voc = vocabulary.build(emb)
    with zenoh.open(config_from_args(args)) as session, alive(session, args.cell, name):
        service = ExecutorService(session, args.cell, voc, log, feedback_every=args.feedback_every)
        worker = threading.Thread(target=service.run, args=(stop,), name=f"{name}-tick", daemon=True)
        worker.start()
        log.info("up: %s, primitives %s (modules %s; skipped %s)", emb.name, voc.registry.names(),
                 list(voc.modules), list(voc.skipped))
        while not stop.wait(0.5):
            pass
        worker.join(timeout=5.0)
        service.close()
    log.info("stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
