"""Test helpers: a real Zenoh router on a free port, peers, and services as subprocesses."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import zenoh

from common.config import zenoh_config

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def router(port: int | None = None) -> Iterator[str]:
    """A real Zenoh router (a zenoh-python session in router mode) on loopback; yields its endpoint."""
    endpoint = f"tcp/127.0.0.1:{port or free_port()}"
    session = zenoh.open(zenoh_config("router", listen=[endpoint]))
    try:
        yield endpoint
    finally:
        session.close()


@contextlib.contextmanager
def peer(endpoint: str) -> Iterator[zenoh.Session]:
    session = zenoh.open(zenoh_config("peer", connect=[endpoint]))
    try:
        yield session
    finally:
        session.close()


class Service:
    """A service started as ``python -m services.<name> ...``; stopped with SIGINT."""

    def __init__(self, module: str, args: list[str], endpoint: str, cell: str, log_dir: Path,
                 env: dict[str, str] | None = None):
        self.module = module
        self.log_path = log_dir / f"{module.replace('.', '_')}-{os.getpid()}-{time.monotonic_ns()}.log"
        full_env = {**os.environ, "MP_CONNECT": endpoint, "MP_CELL": cell, "PYTHONUNBUFFERED": "1",
                    "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), **(env or {})}
        self._log = open(self.log_path, "wb")  # noqa: SIM115
        self.proc = subprocess.Popen([sys.executable, "-m", module, *args], cwd=ROOT, env=full_env,
                                     stdout=self._log, stderr=subprocess.STDOUT)

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGINT, then wait; SIGKILL only if it does not stop (the test then fails on the return code)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode


def wait_alive(session: zenoh.Session, key: str, timeout_s: float = 20.0) -> bool:
    """Wait until a liveliness token matching ``key`` is seen."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for reply in session.liveliness().get(key, timeout=1.0):
            if reply.ok is not None:
                return True
        time.sleep(0.1)
    return False
