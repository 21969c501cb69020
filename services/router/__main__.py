"""The cell's Zenoh router: every service connects to it and finds the others through it.

Usage::

    python -m services.router [--listen tcp/0.0.0.0:7447] [--connect EP,...] [--cell cell0] [--zenohd]

By default the router is a zenoh-python session in mode ``router``.  With
``--zenohd`` it runs the ``zenohd`` binary instead (it must be on PATH) and a
client session next to it holds the liveliness token.  Either way the token is
``keys.alive(cell, "router")`` and SIGINT/SIGTERM stop it cleanly.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import signal
import subprocess
import threading
import time

import zenoh

import common.log
from common import config
from common.service import alive, stop_event

NAME = "router"
DEFAULT_LISTEN = "tcp/0.0.0.0:7447"
#: Seconds to wait for zenohd to accept a client session, and then to stop.
ZENOHD_START_TIMEOUT_S = 10.0
ZENOHD_STOP_TIMEOUT_S = 5.0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.router", description=__doc__.split("\n\n")[0])
    p.add_argument("--cell", default=os.environ.get("MP_CELL", config.DEFAULT_CELL),
                   help="cell id of the router's liveliness token (env MP_CELL)")
    p.add_argument("--listen", default=DEFAULT_LISTEN, help="comma-separated endpoints to listen on")
    p.add_argument("--connect", default="", help="comma-separated endpoints of other routers")
    p.add_argument("--multicast", action="store_true", help="enable UDP multicast scouting")
    p.add_argument("--zenohd", action="store_true", help="run the zenohd binary (on PATH) as the router")
    p.add_argument("--log-level", default=os.environ.get("MP_LOG", "INFO"))
    return p


def _split(value: str) -> list[str]:
    return [v.strip() for v in value.split(",") if v.strip()]


def run_session(args: argparse.Namespace, stop: threading.Event, log: logging.Logger) -> int:
    """The router as a zenoh-python session, until ``stop``."""
    listen = _split(args.listen)
    try:
        conf = config.zenoh_config("router", _split(args.connect), listen, multicast=args.multicast)
        session = zenoh.open(conf)
    except (zenoh.ZError, ValueError) as e:
        log.error("cannot start the router listening on %s: %s", ", ".join(listen), e)
        return 1
    with session, alive(session, args.cell, NAME):
        log.info("router %s listening on %s (cell %s)", session.info.zid(), ", ".join(listen), args.cell)
        stop.wait()
        log.info("stopping")
    return 0


def _zenohd_argv(binary: str, args: argparse.Namespace) -> list[str]:
    argv = [binary]
    for ep in _split(args.listen):
        argv += ["--listen", ep]
    for ep in _split(args.connect):
        argv += ["--connect", ep]
    if not args.multicast:
        argv.append("--no-multicast-scouting")
    return argv


def _open_client(endpoint: str, proc: subprocess.Popen, stop: threading.Event) -> zenoh.Session | None:
    """A client session to zenohd, retried until it accepts one (None: zenohd exited or stop)."""
    deadline = time.monotonic() + ZENOHD_START_TIMEOUT_S
    while proc.poll() is None and not stop.is_set():
        try:
            return zenoh.open(config.zenoh_config("client", [endpoint]))
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)
    return None


def _stop_child(proc: subprocess.Popen, log: logging.Logger) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)  # zenohd shuts down cleanly on it
        try:
            return proc.wait(ZENOHD_STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            log.warning("zenohd did not stop within %g s, killing it", ZENOHD_STOP_TIMEOUT_S)
            proc.kill()
    return proc.wait()


def run_zenohd(args: argparse.Namespace, stop: threading.Event, log: logging.Logger) -> int:
    """The router as a ``zenohd`` child process, with a client session holding the token."""
    from services.launcher.supervisor import loopback_endpoint

    binary = shutil.which("zenohd")
    if binary is None:
        log.error("--zenohd given but there is no zenohd on PATH (install it, or drop --zenohd)")
        return 2
    try:
        endpoint = loopback_endpoint(args.listen)
    except ValueError as e:
        log.error("%s", e)
        return 2
    argv = _zenohd_argv(binary, args)
    log.info("running %s", " ".join(argv))
    proc = subprocess.Popen(argv)
    try:
        session = _open_client(endpoint, proc, stop)
    except zenoh.ZError as e:
        log.error("zenohd did not accept a session on %s within %g s: %s", endpoint,
                  ZENOHD_START_TIMEOUT_S, e)
        _stop_child(proc, log)
        return 1
    if session is None:
        code = _stop_child(proc, log)
        if stop.is_set():
            return 0
        log.error("zenohd exited with code %d before accepting a session", code)
        return code or 1
    with session, alive(session, args.cell, NAME):
        log.info("zenohd (pid %d) up on %s (cell %s)", proc.pid, endpoint, args.cell)
        while not stop.wait(0.2) and proc.poll() is None:
            pass
    if proc.poll() is not None:
        log.error("zenohd exited with code %d", proc.returncode)
        return proc.returncode or 1
    log.info("stopping zenohd")
    _stop_child(proc, log)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    log = common.log.setup(NAME, args.log_level)
    zenoh.try_init_log_from_env()
    stop = stop_event()
    return run_zenohd(args, stop, log) if args.zenohd else run_session(args, stop, log)


if __name__ == "__main__":
    raise SystemExit(main())
