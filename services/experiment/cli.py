"""``mp experiment NAME``: run one of the chapter's experiments over real cells and report it.

::

    mp experiment grasp [--trials 10] [--cells 1] [--seed 0] [-o DIR]     # Sec. 3.4.1: 400 trials
    mp experiment grasp --trials 1 --objects cylinder,stapler            # a few
    mp experiment grasp --seed 0 --trial grasp/robust+error/stapler/03   # one trial again, alone
    mp experiment grasp -o DIR --resume                                  # go on with a stopped run
    mp experiment empty_box -o DIR --resume --budget-min 120             # only trials that end in 2 h
    mp experiment ablation --trials 10                                   # each correction on its own
    mp experiment grasp_error_at_object                                  # the error turned about the object
    mp experiment report -o DIR                                          # report.md and plots again

By default the harness starts a Zenoh router and K cells (``exp0`` .. ``exp<K-1>``) of services from
``deploy/compose.yaml`` on this machine, and stops them at the end.  ``--router EP`` uses a router whose
cells are already up instead (``--cell-names``, or ``exp0`` ..), e.g. cells on other machines started with
``mp experiment cells --router EP --cells 2 --first 2`` there: the same run, spread over several machines.
Exit code 0 when every trial was run (whatever its outcome) or left by ``--budget-min``, 1 when some could
not be, 2 on bad usage.
"""

from __future__ import annotations

import argparse
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from common.clock import wait_clock
from common.config import zenoh_config
from services.experiment import protocol, results
from services.experiment.cells import LocalCell, RemoteCell, Router
from services.experiment.empty_box import MAX_ATTEMPTS as EMPTY_BOX_LOOKS
from services.experiment.harness import MAX_ATTEMPTS, Harness, Progress
from services.experiment.trial import TrialRunner, stop_live_recorders

EXPERIMENTS = tuple(protocol.EXPERIMENTS)
CELL_PREFIX = "exp"
#: Wall seconds to wait for a cell's first clock tick once it is up.
CLOCK_WAIT_S = 60.0
#: The control periods a run may ask for, ms (whole 1 ms physics steps): under 2 ms the cells do not keep
#: up on two cores; over 10 ms the grasp's contact stop and the drivers' watchdogs were never measured.
PERIOD_MIN_MS, PERIOD_MAX_MS = 2, 10


def say(text: str) -> None:
    print(f"experiment: {text}", file=sys.stderr, flush=True)


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("experiment", help="run an experiment of the chapter (Sec. 3.4) on real cells",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("name", choices=(*EXPERIMENTS, "report", "cells"),
                   help="the experiment; report: rewrite DIR's report; cells: only run cells on --router")
    p.add_argument("--trials", type=int, default=protocol.TRIALS_PER_CELL,
                   help="trials per object and condition (default %(default)s, the chapter's)")
    p.add_argument("--cells", type=int, default=1, help="cells to fan the trials out over (default 1)")
    p.add_argument("--seed", type=int, default=0, help="the run's seed: every trial's seeds derive from it")
    p.add_argument("-o", "--output", type=Path, default=None,
                   help="results directory (default runs/experiment-NAME-<UTC time>)")
    p.add_argument("--objects", default="", help=f"comma-separated subset of {','.join(protocol.OBJECTS)}")
    p.add_argument("--conditions", default="", help="comma-separated subset of the experiment's conditions")
    p.add_argument("--trial", action="append", default=[], metavar="ID",
                   help="run only this trial (its id in results.json, e.g. grasp/robust/stapler/03); "
                        "repeatable")
    p.add_argument("--router", default="",
                   help="a Zenoh router whose cells are already up (default: start one and the cells here)")
    p.add_argument("--cell-names", default="", help="with --router: the cells' ids (default exp0..exp<K-1>)")
    p.add_argument("--first", type=int, default=0, help="cells: the index of the first cell (exp<first>)")
    p.add_argument("--resume", action="store_true",
                   help="go on with the run in -o DIR: keep its recorded trials, run the rest (those not yet "
                        "recorded, and those recorded as error); the same experiment and --seed")
    p.add_argument("--max-attempts", type=int, default=MAX_ATTEMPTS,
                   help="starts of a trial whose cell keeps dying before it is recorded as error")
    p.add_argument("--budget-min", type=float, default=None, metavar="MIN",
                   help="wall minutes from when the cells are up: start only the trials expected to end "
                        "within them (the median wall time of their condition's trials so far), leave the "
                        "rest for --resume (a blind empty_box trial takes 50-220 min, and a trial cut short "
                        "is not recorded)")
    p.add_argument("--period-ms", type=int, default=protocol.PERIOD_MS,
                   help=f"the cells' control period, ms, {PERIOD_MIN_MS} to {PERIOD_MAX_MS} (default "
                        f"{protocol.PERIOD_MS}): fewer ticks a sim second, so less wall time a trial")
    p.add_argument("--looks", type=int, default=None,
                   help="empty_box: looks before a run ends unemptied (default per strategy: "
                        + ", ".join(f"{k} {v}" for k, v in EMPTY_BOX_LOOKS.items()) + ")")
    p.set_defaults(func=main)


def _split(text: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in text.split(",") if v.strip())


def select_trials(args: argparse.Namespace) -> list[protocol.Trial]:
    """The trials the flags ask for (ValueError naming a bad flag value)."""
    if args.trial:
        out = [protocol.trial_by_id(t, args.seed) for t in args.trial]
        wrong = [t.id for t in out if t.experiment != args.name]
        if wrong:
            raise ValueError(f"--trial {', '.join(wrong)}: not of experiment {args.name}")
        return out
    return protocol.trials(args.name, args.trials, args.seed, _split(args.objects) or None,
                           _split(args.conditions) or None)


def source_commit() -> str:
    """The git commit of the code that runs (``+dirty``: with uncommitted changes); "" outside a checkout."""
    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                              timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return ""
    if head.returncode != 0:
        return ""
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def command_line(argv: list[str] | None) -> str:
    return "mp " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))


def _interrupt(signum, frame):  # noqa: ARG001
    raise KeyboardInterrupt(signal.Signals(signum).name)


def main(args: argparse.Namespace) -> int:
    # SIGINT and SIGTERM both stop the run cleanly (cells stopped, results saved), also when it was started
    # in the background, where the shell leaves SIGINT ignored (a `nohup ... &` run kept going, Dec. 2026)
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)
    if args.cells < 1 or args.max_attempts < 1 or (args.looks is not None and args.looks < 1):
        say(f"--cells {args.cells}, --max-attempts {args.max_attempts} and --looks {args.looks} must be at "
            "least 1")
        return 2
    if args.budget_min is not None and not args.budget_min > 0:  # (NaN too)
        say(f"--budget-min {args.budget_min}: not a positive number of minutes")
        return 2
    if not PERIOD_MIN_MS <= args.period_ms <= PERIOD_MAX_MS:
        say(f"--period-ms {args.period_ms}: not in [{PERIOD_MIN_MS}, {PERIOD_MAX_MS}] ms")
        return 2
    if args.name == "report":
        if args.output is None:
            say("report: give the results directory with -o DIR")
            return 2
        try:
            print(results.write_report(args.output))
        except ValueError as e:
            say(str(e))
            return 1
        return 0
    if args.name == "cells":
        return serve_cells(args)
    try:
        trials = select_trials(args)
    except ValueError as e:
        say(str(e))
        return 2
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    out = args.output or Path("runs") / f"experiment-{args.name}-{stamp}"
    header = {"experiment": args.name, "command": command_line(getattr(args, "argv", None)),
              "run_seed": args.seed, "trials_per_cell": args.trials, "planned": len(trials),
              "host": socket.gethostname(), "started": results.now_iso(), "commit": source_commit(),
              "period_ms": args.period_ms}
    kept: list[dict] = []
    if args.resume:
        try:
            header, kept, trials = resume(args, out, header, trials)
        except ValueError as e:
            say(str(e))
            return 2
        say(f"resuming {out}: {len(kept)} trials kept, {len(trials)} to run")
    header["cells"] = n_cells = min(args.cells, len(trials))  # the cells this part runs on
    (out / "traces").mkdir(parents=True, exist_ok=True)
    (out / "logs").mkdir(exist_ok=True)
    code = run(args, trials, out, n_cells, header, kept) if trials else 0
    if (out / results.RESULTS_FILE).exists():
        say(f"report: {results.write_report(out)}")
    return code


def resume(args: argparse.Namespace, out: Path, header: dict, trials: list[protocol.Trial]
           ) -> tuple[dict, list[dict], list[protocol.Trial]]:
    """(header, records kept, trials left) of a run in ``out`` gone on with; ValueError naming a mismatch.

    A trial recorded as ``error`` (its cell kept dying) runs again; every other record is kept.  The header
    keeps the first part's start and lists each part's command and commit under ``parts`` (but those that
    recorded no trial); ``wall_s`` adds up over the parts.
    """
    if args.output is None:
        raise ValueError("--resume: give the run's directory with -o DIR")
    prior = results.load(out / results.RESULTS_FILE)
    prior.setdefault("period_ms", protocol.PERIOD_MS)  # runs before the flag ran at the default
    checks = [("experiment", args.name), ("run_seed", args.seed)]
    if not args.router:  # cells on a router run at their own period: checked once they are up
        checks.append(("period_ms", args.period_ms))
    for key, mine in checks:
        if prior.get(key) != mine:
            raise ValueError(f"--resume: {out} is a run of {key} {prior.get(key)!r}, not {mine!r}")
    kept = [r for r in prior["trials"] if r["outcome"] != "error"]
    done = {r["id"] for r in kept}
    left = [t for t in trials if t.id not in done]
    parts = prior.get("parts") or [{k: prior.get(k) for k in ("command", "commit", "started")}]
    # the part before ran what is kept less what the ones before it ran (a run saved before the harness
    # counted a part's trials as it went had the trials it was given there)
    earlier = sum(int(p.get("trials") or 0) for p in parts[:-1])
    parts = [*parts[:-1], {**parts[-1], "trials": max(len(kept) - earlier, 0)}]
    # a part stopped before its first trial ended (or that ran only errors) made none of the records
    parts = [p for p in parts if p.get("trials") != 0] or parts[:1]
    parts.append({k: header[k] for k in ("command", "commit", "started")} | {"trials": 0})
    header = {**header, "started": prior.get("started", header["started"]), "parts": parts,
              "period_ms": prior["period_ms"],
              "planned": len(kept) + len(left), "wall_s_before": float(prior.get("wall_s") or 0.0),
              "restarts_before": int(prior.get("restarts") or 0)}
    return header, kept, left


def run(args: argparse.Namespace, trials: list[protocol.Trial], out: Path, n_cells: int, header: dict,
        kept: list[dict] | None = None) -> int:
    router = None if args.router else Router(out / "logs" / "router.log")
    endpoint = args.router or router.endpoint
    cells = []
    try:
        with zenoh.open(zenoh_config("peer", connect=[endpoint])) as session:
            if router is not None and not router.wait(session):
                say(f"the router did not come up (see {out / 'logs' / 'router.log'})")
                return 1
            cells = make_cells(args, n_cells, endpoint, out)
            for c in cells:
                c.start()
            t0 = time.monotonic()
            for c in cells:
                missing = c.wait_up(session)
                if missing:
                    say(f"cell {c.cell}: {', '.join(missing)} not up (see {out / 'logs'})")
                    return 1
            problem = record_period(session, cells, header, args)
            if problem:
                say(problem)
                return 2
            say(f"{len(cells)} cell(s) up in {time.monotonic() - t0:.0f} s on {endpoint}; "
                f"{len(trials)} trials; results in {out}")
            harness = Harness(trials, cells, lambda c: TrialRunner(session, endpoint, c.cell, out / "traces",
                                                                    out / "logs", looks=args.looks),
                              session, out, header, args.seed, Progress(len(trials)),
                              max_attempts=args.max_attempts, say=say, records=kept,
                              budget_s=None if args.budget_min is None else args.budget_min * 60.0)
            records = harness.run()
            left = f", {len(harness.left)} left for --resume by the budget" if harness.left else ""
            say(f"{len(records)} trials, {sum(r['success'] for r in records)} successes, "
                f"{harness.restarts} cell restart(s){left}")
            return 1 if any(r["outcome"] == "error" for r in records) else 0
    except KeyboardInterrupt:
        say("interrupted: stopping the cells")
        return 1
    finally:
        _stop_all(cells, router)


def record_period(session: zenoh.Session, cells: list, header: dict, args: argparse.Namespace) -> str:
    """Put the period the cells' clocks run at (ms, from their ``ClockTick``) in the run's header: with
    ``--router`` the cells are another process's, started with their own ``--period-ms``.  A message
    saying why the run cannot go on (cells at different periods, or not the resumed run's), else ""."""
    periods = {}
    for c in cells:
        try:
            periods[c.cell] = wait_clock(session, c.cell, CLOCK_WAIT_S).period_ns / 1e6
        except TimeoutError as e:
            return f"cell {c.cell}: {e}"
    if len(set(periods.values())) > 1:
        return "the cells run at different control periods: " + ", ".join(
            f"{name} {ms:g} ms" for name, ms in periods.items())
    ms = next(iter(periods.values()))
    ms = int(ms) if ms == int(ms) else ms
    if "parts" in header and header.get("period_ms") != ms:  # resumed: the part before ran at its period
        return f"--resume: the run's period is {header.get('period_ms')} ms, the cells run at {ms} ms"
    if ms != args.period_ms:
        say(f"the cells run at {ms} ms (their own --period-ms; this run's {args.period_ms} ms is not theirs)")
    header["period_ms"] = ms
    return ""


def _stop_all(cells: list, router: Router | None) -> None:
    """Stop the trials' recorders (a run interrupted mid-trial: their traces are finished whole), the cells,
    then the router (the cells' services leave it their liveliness tokens first)."""
    stop_live_recorders()
    for c in cells:
        c.stop()
    if router is not None:
        router.stop()


def make_cells(args: argparse.Namespace, n: int, endpoint: str, out: Path) -> list:
    if args.router:
        default = tuple(f"{CELL_PREFIX}{i}" for i in range(args.first, args.first + n))
        names = _split(args.cell_names) or default
        return [RemoteCell(name) for name in names[:n]]
    return local_cells(args, range(args.first, args.first + n), endpoint, out)


def local_cells(args: argparse.Namespace, indices, endpoint: str, out: Path) -> list[LocalCell]:
    return [LocalCell(f"{CELL_PREFIX}{i}", endpoint, out / "logs" / f"cell-{CELL_PREFIX}{i}.log",
                      period_ms=args.period_ms) for i in indices]


def serve_cells(args: argparse.Namespace) -> int:
    """Run cells on ``--router`` (or a router of our own, printed) until Ctrl-C."""
    out = args.output or Path("runs") / "experiment-cells"
    (out / "logs").mkdir(parents=True, exist_ok=True)
    router = None if args.router else Router(out / "logs" / "router.log", listen="tcp/0.0.0.0:7447")
    endpoint = args.router or router.endpoint
    cells = local_cells(args, range(args.first, args.first + args.cells), endpoint, out)
    stop = threading.Event()
    try:
        with zenoh.open(zenoh_config("peer", connect=[endpoint])):
            for c in cells:
                c.start()
            say(f"cells {', '.join(c.cell for c in cells)} on {endpoint}; Ctrl-C stops them")
            while not stop.wait(1.0):
                for c in cells:
                    if not c.running():
                        say(f"cell {c.cell} stopped; starting it again")
                        c.stop()
                        c.start()
    except KeyboardInterrupt:
        return 0
    finally:
        _stop_all(cells, router)
    return 0
