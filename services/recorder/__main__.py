"""``python -m services.recorder``: record a cell's key space into one MCAP file per run.

Subscribes to ``--topics`` (default ``mp/<cell>/**``) and to the liveliness tokens
``mp/<cell>/alive/*`` (a channel of their own), and writes
``<output-dir>/<UTC timestamp>-<cell>.mcap`` (its path is printed at start).  SIGINT or
SIGTERM finishes the file whole; see :mod:`services.recorder.writer` for what survives
``kill -9``.
"""

from __future__ import annotations

import argparse
import os
import resource
import socket
import subprocess
import sys
import time
from pathlib import Path

import zenoh

from common import keys
from common.config import add_common_args, config_from_args
from common.log import setup
from common.service import alive, stop_event
from services.recorder import NAME, writer
from services.recorder.writer import McapRecorder, iso_utc

REPO_ROOT = Path(__file__).resolve().parents[2]
GIT_TIMEOUT_S = 5.0
POLL_S = 0.2  # how often the main thread checks the writer's health


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.recorder", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--output-dir", default="runs", help="directory of the recordings (created if missing)")
    p.add_argument("--topics", nargs="+", default=None, metavar="KEYEXPR",
                   help="key expressions to record (default: mp/<cell>/**)")
    p.add_argument("--exclude", nargs="+", action="extend", default=[], metavar="KEYEXPR",
                   help="key expressions not to record, e.g. 'mp/*/lockstep/**'")
    p.add_argument("--scenario", default="", help="scenario name for the run metadata")
    p.add_argument("--seed", type=int, default=None, help="scenario seed for the run metadata")
    p.add_argument("--chunk-size", type=int, default=writer.DEFAULT_CHUNK_SIZE,
                   help="bytes after which a chunk ends (default %(default)s)")
    p.add_argument("--chunk-period", type=float, default=writer.DEFAULT_CHUNK_PERIOD_S,
                   help="wall seconds after which an open chunk ends (default %(default)s)")
    p.add_argument("--queue-size", type=int, default=writer.DEFAULT_QUEUE_SIZE,
                   help="samples waiting for the writer before new ones are dropped")
    add_common_args(p)
    return p


def revision() -> str:
    """Code revision: env ``MP_REVISION``, else ``git rev-parse HEAD`` of this checkout, else ``unknown``."""
    env = os.environ.get("MP_REVISION")
    if env:
        return env
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True,
                             timeout=GIT_TIMEOUT_S, check=True)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def output_path(output_dir: str, cell: str, wall_ns: int) -> Path:
    """``<output-dir>/<UTC timestamp>-<cell>.mcap``, with ``-2``, ``-3``... if that file exists."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(wall_ns // 1_000_000_000))
    base = Path(output_dir) / f"{stamp}-{cell}"
    path = base.with_suffix(".mcap")
    n = 2
    while path.exists():
        path = Path(f"{base}-{n}.mcap")
        n += 1
    return path


def key_exprs(texts: list[str], flag: str) -> list[zenoh.KeyExpr]:
    """Parse key expressions, naming the flag and the text of a bad one."""
    out = []
    for text in texts:
        try:
            out.append(zenoh.KeyExpr(text))
        except Exception as e:  # noqa: BLE001 -- zenoh raises its own ZError
            raise SystemExit(f"{flag}: {text!r} is not a valid key expression: {e}") from e
    return out


def run_metadata(args, topics: list[str], wall_ns: int) -> dict[str, str]:
    return {"cell": args.cell, "scenario": args.scenario, "seed": "" if args.seed is None else str(args.seed),
            "revision": revision(), "host": socket.gethostname(), "start_wall_time": iso_utc(wall_ns),
            "start_wall_time_ns": str(wall_ns), "topics": " ".join(topics), "exclude": " ".join(args.exclude),
            "recorder_pid": str(os.getpid())}


def _wait(stop, recorder: McapRecorder, log) -> bool:
    """Block until SIGINT/SIGTERM (True) or until the writer thread dies (False); report drops."""
    dropped = 0
    while not stop.wait(POLL_S):
        if not recorder.alive:
            log.error("the writer stopped (%s); ending the recording", recorder.error)
            return False
        if recorder.stats.dropped > dropped:
            log.warning("writer queue full: %d samples dropped so far (raise --queue-size or --exclude"
                        " high-rate keys)", recorder.stats.dropped)
            dropped = recorder.stats.dropped
    return True


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    log = setup(NAME, args.log_level)
    if args.chunk_size <= 0 or not args.chunk_period > 0 or args.queue_size <= 0:
        log.error("--chunk-size (%d B), --chunk-period (%s s) and --queue-size (%d) must be positive",
                  args.chunk_size, args.chunk_period, args.queue_size)
        return 2
    topics = args.topics or [keys.everything(args.cell)]
    key_exprs(topics, "--topics")
    excludes = key_exprs(args.exclude, "--exclude")
    stop = stop_event()
    wall_ns = time.time_ns()
    path = output_path(args.output_dir, args.cell, wall_ns)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        recorder = McapRecorder(str(path), run_metadata(args, topics, wall_ns), chunk_size=args.chunk_size,
                                chunk_period_s=args.chunk_period, queue_size=args.queue_size,
                                exclude=lambda key: any(ex.includes(zenoh.KeyExpr(key)) for ex in excludes))
    except OSError as e:
        log.error("cannot create %s: %s", path, e)
        return 2
    print(f"recording to {path}", flush=True)
    alive_topic = keys.alive_all(args.cell)

    def on_sample(sample: zenoh.Sample) -> None:
        recorder.put_sample(str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes(),
                            time.time_ns())

    def on_liveliness(sample: zenoh.Sample) -> None:
        recorder.put_liveliness(alive_topic, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT,
                                time.time_ns())

    failed = False
    try:
        with zenoh.open(config_from_args(args)) as session:
            # subscribe first: once the token is seen, the recorder is listening
            subs = [session.declare_subscriber(t, on_sample) for t in topics]
            subs.append(session.liveliness().declare_subscriber(alive_topic, on_liveliness, history=True))
            with alive(session, args.cell, NAME):
                log.info("recording %s (+ liveliness %s) to %s", " ".join(topics), alive_topic, path)
                failed = not _wait(stop, recorder, log)
                for s in subs:  # stop listening before our token goes: it is not recorded leaving
                    s.undeclare()
    finally:
        stats = recorder.close()
    failed = failed or recorder.error is not None
    use = resource.getrusage(resource.RUSAGE_SELF)  # the recorder's own share of the machine
    log.info("%s: %d messages on %d topics, %d raw, %d dropped, %d excluded; %.1f s CPU (%.1f user, %.1f "
             "system)%s", path, stats.total, len(stats.written), stats.raw, stats.dropped, stats.excluded,
             use.ru_utime + use.ru_stime, use.ru_utime, use.ru_stime, " (FAILED)" if failed else "")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
