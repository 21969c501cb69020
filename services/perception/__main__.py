"""``python -m services.perception``: the perception service of one cell.

Queryables ``mp/<cell>/perception/detect`` (DetectRequest -> DetectReply) and
``mp/<cell>/perception/cap`` (CapRequest -> CapReply); each asks the sim's camera
(``mp/<cell>/sim/camera/<camera>/snapshot``) for one RGB-D frame, and publishes what it saw on
``mp/<cell>/perception/annotated`` (AnnotatedImage, JPEG).  SIGINT or SIGTERM stops it (exit 0).
"""

from __future__ import annotations

import argparse
import os
import sys
import threading

# Before Open3D loads OpenMP: one thread.  On the cell's two cores the sim keeps one busy, and
# Open3D's threads fighting it doubled a detect's round trip (measured with the sim running: p50
# 510 -> 260 ms with one thread; MP_PERCEPTION_THREADS or OMP_NUM_THREADS change it).
os.environ.setdefault("OMP_NUM_THREADS", os.environ.get("MP_PERCEPTION_THREADS", "1"))

import zenoh  # noqa: E402

from common.config import add_common_args, config_from_args  # noqa: E402
from common.log import setup  # noqa: E402
from common.service import alive, stop_event  # noqa: E402
from services.perception import NAME  # noqa: E402
from services.perception.service import CAMERA_TIMEOUT_S, Perception  # noqa: E402


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.perception", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--camera-timeout", type=float, default=CAMERA_TIMEOUT_S,
                   help="seconds to wait for the sim's snapshot (default %(default)s)")
    add_common_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    log = setup(NAME, args.log_level)
    if not args.camera_timeout > 0:
        log.error("--camera-timeout must be positive, got %s s", args.camera_timeout)
        return 2
    stop = stop_event()
    with zenoh.open(config_from_args(args)) as session:
        service = Perception(session, args.cell, camera_timeout_s=args.camera_timeout)
        worker = threading.Thread(target=service.serve, args=(stop,), name="perception", daemon=True)
        worker.start()
        with alive(session, args.cell, NAME):
            log.info("serving %s perception/detect and perception/cap", args.cell)
            stop.wait()
        worker.join(timeout=10.0)
        service.close()
    log.info("stopped after %d answered queries", service.answered)
    return 0


if __name__ == "__main__":
    sys.exit(main())
