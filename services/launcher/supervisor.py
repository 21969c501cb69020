"""Run the services of a compose file as local processes, the way Docker Compose runs containers.

Each service gets a thread that waits for its ``depends_on`` conditions, starts
the process, runs its healthcheck until it passes, and restarts it with backoff
under ``restart: on-failure``.  Only that thread reaps its process; the main
thread signals processes and waits on events.  Output of every service is
prefixed with its name (coloured on a tty).  Stopping goes in reverse
dependency order: ``stop_signal`` (SIGINT by default), then SIGTERM, then
SIGKILL, each after a timeout, to the service's whole process group.

There is no Docker DNS here, so ``MP_CONNECT`` endpoints whose host is a
compose service name (``tcp/router:7447``) are rewritten to loopback, with the
port the router service actually listens on.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from services.launcher.compose import Dependency, Healthcheck, Project, Service

#: Log prefix of the launcher's own messages.
LAUNCHER = "launcher"
ROUTER_MODULE = "services.router"
ROUTER_DEFAULT_LISTEN = "tcp/0.0.0.0:7447"
_ENDPOINT = re.compile(r"^(?P<proto>[a-z0-9]+)/(?P<host>\[[^\]]*\]|[^:/]*):(?P<port>\d+)(?P<rest>.*)$")
_WILDCARD_HOSTS = {"0.0.0.0", "[::]", "localhost", ""}
_COLOURS = ("36", "33", "32", "35", "34", "96", "93", "92", "95", "94")
_PYTHON = re.compile(r"^python(3(\.\d+)?)?$")
#: How often waiting loops look at the stop flags (s).
_POLL_S = 0.05
#: How long to wait for a service's remaining output after it exited (s).
PUMP_JOIN_S = 1.0


# ------------------------------------------------------------------ endpoints and argv


def _first_listen(argv: tuple[str, ...]) -> str:
    for i, word in enumerate(argv):
        if word == "--listen" and i + 1 < len(argv):
            return argv[i + 1]
        if word.startswith("--listen="):
            return word.split("=", 1)[1]
    return ROUTER_DEFAULT_LISTEN


def router_service(services: list[Service]) -> Service | None:
    """The service that runs the Zenoh router (``python -m services.router``, or named ``router``)."""
    for s in services:
        if ROUTER_MODULE in s.command:
            return s
    return next((s for s in services if s.name == "router"), None)


def loopback_endpoint(listen: str) -> str:
    """The endpoint a local process connects to, for a router listening on ``listen``.

    ``tcp/0.0.0.0:7447`` -> ``tcp/127.0.0.1:7447``; a specific address is kept.

    Raises:
        ValueError: ``listen`` has no ``proto/host:port`` endpoint.
    """
    for ep in (e.strip() for e in listen.split(",")):
        m = _ENDPOINT.match(ep)
        if m:
            host = m["host"]
            host = "127.0.0.1" if host in _WILDCARD_HOSTS else host
            return f"{m['proto']}/{host}:{m['port']}"
    raise ValueError(f"router listen value {listen!r} has no 'proto/host:port' endpoint")


def router_endpoint(services: list[Service]) -> str | None:
    """Loopback endpoint of the router service among ``services`` (from its ``--listen``), or None."""
    router = router_service(services)
    return loopback_endpoint(_first_listen(router.command)) if router else None


def rewrite_connect(value: str, hosts: Mapping[str, str]) -> str:
    """Rewrite ``MP_CONNECT`` endpoints whose host is a compose service name.

    Args:
        value: comma-separated endpoints, e.g. ``tcp/router:7447``.
        hosts: service name -> local endpoint replacing an endpoint on that host
            (an empty value keeps the port and only swaps the host for loopback).
    """
    out = []
    for ep in (e.strip() for e in value.split(",") if e.strip()):
        m = _ENDPOINT.match(ep)
        if m and m["host"] in hosts:
            ep = hosts[m["host"]] or f"{m['proto']}/127.0.0.1:{m['port']}{m['rest']}"
        out.append(ep)
    return ",".join(out)


def resolve_argv(argv: tuple[str, ...], bindir: Path) -> list[str]:
    """``python`` -> this interpreter, ``mp`` -> the ``mp`` script next to it; the rest as is."""
    if not argv:
        return []
    head = argv[0]
    if _PYTHON.match(head):
        head = sys.executable
    elif head == "mp" and (bindir / "mp").exists():
        head = str(bindir / "mp")
    return [head, *argv[1:]]


def _signal_name(code: int) -> str:
    try:
        return signal.Signals(-code).name
    except ValueError:
        return f"signal {-code}"


def describe_exit(code: int) -> str:
    return f"killed by {_signal_name(code)}" if code < 0 else f"exited with code {code}"


# ------------------------------------------------------------------ options and per-service state


@dataclass
class Options:
    """How the supervisor runs a project.

    Attributes:
        env: base environment of every process (usually ``os.environ`` plus CLI overrides).
        router_endpoint: loopback endpoint of the router; None leaves ``MP_CONNECT`` alone.
        max_restarts: restart limit when a policy gives none (``on-failure`` without ``:N``).
        backoff_s: first restart delay (s); doubles up to ``backoff_max_s``.
        backoff_max_s: longest restart delay (s).
        stable_s: a run this long (s) resets the backoff.
        term_timeout_s: wait after SIGTERM before SIGKILL (s).
        state_file: JSON file describing the run (pids, states), rewritten on changes.
        out: where prefixed log lines go.
        colour: colour prefixes; None means "when ``out`` is a tty and NO_COLOR is unset".
    """
    env: Mapping[str, str] = field(default_factory=lambda: dict(os.environ))
    router_endpoint: str | None = None
    max_restarts: int = 5
    backoff_s: float = 0.5
    backoff_max_s: float = 8.0
    stable_s: float = 10.0
    term_timeout_s: float = 5.0
    state_file: Path | None = None
    out: TextIO = field(default_factory=lambda: sys.stdout)
    colour: bool | None = None


@dataclass(eq=False)
class _Unit:
    """Mutable run state of one service (guarded by the supervisor's condition variable)."""
    service: Service
    state: str = "waiting"
    proc: subprocess.Popen | None = None
    exited: threading.Event = field(default_factory=threading.Event)
    check: subprocess.Popen | None = None
    pump: threading.Thread | None = None
    started: bool = False
    healthy: bool = False
    completed_ok: bool = False
    hopeless: bool = False  # will not meet any further depends_on condition
    restarts: int = 0
    exit_code: int | None = None
    thread: threading.Thread | None = None

    def meets(self, condition: str) -> bool:
        return {"service_started": self.started, "service_healthy": self.healthy,
                "service_completed_successfully": self.completed_ok}[condition]


# ------------------------------------------------------------------ the supervisor


class Supervisor:
    """Runs ``services`` (a dependency-closed, ordered selection of ``project``) until stopped.

    Args:
        project: the parsed compose file.
        services: what to run, in topological order (``project.select(...)``).
        options: see :class:`Options`.
    """

    def __init__(self, project: Project, services: list[Service], options: Options | None = None):
        self.project = project
        self.options = options or Options()
        self._units = {s.name: _Unit(s) for s in services}
        self._cv = threading.Condition()
        self._stopping = threading.Event()
        self._forced = threading.Event()
        self._out_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._failed: list[str] = []
        self._bindir = Path(sys.executable).parent
        self._workdir = project.workdir()
        self._width = max(len(n) for n in [*self._units, LAUNCHER])
        out = self.options.out
        colour = self.options.colour
        if colour is None:
            colour = bool(getattr(out, "isatty", lambda: False)()) and "NO_COLOR" not in os.environ
        self._colours = {n: _COLOURS[i % len(_COLOURS)] for i, n in enumerate(self._units)} if colour else {}
        self._colours.update({LAUNCHER: "1"} if colour else {})
        self._hosts = {n: "" for n in project.names}
        router = router_service(list(project.services))
        if router and self.options.router_endpoint:
            self._hosts[router.name] = self.options.router_endpoint

    # -------------------------------------------------------------- output

    def emit(self, name: str, text: str) -> None:
        """Write one log line of ``name`` with its prefix."""
        prefix = f"{name:<{self._width}} |"
        colour = self._colours.get(name)
        if colour:
            prefix = f"\x1b[{colour}m{prefix}\x1b[0m"
        with self._out_lock:
            try:
                self.options.out.write(f"{prefix} {text}\n")
                self.options.out.flush()
            except (OSError, ValueError):
                pass  # a closed terminal must not take the services down with it

    def say(self, text: str) -> None:
        self.emit(LAUNCHER, text)

    def _pump(self, name: str, stream) -> None:
        for raw in iter(stream.readline, b""):
            self.emit(name, raw.decode("utf-8", "replace").rstrip("\r\n"))
        stream.close()

    # -------------------------------------------------------------- state

    def _set(self, unit: _Unit, state: str, **flags) -> None:
        with self._cv:
            unit.state = state
            for k, v in flags.items():
                setattr(unit, k, v)
            self._cv.notify_all()
        self.write_state()

    def snapshot(self) -> dict:
        """What ``mp ps`` and ``mp down`` need to know about this run."""
        with self._cv:
            services = {
                n: {"pid": u.proc.pid if u.proc and not u.exited.is_set() else None, "state": u.state,
                    "restarts": u.restarts, "exit_code": u.exit_code}
                for n, u in self._units.items()}
        return {"pid": os.getpid(), "proc_start": process_start_ticks(os.getpid()),
                "compose_file": str(self.project.path.resolve()), "workdir": str(self._workdir),
                "cell": self.options.env.get("MP_CELL"),
                "router": self.options.router_endpoint, "services": services}

    def write_state(self) -> None:
        path = self.options.state_file
        if path is None:
            return
        tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
        # Snapshot under the lock: service threads write concurrently, and a snapshot taken before
        # another thread's change but written after it would put an older state (a pid None of a
        # service that has since started) back into the file.  Lock order: _state_lock, then _cv.
        with self._state_lock:
            text = json.dumps(self.snapshot(), indent=2) + "\n"
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp.write_text(text)
                os.replace(tmp, path)  # readers never see half a file
            except OSError as e:
                self.say(f"cannot write state file {path}: {e}")

    # -------------------------------------------------------------- processes

    def environment(self, service: Service) -> dict[str, str]:
        """The environment ``service`` runs with: base, then its own, ``MP_CONNECT`` made local."""
        env = dict(self.options.env)
        env.update(service.env)
        env["PYTHONUNBUFFERED"] = "1"  # line-by-line logs, not 4 KiB blocks
        env["PATH"] = os.pathsep.join([str(self._bindir), env.get("PATH", "")])
        if self.options.router_endpoint:
            env["MP_CONNECT"] = rewrite_connect(env.get("MP_CONNECT") or self.options.router_endpoint,
                                                self._hosts)
        return env

    def _popen(self, argv: tuple[str, ...], env: dict[str, str], **kw) -> subprocess.Popen:
        # Own process group: Ctrl-C on the terminal reaches only the launcher, which then
        # stops the services in order; killpg reaches whatever a service spawned.
        return subprocess.Popen(resolve_argv(argv, self._bindir), cwd=self._workdir, env=env,
                                stdin=subprocess.DEVNULL, process_group=0, **kw)

    def _spawn(self, unit: _Unit) -> subprocess.Popen | None:
        s = unit.service
        with self._cv:
            if self._stopping.is_set():
                return None
            try:
                proc = self._popen(s.command, self.environment(s), stdout=subprocess.PIPE,
                                   stderr=subprocess.STDOUT)
            except OSError as e:
                self.say(f"{s.name} cannot start {' '.join(s.command)!r}: {e.strerror or e}")
                return None
            unit.proc, unit.exited = proc, threading.Event()
            unit.pump = threading.Thread(target=self._pump, args=(s.name, proc.stdout), daemon=True,
                                         name=f"log-{s.name}")
            unit.pump.start()
        # Logged before the state changes, so that the log shows cause before effect.
        self.say(f"{s.name} started (pid {proc.pid}): {' '.join(s.command)}")
        self._set(unit, "starting" if s.healthcheck else "running", started=True)
        return proc

    def _run_check(self, unit: _Unit, hc: Healthcheck) -> tuple[bool, str]:
        """Run the healthcheck once; (passed, its output)."""
        try:
            with self._cv:
                if self._stopping.is_set():
                    return False, "stopping"
                unit.check = self._popen(hc.test, self.environment(unit.service), stdout=subprocess.PIPE,
                                         stderr=subprocess.STDOUT)
            out, _ = unit.check.communicate(timeout=hc.timeout_s)
            return unit.check.returncode == 0, out.decode("utf-8", "replace").strip()
        except subprocess.TimeoutExpired:
            unit.check.kill()
            unit.check.communicate()
            return False, f"check timed out after {hc.timeout_s:g} s"
        except OSError as e:
            return False, f"cannot run {' '.join(hc.test)!r}: {e.strerror or e}"
        finally:
            unit.check = None

    def _watch_health(self, unit: _Unit, proc: subprocess.Popen) -> None:
        """Check until healthy, unhealthy, exited or stopping (Docker's start_period/retries rules)."""
        hc = unit.service.healthcheck
        if hc is None:
            return
        t0 = time.monotonic()
        failures, checks = 0, 0
        while not self._stopping.is_set():
            in_start = time.monotonic() - t0 < hc.start_period_s
            try:
                proc.wait(timeout=hc.start_interval_s if in_start else hc.interval_s)
                return
            except subprocess.TimeoutExpired:
                pass
            in_start = time.monotonic() - t0 < hc.start_period_s
            ok, output = self._run_check(unit, hc)
            checks += 1
            if proc.poll() is not None or self._stopping.is_set():
                return
            if ok:
                self.say(f"{unit.service.name} healthy ({time.monotonic() - t0:.1f} s, {checks} checks)")
                self._set(unit, "healthy", healthy=True)
                return
            failures += 0 if in_start else 1
            if failures >= hc.retries:
                self.say(f"{unit.service.name} unhealthy after {checks} checks: {output or 'no output'}")
                with self._cv:
                    self._failed.append(unit.service.name)
                self._set(unit, "unhealthy", hopeless=not unit.healthy)
                return

    def _wait_dependencies(self, unit: _Unit) -> bool:
        """Block until every depends_on condition holds; False when stopping or one never will."""
        deps: tuple[Dependency, ...] = unit.service.depends_on
        with self._cv:
            while not self._stopping.is_set():
                pending = [d for d in deps if not self._units[d.service].meets(d.condition)]
                if not pending:
                    return True
                dead = [d for d in pending if self._units[d.service].hopeless]
                if dead:
                    break
                self._cv.wait(0.5)
            else:
                return False
        why = ", ".join(f"{d.service} ({self._units[d.service].state}, wanted {d.condition})" for d in dead)
        self.say(f"{unit.service.name} not started: dependency failed: {why}")
        self._fail(unit, "blocked")
        return False

    def _fail(self, unit: _Unit, state: str) -> None:
        with self._cv:
            self._failed.append(unit.service.name)
        self._set(unit, state, hopeless=True)

    def _restart_delay(self, unit: _Unit, code: int, ran_s: float, delay: float) -> float | None:
        """Delay before the next start, or None when the policy or the limit says no restart."""
        s = unit.service
        if not s.restart.wants_restart(code):
            if code != 0:
                self.say(f"{s.name} {describe_exit(code)} (restart: {s.restart.policy}, not restarting)")
            return None
        limit = s.restart.max_retries if s.restart.max_retries is not None else self.options.max_restarts
        if unit.restarts >= limit:
            self.say(f"{s.name} {describe_exit(code)}; giving up after {unit.restarts} restarts "
                     f"(limit {limit})")
            return None
        delay = self.options.backoff_s if ran_s >= self.options.stable_s else delay
        self.say(f"{s.name} {describe_exit(code)}; restarting in {delay:.1f} s "
                 f"(restart {unit.restarts + 1}/{limit})")
        return delay

    def _serve(self, unit: _Unit) -> None:
        """The life of one service: dependencies, start, health, restarts."""
        if not self._wait_dependencies(unit):
            return
        delay = self.options.backoff_s
        while True:
            proc = self._spawn(unit)
            if proc is None:
                if not self._stopping.is_set():
                    self._fail(unit, "failed")
                return
            t0 = time.monotonic()
            self._watch_health(unit, proc)
            code = proc.wait()
            ran_s = time.monotonic() - t0
            unit.exit_code = code
            unit.exited.set()
            if self._stopping.is_set():
                self._set(unit, "stopped")
                return
            # A service's last words come before the launcher's note of its exit (unless a
            # child it left behind still holds the pipe open).
            unit.pump.join(PUMP_JOIN_S)
            next_delay = self._restart_delay(unit, code, ran_s, delay)
            if next_delay is None:
                if code == 0:
                    self.say(f"{unit.service.name} exited with code 0")
                    self._set(unit, "exited", completed_ok=True, hopeless=not unit.healthy)
                else:
                    self._fail(unit, "failed")
                return
            self._set(unit, "restarting")
            if self._stopping.wait(next_delay):
                self._set(unit, "stopped")
                return
            unit.restarts += 1
            delay = min(2 * next_delay, self.options.backoff_max_s)

    # -------------------------------------------------------------- stopping

    def _wait_exit(self, unit: _Unit, timeout_s: float) -> bool:
        """Wait for the current process of ``unit`` to be reaped; a second Ctrl-C cuts it short."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if unit.exited.wait(_POLL_S):
                return True
            if self._forced.is_set():
                self.say(f"{unit.service.name}: interrupted again, not waiting")
                return unit.exited.is_set()
        return unit.exited.is_set()

    def _signal(self, unit: _Unit, sig: signal.Signals) -> None:
        try:
            os.killpg(unit.proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def _stop_unit(self, unit: _Unit) -> None:
        s, proc = unit.service, unit.proc
        if proc is None or unit.exited.is_set():
            return
        first = signal.Signals[s.stop_signal]
        self.say(f"stopping {s.name} (pid {proc.pid}, {first.name})")
        self._signal(unit, first)
        for sig, wait_s in ((signal.SIGTERM, s.stop_grace_period_s),
                            (signal.SIGKILL, self.options.term_timeout_s)):
            if self._wait_exit(unit, wait_s):
                break
            self.say(f"{s.name} still running, sending {sig.name}")
            self._signal(unit, sig)
        unit.exited.wait()
        self._reap_group(unit)
        unit.pump.join(PUMP_JOIN_S)
        self.say(f"{s.name} stopped ({describe_exit(unit.exit_code)})")

    def _reap_group(self, unit: _Unit) -> None:
        """Kill what a service left running in its process group after it exited."""
        try:
            os.killpg(unit.proc.pid, 0)
        except (ProcessLookupError, PermissionError):
            return
        self.say(f"{unit.service.name} left processes in its group, killing them")
        self._signal(unit, signal.SIGKILL)

    def force(self) -> None:
        """Skip the remaining grace periods (the second Ctrl-C); safe to call from a signal handler."""
        self._forced.set()

    def shutdown(self) -> None:
        """Stop every service, dependents first, then wait for the service threads."""
        self._stopping.set()
        with self._cv:
            self._cv.notify_all()
        for unit in reversed(list(self._units.values())):
            check = unit.check
            if check is not None and check.poll() is None:
                check.kill()
            self._stop_unit(unit)
        for unit in self._units.values():
            if unit.thread is not None:
                unit.thread.join()
        self.write_state()

    # -------------------------------------------------------------- main loop

    def run(self, stop: threading.Event) -> int:
        """Start everything and supervise until ``stop`` is set or nothing is left running.

        Returns:
            0 if no service failed (gave up restarting, unhealthy, blocked), else 1.
        """
        self.say(f"project {self.project.name}: {', '.join(self._units)}"
                 + (f"; router at {self.options.router_endpoint}" if self.options.router_endpoint else ""))
        for unit in self._units.values():
            unit.thread = threading.Thread(target=self._serve, args=(unit,), name=f"svc-{unit.service.name}",
                                           daemon=True)
            unit.thread.start()
        self.write_state()
        while not stop.wait(0.1):
            if not any(u.thread.is_alive() for u in self._units.values()):
                self.say("no service left running")
                break
        self.shutdown()
        with self._cv:
            failed = list(self._failed)
        if failed:
            self.say(f"failed: {', '.join(failed)}")
        return 1 if failed else 0


def process_start_ticks(pid: int) -> int | None:
    """Start time of ``pid`` in clock ticks since boot (Linux), to tell a pid from a reused one."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat.rsplit(")", 1)[1].split()[19])


def process_running(pid: int, start_ticks: int | None = None) -> bool:
    """Whether ``pid`` runs (not a zombie) and, when given, started at ``start_ticks``."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    except OSError:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True
    fields = stat.rsplit(")", 1)[1].split()
    if fields[0] in ("Z", "X"):
        return False
    return start_ticks is None or int(fields[19]) == start_ticks
