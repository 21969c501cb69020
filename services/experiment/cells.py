"""The cells a run fans its trials over: each a sim, the right arm's drivers, perception and an executor
under its own key-space prefix ``mp/<cell>``, all on one Zenoh router.

:class:`LocalCell` runs one cell's services from ``deploy/compose.yaml`` (the one description of a
deployment) with the launcher's own :class:`~services.launcher.supervisor.Supervisor`, as ``mp up`` does,
but without the compose router: every cell connects to the run's one router (:class:`Router`, or one given
with ``--connect`` whose cells are already up: :class:`RemoteCell`, which this process cannot restart).
:class:`AliveWatch` follows the liveliness tokens of a cell's services, so that a trial knows at once when
its cell died under it.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from common import keys
from services.experiment.protocol import PERIOD_MS
from services.launcher import compose
from services.launcher.supervisor import Options, Supervisor

ROOT = Path(__file__).resolve().parents[2]
COMPOSE_FILE = ROOT / "deploy" / "compose.yaml"
SIDE = "right"
EMBODIMENT = f"torso/{SIDE}"
#: The compose services of one grasp cell (the right arm only: the chapter's grasps are one-handed).
SERVICES = ("sim", "perception", *(keys.service(k, SIDE) for k in keys.SIDE_SERVICES))
#: Their liveliness names (``keys.alive(cell, name)``).
ALIVE_NAMES = SERVICES
#: Wall seconds for a cell's services to come up (five processes importing MuJoCo on shared cores).
UP_TIMEOUT_S = 300.0
#: Wall seconds for the router to come up.
ROUTER_TIMEOUT_S = 30.0
#: Wall seconds for a service (and then its process group) to stop after SIGINT.
STOP_TIMEOUT_S = 30.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def child_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a process this harness starts: ours (PYTHONPATH included, so that a worktree's
    code runs), unbuffered, EGL rendering by default."""
    return {**os.environ, "PYTHONUNBUFFERED": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
            **(extra or {})}


def alive_names(session: zenoh.Session, cell: str, timeout_s: float = 2.0) -> set[str]:
    """The services of ``cell`` whose liveliness token is on the bus."""
    return {keys.last_chunk(str(r.ok.key_expr)) for r in
            session.liveliness().get(keys.alive_all(cell), timeout=timeout_s) if r.ok is not None}


def wait_alive(session: zenoh.Session, cell: str, names, timeout_s: float,
               running=lambda: True) -> list[str]:
    """Wait until every service in ``names`` of ``cell`` is alive; the ones that are not (empty: all)."""
    deadline = time.monotonic() + timeout_s
    missing = list(names)
    while time.monotonic() < deadline and running():
        up = alive_names(session, cell)
        missing = [n for n in names if n not in up]
        if not missing:
            return []
        time.sleep(1.0)
    return missing


class Router:
    """The run's Zenoh router, ``python -m services.router`` on a loopback port (or ``listen``)."""

    def __init__(self, log: Path, listen: str | None = None):
        port = free_port()
        self.listen = listen or f"tcp/127.0.0.1:{port}"
        self.endpoint = self.listen.replace("0.0.0.0", "127.0.0.1")
        self._log = open(log, "wb")  # noqa: SIM115 -- closed in stop()
        self.proc = subprocess.Popen([sys.executable, "-m", "services.router", "--listen", self.listen,
                                      "--cell", "experiment"], cwd=ROOT, env=child_env(),
                                     stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True)

    def wait(self, session: zenoh.Session, timeout_s: float = ROUTER_TIMEOUT_S) -> bool:
        return not wait_alive(session, "experiment", ["router"], timeout_s, lambda: self.proc.poll() is None)

    def stop(self) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode


def cell_services(env: dict[str, str], file: Path = COMPOSE_FILE) -> tuple[compose.Project, list]:
    """The compose project and one grasp cell's services, cut loose from the compose router.

    The router is the run's (every cell shares it), so the dependencies on it are dropped; the
    healthchecks too: ``mp ps`` every half second for five services would take a core while the cell
    starts, and :meth:`LocalCell.wait_up` asks the bus itself.  The start order stays (started, not
    healthy: every service waits for what it needs on the bus).
    """
    project = compose.load(file, env)
    chosen = [s for s in project.select(SERVICES, []) if s.name != "router"]
    out = []
    for s in chosen:
        deps = tuple(compose.Dependency(d.service, "service_started") for d in s.depends_on
                     if d.service != "router" and d.service in SERVICES)
        out.append(dataclasses.replace(s, depends_on=deps, healthcheck=None))
    return project, out


class LocalCell:
    """One cell's services as local processes under a launcher Supervisor (its output in ``log``).

    Args:
        cell: the cell id (key-space prefix).
        endpoint: the run's router.
        log: the services' output file.
        scenario: the sim's first scenario (every trial resets to its own).
        period_ms: the control period, ms.
    """

    restartable = True

    def __init__(self, cell: str, endpoint: str, log: Path, scenario: str = "grasp_cylinder",
                 period_ms: int = PERIOD_MS):
        self.cell, self.endpoint, self.log_path, self.scenario = cell, endpoint, log, scenario
        self.period_ms = period_ms
        self.starts = 0
        self._sup: Supervisor | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._out = None

    def start(self) -> None:
        env = child_env({"MP_CELL": self.cell, "MP_CONNECT": self.endpoint, "MP_CLOCK": "lockstep",
                         "MP_SIM_WAIT_MEMBERS": "2", "MP_SCENARIO": self.scenario, "MP_SEED": "0",
                         "MP_PERIOD_MS": str(self.period_ms), "MP_CAMERA_HZ": "0"})
        project, services = cell_services(env)
        self._out = open(self.log_path, "a", buffering=1)  # noqa: SIM115 -- closed in stop()
        self._stop = threading.Event()
        # max_restarts 0: a service that dies is the cell dying; the harness restarts the cell whole
        self._sup = Supervisor(project, services, Options(env=env, router_endpoint=self.endpoint,
                                                          max_restarts=0, out=self._out, colour=False))
        self._thread = threading.Thread(target=self._sup.run, args=(self._stop,), daemon=True,
                                        name=f"cell-{self.cell}")
        self._thread.start()
        self.starts += 1

    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def wait_up(self, session: zenoh.Session, timeout_s: float = UP_TIMEOUT_S) -> list[str]:
        return wait_alive(session, self.cell, ALIVE_NAMES, timeout_s, self.running)

    def stop(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        if self._out is not None:
            self._out.close()
            self._out = None

    def restart(self, session: zenoh.Session) -> list[str]:
        self.stop()
        self.start()
        return self.wait_up(session)

    def kill_service(self, name: str) -> bool:
        """SIGKILL one of the cell's service processes (a test's way to make the cell die); True if sent."""
        snap = self._sup.snapshot() if self._sup else {}
        pid = (snap.get("services", {}).get(name) or {}).get("pid")
        if not pid:
            return False
        os.killpg(pid, signal.SIGKILL)
        return True


class RemoteCell:
    """A cell already up on the router (another machine's, say): used, never started nor restarted."""

    restartable = False

    def __init__(self, cell: str):
        self.cell = cell
        self.starts = 0

    def start(self) -> None:
        pass

    def running(self) -> bool:
        return True

    def wait_up(self, session: zenoh.Session, timeout_s: float = UP_TIMEOUT_S) -> list[str]:
        return wait_alive(session, self.cell, ALIVE_NAMES, timeout_s)

    def stop(self) -> None:
        pass

    def restart(self, session: zenoh.Session) -> list[str]:
        """Wait for whoever runs it to bring it back."""
        return self.wait_up(session)


class AliveWatch:
    """The liveliness of one cell's services: ``lost`` is set as soon as one of ``names`` goes away."""

    def __init__(self, session: zenoh.Session, cell: str, names=ALIVE_NAMES):
        self.names = set(names)
        self.lost = threading.Event()
        self.gone: list[str] = []
        self._lock = threading.Lock()
        self._sub = session.liveliness().declare_subscriber(keys.alive_all(cell), self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        name = keys.last_chunk(str(sample.key_expr))
        if sample.kind == zenoh.SampleKind.DELETE and name in self.names:
            with self._lock:
                self.gone.append(name)
            self.lost.set()

    def close(self) -> None:
        self._sub.undeclare()
