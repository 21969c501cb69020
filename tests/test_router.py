"""``python -m services.router`` as a subprocess: its token, routing between clients, clean stop on
SIGINT, clear errors, and the ``--zenohd`` path (with a stand-in zenohd: the real one is not installed)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
import uuid
from pathlib import Path

import pytest
import zenoh

from common import config, keys
from services.launcher.supervisor import process_running

REPO = Path(__file__).resolve().parents[1]
#: Deadlines (s) that only bound a broken run.
UP_DEADLINE_S = 20.0
STOP_DEADLINE_S = 10.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_router(*args: str, env: dict[str, str] | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "services.router", *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def stop(proc: subprocess.Popen) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=STOP_DEADLINE_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        raise AssertionError(f"router did not stop on SIGINT:\n{out}") from None
    return proc.returncode, out


def client(endpoint: str) -> zenoh.Session:
    """A client session, retried until the router accepts it."""
    deadline = time.monotonic() + UP_DEADLINE_S
    while True:
        try:
            return zenoh.open(config.zenoh_config("client", [endpoint]))
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def tokens(session: zenoh.Session, cell: str) -> list[str]:
    return sorted(str(r.ok.key_expr) for r in session.liveliness().get(keys.alive_all(cell), timeout=2.0)
                  if r.ok is not None)


def wait_tokens(session: zenoh.Session, cell: str) -> list[str]:
    """Tokens of ``cell`` once there are any (the router listens a moment before it declares its own)."""
    deadline = time.monotonic() + UP_DEADLINE_S
    while not (found := tokens(session, cell)) and time.monotonic() < deadline:
        time.sleep(0.05)
    return found


@pytest.fixture
def cell() -> str:
    return f"rt{uuid.uuid4().hex[:8]}"


def test_router_holds_its_token_routes_and_stops_on_sigint(cell):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = start_router("--listen", endpoint, "--cell", cell)
    try:
        with client(endpoint) as a, client(endpoint) as b:
            assert wait_tokens(a, cell) == [keys.alive(cell, "router")]
            got: list[bytes] = []
            arrived = threading.Event()

            def on_sample(sample: zenoh.Sample) -> None:
                got.append(bytes(sample.payload.to_bytes()))
                arrived.set()

            sub = b.declare_subscriber(keys.sim_event(cell), on_sample)
            deadline = time.monotonic() + UP_DEADLINE_S
            while not arrived.is_set() and time.monotonic() < deadline:
                a.put(keys.sim_event(cell), b"through the router")  # until the subscription has propagated
                arrived.wait(0.1)
            sub.undeclare()
            assert got and got[0] == b"through the router"
    finally:
        code, out = stop(proc)
    assert code == 0, out
    assert f"listening on {endpoint} (cell {cell})" in out and "stopping" in out


def test_router_reports_a_port_it_cannot_listen_on(cell):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        endpoint = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        proc = start_router("--listen", endpoint, "--cell", cell)
        out, _ = proc.communicate(timeout=UP_DEADLINE_S)
    assert proc.returncode == 1
    assert f"cannot start the router listening on {endpoint}" in out


def test_router_rejects_a_malformed_endpoint(cell):
    proc = start_router("--listen", "nonsense", "--cell", cell)
    out, _ = proc.communicate(timeout=UP_DEADLINE_S)
    assert proc.returncode == 1 and "cannot start the router listening on nonsense" in out


def test_zenohd_missing_from_path_is_a_clear_error(cell, tmp_path):
    env = dict(os.environ, PATH=str(tmp_path))
    proc = start_router("--zenohd", "--listen", f"tcp/127.0.0.1:{free_port()}", "--cell", cell, env=env)
    out, _ = proc.communicate(timeout=UP_DEADLINE_S)
    assert proc.returncode == 2 and "there is no zenohd on PATH" in out


FAKE_ZENOHD = '''\
#!{python}
"""Stands in for zenohd: a zenoh-python router on the --listen endpoints; records argv and pid."""
import json, os, signal, sys, threading
import zenoh
from common.config import zenoh_config
argv = sys.argv[1:]
with open(os.environ["FAKE_ZENOHD_RECORD"], "w") as f:
    json.dump({{"argv": argv, "pid": os.getpid()}}, f)
listen = [argv[i + 1] for i, a in enumerate(argv) if a == "--listen"]
stop = threading.Event()
signal.signal(signal.SIGINT, lambda *_: stop.set())
signal.signal(signal.SIGTERM, lambda *_: stop.set())
with zenoh.open(zenoh_config("router", listen=listen)):
    stop.wait()
'''


def test_zenohd_mode_runs_zenohd_and_holds_the_token(cell, tmp_path):
    bindir = tmp_path / "bin"
    bindir.mkdir()
    fake = bindir / "zenohd"
    fake.write_text(textwrap.dedent(FAKE_ZENOHD.format(python=sys.executable)))
    fake.chmod(0o755)
    record = tmp_path / "zenohd.json"
    env = dict(os.environ, PATH=f"{bindir}{os.pathsep}{os.environ.get('PATH', '')}",
               FAKE_ZENOHD_RECORD=str(record))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = start_router("--zenohd", "--listen", endpoint, "--cell", cell, env=env)
    try:
        with client(endpoint) as s:
            assert wait_tokens(s, cell) == [keys.alive(cell, "router")]
        ran = json.loads(record.read_text())
        assert ran["argv"] == ["--listen", endpoint, "--no-multicast-scouting"]
    finally:
        code, out = stop(proc)
    assert code == 0, out
    assert not process_running(ran["pid"]), "zenohd outlived the router"
