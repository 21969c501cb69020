"""``mp up``, ``mp down`` and ``mp ps``: run a deployment locally and see what is alive.

``mp up`` runs the compose file's services in the foreground (see
:mod:`services.launcher.supervisor`) and writes a state file, by default
``runs/mp-up.json``, so that ``mp down`` from another terminal can stop it.
``mp ps`` asks the bus, not the launcher, which services hold their liveliness
token; it is also the healthcheck of every service (``mp ps --alive NAME``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import threading
import time
from pathlib import Path

from common import config, keys

DEFAULT_STATE_FILE = "runs/mp-up.json"
#: One key chunk without wildcards: what a cell id or a service's alive name may be.
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
_NAME_OR_STAR = re.compile(rf"\*|{_NAME.pattern}")
#: The repository's compose file, used when the working directory has none.
_PACKAGED_COMPOSE = Path(__file__).resolve().parents[2] / "deploy" / "compose.yaml"


def _default_compose() -> str:
    env = os.environ.get("MP_COMPOSE_FILE")
    if env:
        return env
    local = Path("deploy/compose.yaml")
    return str(local if local.exists() or not _PACKAGED_COMPOSE.exists() else _PACKAGED_COMPOSE)


def _state_file_arg(p: argparse.ArgumentParser) -> None:
    default = Path(os.environ.get("MP_STATE_FILE", DEFAULT_STATE_FILE))
    p.add_argument("--state-file", type=Path, default=default,
                   help=f"state file of the running `mp up` (env MP_STATE_FILE; {DEFAULT_STATE_FILE})")


def add_parser(subparsers) -> None:
    """Register ``up``, ``down`` and ``ps`` on the ``mp`` command."""
    up = subparsers.add_parser("up", help="run the deployment's services locally, in the foreground")
    up.add_argument("services", nargs="*", metavar="SERVICE", help="only these (and what they depend on)")
    up.add_argument("-f", "--file", default=_default_compose(), help="compose file (env MP_COMPOSE_FILE)")
    up.add_argument("--clock", choices=["realtime", "lockstep"], help="clock mode (sets MP_CLOCK)")
    up.add_argument("--profile", action="append", default=[], help="also start services of this profile")
    up.add_argument("--max-restarts", type=int, default=5,
                    help="restart limit for `restart: on-failure` without a count")
    up.add_argument("--no-color", action="store_true", help="no colours in log prefixes")
    up.add_argument("--dry-run", action="store_true", help="print what would run, start nothing")
    _state_file_arg(up)
    config.add_common_args(up)
    up.set_defaults(func=cmd_up)

    down = subparsers.add_parser("down", help="stop the `mp up` running from this folder")
    down.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for it to stop")
    _state_file_arg(down)
    config.add_common_args(down)
    down.set_defaults(func=cmd_down)

    ps = subparsers.add_parser("ps", help="list the services alive on the bus")
    ps.add_argument("--alive", metavar="NAME", help="exit 0 if service NAME is alive, 1 if not")
    ps.add_argument("--json", action="store_true", help="machine-readable output")
    ps.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for the bus's answer")
    _state_file_arg(ps)
    config.add_common_args(ps)
    # A client session only talks to the router: it opens at once and adds no peer to everyone's mesh.
    ps.set_defaults(func=cmd_ps, mode=os.environ.get("MP_MODE", "client"))


def _err(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


# ------------------------------------------------------------------ state file


def read_state(path: Path) -> dict | None:
    """The state of the ``mp up`` recorded in ``path`` if that process still runs, else None."""
    from services.launcher.supervisor import process_running

    try:
        state = json.loads(path.read_text())
        pid = int(state["pid"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return state if process_running(pid, state.get("proc_start")) else None


# ------------------------------------------------------------------ up


def _plan(project, services, env, endpoint) -> int:
    from services.launcher.supervisor import Options, Supervisor, resolve_argv

    sup = Supervisor(project, services, Options(env=env, router_endpoint=endpoint))
    print(f"project {project.name} ({project.path}), workdir {project.workdir()}")
    for s in services:
        run_env = sup.environment(s)
        mp_vars = " ".join(f"{k}={run_env[k]}" for k in sorted(run_env) if k.startswith("MP_"))
        deps = ", ".join(f"{d.service}:{d.condition}" for d in s.depends_on) or "-"
        print(f"{s.name}: {' '.join(resolve_argv(s.command, Path(sys.executable).parent))}")
        print(f"    after {deps}; restart {s.restart.policy}; {mp_vars}")
    return 0


def cmd_up(args: argparse.Namespace) -> int:
    from services.launcher import compose
    from services.launcher.supervisor import Options, Supervisor, router_endpoint

    if args.max_restarts < 0:
        _err(f"mp up: --max-restarts must be 0 or more, got {args.max_restarts}")
        return 2
    env = dict(os.environ, MP_CELL=args.cell)
    if args.clock:
        env["MP_CLOCK"] = args.clock
    try:
        project = compose.load(args.file, env)
        services = project.select(args.services, args.profile)
        endpoint = router_endpoint(services) or (args.connect.split(",")[0] if args.connect else None)
        if env.get("MP_CLOCK") == "lockstep" and "MP_SIM_WAIT_MEMBERS" not in os.environ:
            # Deterministic runs start only once every driver (the sim's lockstep members) has joined.
            drivers = [s for s in services if s.name.startswith(("arm-", "hand-"))]
            env["MP_SIM_WAIT_MEMBERS"] = str(len(drivers))
            project = compose.load(args.file, env)
            services = project.select(args.services, args.profile)
    except (compose.ComposeError, ValueError) as e:
        _err(f"mp up: {e}")
        return 2
    for w in project.warnings:
        _err(f"mp up: warning: {w}")
    if args.dry_run:
        return _plan(project, services, env, endpoint)
    running = read_state(args.state_file)
    if running:
        _err(f"mp up: already running (pid {running['pid']}, {running.get('compose_file')}); "
             f"`mp down` first, or pass another --state-file")
        return 2
    sup = Supervisor(project, services, Options(
        env=env, router_endpoint=endpoint, max_restarts=args.max_restarts, state_file=args.state_file,
        colour=False if args.no_color else None))
    stop = threading.Event()

    def on_signal(signum, frame):  # noqa: ARG001
        # Only flags here: the handler runs on the main thread, which may hold the log lock.
        if stop.is_set():
            sup.force()
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        return sup.run(stop)
    finally:
        _remove_own_state(args.state_file)


def _remove_own_state(path: Path) -> None:
    try:
        if json.loads(path.read_text()).get("pid") == os.getpid():
            path.unlink()
    except (OSError, ValueError):
        pass


# ------------------------------------------------------------------ down


def cmd_down(args: argparse.Namespace) -> int:
    state = read_state(args.state_file)
    if state is None:
        if args.state_file.exists():
            args.state_file.unlink(missing_ok=True)
            print(f"mp down: the mp up of {args.state_file} is gone; removed the stale state file")
        else:
            print(f"mp down: nothing running ({args.state_file} does not exist)")
        return 0
    from services.launcher.supervisor import process_running

    pid, start = int(state["pid"]), state.get("proc_start")
    print(f"mp down: stopping mp up (pid {pid}, {state.get('compose_file')})", flush=True)
    try:
        os.kill(pid, signal.SIGINT)
    except ProcessLookupError:
        return 0
    deadline = time.monotonic() + args.timeout
    while process_running(pid, start):
        if time.monotonic() > deadline:
            _err(f"mp down: mp up (pid {pid}) still running after {args.timeout:g} s")
            return 1
        time.sleep(0.1)
    print("mp down: stopped", flush=True)
    return 0


# ------------------------------------------------------------------ ps


def alive_names(session, cell: str, timeout_s: float, name: str = "*") -> list[tuple[str, str]]:
    """(cell, service) of every liveliness token ``keys.alive(cell, name)`` on the bus, sorted."""
    key = keys.alive_all(None if cell == "*" else cell) if name == "*" else keys.alive(cell, name)
    found = set()
    for reply in session.liveliness().get(key, timeout=timeout_s):
        if reply.ok is not None:
            parts = str(reply.ok.key_expr).split("/")
            found.add((parts[1], parts[-1]))
    return sorted(found)


def _rows(found: list[tuple[str, str]], cell: str, state: dict | None) -> list[dict]:
    rows = {(c, n): {"cell": c, "service": n, "alive": True, "pid": None, "state": None} for c, n in found}
    if state and cell in ("*", state.get("cell")):
        for n, info in (state.get("services") or {}).items():
            row = rows.setdefault((state.get("cell"), n), {"cell": state.get("cell"), "service": n,
                                                            "alive": False})
            row.update(pid=info.get("pid"), state=info.get("state"))
    return sorted(rows.values(), key=lambda r: (str(r["cell"]), r["service"]))


def _print_table(rows: list[dict]) -> None:
    table = [("CELL", "SERVICE", "ALIVE", "PID", "LAUNCHER")] + [
        (str(r["cell"]), r["service"], "yes" if r["alive"] else "no", str(r["pid"] or "-"), r["state"] or "-")
        for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(table[0]))]
    for row in table:
        print("  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)).rstrip())


def cmd_ps(args: argparse.Namespace) -> int:
    import zenoh

    if not args.timeout > 0:
        _err(f"mp ps: --timeout must be a positive number of seconds, got {args.timeout}")
        return 2
    for flag, value, allowed in (("--cell", args.cell, _NAME_OR_STAR), ("--alive", args.alive, _NAME)):
        if value is not None and not allowed.fullmatch(value):
            _err(f"mp ps: {flag} {value!r} is not a name (letters, digits, '_', '.', '-')")
            return 2
    try:
        session = zenoh.open(config.config_from_args(args))
    except (zenoh.ZError, ValueError) as e:
        _err(f"mp ps: cannot open a zenoh session ({args.mode} to {args.connect}): {e}")
        return 1
    with session:
        try:
            found = alive_names(session, args.cell, args.timeout, args.alive or "*")
        except zenoh.ZError as e:
            _err(f"mp ps: liveliness query failed: {e}")
            return 1
    if args.alive:
        ok = bool(found)
        print(f"{args.alive} is {'alive' if ok else 'not alive'} in cell {args.cell}")
        return 0 if ok else 1
    rows = _rows(found, args.cell, read_state(args.state_file))
    if args.json:
        print(json.dumps(rows))
    elif rows:
        _print_table(rows)
    else:
        print(f"no service alive in cell {args.cell} (router {args.connect})")
    return 0
