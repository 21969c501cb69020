"""``mp up`` / ``mp ps`` / ``mp down`` end to end: the real `mp` command, the real router
(``python -m services.router``) and fixture services (tests/fixtures/alive_service.py) from the
fixture compose file tests/fixtures/compose-launcher.yaml, over real Zenoh."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest

from common.cli import main as mp_main
from services.launcher.supervisor import process_running

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO / "tests" / "fixtures" / "compose-launcher.yaml"
MP = [str(Path(sys.executable).parent / "mp")] if (Path(sys.executable).parent / "mp").exists() \
    else [sys.executable, "-m", "common.cli"]
#: Deadlines (s) for things that normally take a fraction of that; they only bound a broken run.
START_DEADLINE_S = 40.0
STOP_DEADLINE_S = 30.0
CMD_DEADLINE_S = 20.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Up:
    """A running ``mp up`` and its (prefixed) output, line by line."""

    def __init__(self, services: list[str], env: dict[str, str], state_file: Path):
        self.lines: list[str] = []
        self._cv = threading.Condition()
        argv = [*MP, "up", "-f", str(FIXTURE), "--state-file", str(state_file), *services]
        self.proc = subprocess.Popen(argv, cwd=REPO, env=env, text=True, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self._cv:
                self.lines.append(line.rstrip("\n"))
                self._cv.notify_all()

    def log(self) -> str:
        with self._cv:
            return "\n".join(self.lines)

    def find(self, pattern: str) -> int:
        """Index of the first line matching ``pattern`` (regex, searched), or -1."""
        rx = re.compile(pattern)
        with self._cv:
            return next((i for i, line in enumerate(self.lines) if rx.search(line)), -1)

    def wait_for(self, pattern: str, deadline_s: float = START_DEADLINE_S) -> int:
        end = time.monotonic() + deadline_s
        while (i := self.find(pattern)) < 0:
            if time.monotonic() > end or self.proc.poll() is not None and not self._reader.is_alive():
                raise AssertionError(f"no line matching {pattern!r}; mp up log:\n{self.log()}")
            with self._cv:
                self._cv.wait(0.1)
        return i

    def wait_exit(self) -> int:
        code = self.proc.wait(STOP_DEADLINE_S)
        self._reader.join(5.0)
        return code

    def close(self) -> None:
        """Leave nothing behind even when a test failed half way."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(STOP_DEADLINE_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture
def bus(tmp_path):
    """Environment of one isolated run: its own router port, cell, scratch folder and state file."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MP_")}
    port = free_port()
    env.update(MP_TEST_PORT=str(port), MP_TEST_DIR=str(tmp_path), MP_CELL=f"lt{uuid.uuid4().hex[:8]}",
               NO_COLOR="1")
    return {"env": env, "endpoint": f"tcp/127.0.0.1:{port}", "cell": env["MP_CELL"],
            "state": tmp_path / "mp-up.json"}


def mp(bus, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*MP, *args], cwd=REPO, env=bus["env"], capture_output=True, text=True,
                          timeout=CMD_DEADLINE_S)


def ps(bus, *args: str) -> subprocess.CompletedProcess:
    return mp(bus, "ps", "--connect", bus["endpoint"], "--state-file", str(bus["state"]), *args)


def launcher(event: str) -> str:
    return rf"^launcher +\| {event}"


def test_up_waits_for_health_prefixes_logs_and_down_stops_in_reverse(bus):
    up = Up(["router", "slow", "last"], bus["env"], bus["state"])
    try:
        up.wait_for(r"^last +\| ready$")
        # Each service started only once what it depends on was healthy, and saw it alive.
        assert up.find(launcher("router healthy")) < up.find(launcher("slow started"))
        assert up.find(launcher("slow healthy")) < up.find(launcher("last started"))
        assert up.find(r"^last +\| dep router alive$") >= 0, up.log()
        assert up.find(r"^last +\| dep slow alive$") >= 0, up.log()
        # One prefix width for all: the longest name, "launcher".
        assert up.find(r"^slow     \| run 1$") >= 0 and up.find(r"^router   \| .*listening on") >= 0
        child_pid = int(up.lines[up.wait_for(r"^slow +\| child pid \d+$")].rsplit(" ", 1)[1])
        up.wait_for(launcher("last healthy"))

        state = json.loads(bus["state"].read_text())
        assert state["pid"] == up.proc.pid and state["cell"] == bus["cell"]
        pids = {n: s["pid"] for n, s in state["services"].items()}
        assert set(pids) == {"router", "slow", "last"} and all(process_running(p) for p in pids.values())

        listed = ps(bus, "--json")
        assert listed.returncode == 0, listed.stderr
        rows = {r["service"]: r for r in json.loads(listed.stdout)}
        assert set(rows) == {"router", "slow", "last"}
        assert all(r["alive"] and r["cell"] == bus["cell"] and r["pid"] == pids[n] for n, r in rows.items())
        table = ps(bus)
        assert re.search(rf"^{bus['cell']}\s+slow\s+yes\s+{pids['slow']}\s+healthy$", table.stdout, re.M), \
            table.stdout
        assert ps(bus, "--alive", "last").returncode == 0
        missing = ps(bus, "--alive", "crasher")
        assert missing.returncode == 1 and "crasher is not alive" in missing.stdout
        assert ps(bus, "--alive", "last", "--cell", "othercell").returncode == 1

        again = mp(bus, "up", "-f", str(FIXTURE), "--state-file", str(bus["state"]), "router")
        assert again.returncode == 2 and f"already running (pid {up.proc.pid}" in again.stderr

        down = mp(bus, "down", "--state-file", str(bus["state"]))
        assert down.returncode == 0, down.stderr
        assert "mp down: stopped" in down.stdout
        assert up.wait_exit() == 0, up.log()
    finally:
        up.close()
    stops = [up.find(launcher(f"stopping {n} ")) for n in ("last", "slow", "router")]
    assert 0 <= stops[0] < stops[1] < stops[2], up.log()
    assert up.find(launcher("slow left processes in its group, killing them")) > stops[1]
    assert not any(process_running(p) for p in [*pids.values(), child_pid]), up.log()
    assert not bus["state"].exists()
    gone = ps(bus, "--alive", "router")
    assert gone.returncode == 1 and "cannot open a zenoh session" in gone.stderr


def test_up_restarts_crashes_blocks_dependents_and_sigint_stops_all(bus, tmp_path):
    services = ["router", "crasher", "doomed", "after-doomed", "stubborn", "mute", "after-mute"]
    up = Up(services, bus["env"], bus["state"])
    try:
        up.wait_for(launcher("crasher healthy"))
        up.wait_for(r"^stubborn +\| ready$")
        up.wait_for(launcher("after-doomed not started"))
        up.wait_for(launcher("after-mute not started"))
        pids = {n: s["pid"] for n, s in json.loads(bus["state"].read_text())["services"].items()}
        up.proc.send_signal(signal.SIGINT)
        code = up.wait_exit()
    finally:
        up.close()
    log = up.log()
    # restart: on-failure, with a doubling backoff, until the third run stays up.
    first = up.find(launcher(re.escape("crasher exited with code 3; restarting in 0.5 s (restart 1/5)")))
    second = up.find(launcher(re.escape("crasher exited with code 3; restarting in 1.0 s (restart 2/5)")))
    assert 0 <= first < second < up.find(r"^crasher +\| run 3$"), log
    assert (tmp_path / "crasher.runs").read_text() == "3"
    # on-failure:1 -- one restart, then it gives up, and what needs it healthy never starts.
    assert up.find(launcher(re.escape("doomed exited with code 3; restarting in 0.5 s (restart 1/1)"))) >= 0
    gave_up = "doomed exited with code 3; giving up after 1 restarts (limit 1)"
    assert up.find(launcher(re.escape(gave_up))) >= 0
    assert (tmp_path / "doomed.runs").read_text() == "2"
    assert up.find(launcher(re.escape("after-doomed not started: dependency failed: doomed (failed"))) >= 0
    assert up.find(r"^after-doomed +\|") < 0
    # A running service whose healthcheck fails is unhealthy, and blocks its dependents too.
    assert up.find(launcher("mute unhealthy after 2 checks: nobody is not alive")) >= 0, log
    assert up.find(r"^after-mute +\|") < 0
    # SIGINT: reverse order; SIGTERM for the one that ignores SIGINT; exit 1 since some failed.
    stops = [up.find(launcher(f"stopping {n} ")) for n in ("mute", "stubborn", "crasher", "router")]
    assert 0 <= stops[0] < stops[1] < stops[2] < stops[3], log
    assert stops[1] < up.find(launcher("stubborn still running, sending SIGTERM")) < stops[2]
    failed = up.lines[up.wait_for(launcher("failed: "))].split("failed: ", 1)[1]
    assert set(failed.split(", ")) == {"doomed", "after-doomed", "mute", "after-mute"}, log
    assert code == 1, log
    assert not any(process_running(p) for p in pids.values() if p), log
    assert not bus["state"].exists()


def test_up_reports_bad_compose_files(tmp_path, capsys, monkeypatch):
    bad = tmp_path / "compose.yaml"
    bad.write_text("services:\n  a: {command: [x], depends_on: [b]}\n")
    assert mp_main(["up", "-f", str(bad), "--state-file", str(tmp_path / "s.json")]) == 2
    assert "services.a.depends_on.b: unknown service" in capsys.readouterr().err
    monkeypatch.delenv("MP_TEST_PORT", raising=False)
    assert mp_main(["up", "-f", str(FIXTURE), "--state-file", str(tmp_path / "s.json")]) == 2
    assert "services.router.command[4]: required variable MP_TEST_PORT is missing" in capsys.readouterr().err
    monkeypatch.setenv("MP_TEST_PORT", "17999")
    assert mp_main(["up", "-f", str(FIXTURE), "--state-file", str(tmp_path / "s.json"), "nosuch"]) == 2
    assert "no service 'nosuch'" in capsys.readouterr().err
    assert mp_main(["up", "-f", str(FIXTURE), "--max-restarts", "-1"]) == 2
    assert "--max-restarts must be 0 or more, got -1" in capsys.readouterr().err


def test_up_dry_run_shows_the_local_plan(capsys, monkeypatch):
    monkeypatch.setenv("MP_TEST_PORT", "17999")
    assert mp_main(["up", "-f", str(FIXTURE), "--dry-run", "--cell", "c9", "last"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^last: \S*python\S* tests/fixtures/alive_service.py --name last", out, re.M), out
    assert "MP_CELL=c9 MP_CONNECT=tcp/127.0.0.1:17999" in out
    assert "crasher" not in out


def test_down_with_nothing_running(tmp_path, capsys):
    state = tmp_path / "mp-up.json"
    assert mp_main(["down", "--state-file", str(state)]) == 0
    assert "nothing running" in capsys.readouterr().out
    state.write_text(json.dumps({"pid": 2**22 + 12345, "services": {}}))
    assert mp_main(["down", "--state-file", str(state)]) == 0
    assert "stale state file" in capsys.readouterr().out and not state.exists()


@pytest.mark.parametrize("args, message", [
    (["--timeout", "nan"], "--timeout must be a positive number of seconds, got nan"),
    (["--timeout", "-1"], "--timeout must be a positive number of seconds, got -1.0"),
    (["--alive", "a$b"], "--alive 'a$b' is not a name"),
    (["--alive", "arm/**"], "--alive 'arm/**' is not a name"),
    (["--cell", "a/b"], "--cell 'a/b' is not a name"),
])
def test_ps_rejects_bad_arguments(capsys, args, message):
    assert mp_main(["ps", *args]) == 2
    assert message in capsys.readouterr().err
