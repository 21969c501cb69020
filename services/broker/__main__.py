"""``python -m services.broker``: the plan broker (submit, status, cancel over the bus; plans in SQLite).

Liveliness: ``alive(cell, "broker")``.  Plans and their history persist in ``--db``; on start the
plans a previous broker left running are marked ``interrupted`` (see ``services.broker.store``).
"""

from __future__ import annotations

import argparse
import sys
import threading

import zenoh

import common.log
from common import tasks
from common.config import add_common_args, config_from_args
from common.service import alive, stop_event
from services.broker.service import Broker
from services.broker.store import PlanStore


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.broker", description=__doc__.split("\n\n")[0])
    p.add_argument("--db", default="runs/broker.sqlite", help="SQLite file of the plans (created if missing)")
    p.add_argument("--library", default=str(tasks.PLANS_DIR), help="directory of the plan library")
    p.add_argument("--wall-timeout", type=float, default=600.0, help="wall seconds per primitive")
    add_common_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    log = common.log.setup("broker", args.log_level)
    stop = stop_event()
    store = PlanStore(args.db)
    with zenoh.open(config_from_args(args)) as session, alive(session, args.cell, "broker"):
        broker = Broker(session, args.cell, store, tasks.Library(args.library), log, args.wall_timeout)
        worker = threading.Thread(target=broker.serve, args=(stop,), name="broker-queries", daemon=True)
        worker.start()
        log.info("up: plans in %s, library %s", args.db, args.library)
        while not stop.wait(0.5):
            pass
        worker.join(timeout=5.0)
        broker.close()
    store.close()
    log.info("stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
