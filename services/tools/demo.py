"""``make demo``: the whole torso cell empties a box of its five objects, live in the terminal.

The cell runs from ``deploy/compose.yaml`` through ``mp up`` (router, sim of scenario ``empty_box``,
perception, both arm and hand drivers, both executors, the broker, the recorder), exactly as a user
would start it; its services' output goes to a log file.  The demo computes the plan's inputs from
the box a person knows (``services.tools.box_inputs``), submits ``plans/empty_box.yaml`` (the vision
strategy, Sec. 3.4.3) on ``torso/right`` to the broker over the bus, and follows the broker's plan
events: one progress line (rewritten in place on a terminal) with the node running, its last event,
the objects left in the box, the grasp attempts, and the sim and wall time of the plan.  Then it
prints a summary and the path of the MCAP trace, and stops every process it started (SIGINT to
``mp up``, which stops its children).  Exit code 0 only when the box is empty.

The objects left are the harness's judgement from the sim's ground truth
(``services.experiment.box_truth``), for the display and the summary only: the plan never sees it.
``--job guarded-move`` runs the earlier demo instead: the right hand down onto the empty table.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from common import codec, keys, tasks
from common.clock import ClockWatch
from common.config import add_common_args, config_from_args
from common.messages import (
    ArmState,
    PlanCancelReply,
    PlanEventMsg,
    PlanQuery,
    PlanSubmit,
    PlanSubmitReply,
)
from common.service import Bus
from services.experiment.box_truth import BoxWatch
from services.tools.box_inputs import SCENARIO, box_inputs

ROOT = Path(__file__).resolve().parents[2]
MP = [sys.executable, "-m", "common.cli"]
PLAN = ROOT / "plans" / "empty_box.yaml"
#: The blind strategies' bound on approach vectors (the chapter averaged 30.5 and 32.8 for five objects).
BLIND_ATTEMPTS = 80
SUPERVISOR_EMPTY = "supervisor: the box is empty"
EMBODIMENT = "torso/right"
SIDE = "right"
OBJECTS = 5
#: Head camera frames in the trace, Hz of sim time: enough for a timeline, few enough for the file
#: (a frame is about 3 MB of JSON).
CAMERA_HZ = 0.2
#: Wall seconds for the whole cell to come up (eleven processes importing MuJoCo on two shared cores).
UP_TIMEOUT_S = 300.0
#: Wall seconds for ``mp up`` to stop its services (the recorder's grace is 20 s).
DOWN_TIMEOUT_S = 90.0
#: Wall seconds to wait for the arm when the broker says it is busy.
BUSY_WAIT_S = 30.0
#: Wall seconds between two progress lines on a terminal.
REDRAW_S = 0.5
_NS = 1_000_000_000
#: Node events that are no failure.
OK_EVENTS = ("success", "found", "none_left")


# ------------------------------------------------------------------ the cell


def _mp(env: dict[str, str], *args: str, check: bool = True, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([*MP, *args], cwd=ROOT, env=env, text=True, check=check, **kw)


def say(text: str) -> None:
    print(f"demo: {text}", flush=True)


def runs_dir() -> Path:
    d = Path(os.environ.get("MP_RUNS_DIR", "runs"))
    return d if d.is_absolute() else ROOT / d


def compose_services(file: str, env: dict[str, str]) -> list[str]:
    """The names of the services ``mp up -f file`` starts."""
    from services.launcher import compose

    return [s.name for s in compose.load(file, env).select([], [])]


def alive_names(session: zenoh.Session, cell: str, timeout_s: float = 2.0) -> set[str]:
    """The services whose liveliness token is on the bus."""
    return {keys.last_chunk(r.ok.key_expr) for r in
            session.liveliness().get(keys.alive_all(cell), timeout=timeout_s) if r.ok is not None}


class Cell:
    """``mp up`` of the compose file in its own process group (a terminal's Ctrl-C reaches only the
    demo, which then stops the cell once, cleanly), its output in ``log``."""

    def __init__(self, file: str, clock: str, env: dict[str, str], log: Path):
        self.log = log
        self._out = open(log, "wb")  # noqa: SIM115 -- closed in stop()
        self.proc = subprocess.Popen([*MP, "up", "-f", file, "--clock", clock, "--no-color"], cwd=ROOT,
                                     env=env, stdout=self._out, stderr=subprocess.STDOUT,
                                     start_new_session=True)

    def running(self) -> bool:
        return self.proc.poll() is None

    def tail(self, lines: int = 30) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    def stop(self) -> int | None:
        """SIGINT to ``mp up`` (a second one if it does not end, then SIGKILL); its exit code."""
        for sig, wait in ((signal.SIGINT, DOWN_TIMEOUT_S), (signal.SIGINT, 30.0), (signal.SIGKILL, 10.0)):
            if not self.running():
                break
            self.proc.send_signal(sig)
            try:
                self.proc.wait(wait)
            except subprocess.TimeoutExpired:
                say(f"mp up did not stop within {wait:.0f} s of {signal.Signals(sig).name}")
        self._out.close()
        return self.proc.poll()

    def stopped_services(self) -> tuple[list[str], dict[str, str]]:
        """(the services ``mp up`` started, how each of them stopped), from its log."""
        text = self.log.read_text(errors="replace")
        started = re.findall(r"(\S+) started \(pid \d+\)", text)
        stopped = dict(re.findall(r"(\S+) stopped \((.+?)\)\s*$", text, flags=re.M))
        return started, stopped


def wait_up(cell: Cell, session: zenoh.Session, cell_id: str, names: list[str],
            timeout_s: float) -> list[str]:
    """Wait until every service in ``names`` is alive; the ones that are not (empty: all up)."""
    deadline = time.monotonic() + timeout_s
    missing = list(names)
    shown = -1
    while time.monotonic() < deadline and cell.running():
        up = alive_names(session, cell_id)
        missing = [n for n in names if n not in up]
        if len(missing) != shown:
            shown = len(missing)
            say(f"{len(names) - len(missing)} of {len(names)} services up"
                + (f" (waiting for {', '.join(missing)})" if missing else ""))
        if not missing:
            return []
        time.sleep(1.0)
    return missing


def wait_router(cell: Cell, env: dict[str, str], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and cell.running():
        if _mp(env, "ps", "--alive", "router", check=False, capture_output=True).returncode == 0:
            return True
        time.sleep(1.0)
    return False


# ------------------------------------------------------------------ the plan's progress


@dataclass
class Progress:
    """What the plan events of one plan and the sim's clock have said so far."""

    plan_id: str = ""
    node: str = "-"
    last: str = "-"
    attempts: int = 0
    grasped: int = 0
    outcome: str = ""
    message: str = ""
    failures: list[str] = field(default_factory=list)
    events: int = 0
    #: the centroid (m, base frame) of the object the last look chose
    target: tuple[float, ...] | None = None
    #: names the object nearest a point (the harness's, from the truth), for the failures' lines
    name_of: Callable[[tuple[float, ...]], str] | None = field(default=None, repr=False)

    def on_event(self, e: PlanEventMsg) -> bool:
        """Take one event of the plan in; True if it is the plan's end."""
        self.events += 1
        node = e.path.split("/")[-1] if e.path else ""
        if e.kind == "entered":
            self.node = e.path.removeprefix("empty_box/")
            self.attempts += e.name == "grasp"
        elif e.kind == "event":
            self.last = f"{node}: {e.name}" + (f" ({_short(e.detail)})" if e.detail else "")
            if node == "grasp" and e.name == "success":
                self.grasped += 1
            if node == "look" and e.name == "found":
                m = re.search(r" at \[([^\]]+)\]", e.detail)
                self.target = tuple(float(v) for v in m.group(1).split(",")) if m else None
            if self._failed(node, e):
                aimed = self.target and self.name_of and "/take_out/" in e.path
                aim = f" [aimed at {self.name_of(self.target)}]" if aimed else ""
                self.failures.append(f"{e.path}: {e.name}" + (f" ({e.detail})" if e.detail else "") + aim)
        elif e.kind == "outcome" and not e.path:
            self.outcome, self.message = e.name, e.detail
            return True
        return False


    @staticmethod
    def _failed(node: str, e: PlanEventMsg) -> bool:
        """A node's event that is a failure of its own (not a sub-task's outcome repeated on its node)."""
        expected = e.name in OK_EVENTS or (node, e.name) == ("back_off", "no_contact")
        return not expected and not e.detail.startswith("sub-task")


def _short(text: str, n: int = 60) -> str:
    text = " ".join(text.split())
    return text if len(text) <= n else text[: n - 3] + "..."


class Follower:
    """The demo's view of the bus: the broker's plan events, the sim's clock, the box's truth."""

    def __init__(self, session: zenoh.Session, cell: str, seed: int):
        self.progress = Progress()
        self.ended = threading.Event()
        self.changed = threading.Event()
        self._lock = threading.Lock()
        self._early: list[PlanEventMsg] = []  # events that came before the submit's answer named the plan
        self.clock = ClockWatch(session, cell)
        self.bus = Bus(session)
        self.box = BoxWatch(session, cell, seed)
        self.progress.name_of = self.box.nearest
        self._subs = [
            self.bus.subscribe(keys.broker_event(cell), PlanEventMsg, self._on_event),
        ]

    def _on_event(self, e: PlanEventMsg, _key: str) -> None:
        with self._lock:
            if not self.progress.plan_id:
                self._early.append(e)
                return
            self._take(e)

    def _take(self, e: PlanEventMsg) -> None:
        if e.plan_id != self.progress.plan_id:
            return
        if self.progress.on_event(e):
            self.ended.set()
        self.changed.set()

    def follow(self, plan_id: str) -> None:
        with self._lock:
            self.progress.plan_id = plan_id
            for e in self._early:
                self._take(e)
            self._early.clear()

    def sim_ns(self) -> int | None:
        return self.clock.stamp_ns()

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.clock.close()
        self.box.close()


def hand_quat(bus: Bus, cell: str, timeout_s: float = 60.0) -> tuple[float, ...]:
    """The right hand's orientation (w, x, y, z) from one of its arm driver's states."""
    got: list[ArmState] = []
    ready = threading.Event()

    def cb(m: ArmState, _k: str) -> None:
        got.append(m)
        ready.set()

    sub = bus.subscribe(keys.arm_state(cell, SIDE), ArmState, cb)
    try:
        if not ready.wait(timeout_s):
            raise TimeoutError(f"no state of arm {SIDE} within {timeout_s:.0f} s")
    finally:
        sub.undeclare()
    return tuple(got[0].ee_pose[3:])


def status_line(f: Follower, t_plan: float, sim0: int | None) -> str:
    p = f.progress
    sim = f.sim_ns()
    sim_s = (sim - sim0) / _NS if sim is not None and sim0 is not None else float("nan")
    left = f.box.objects_left()
    objects = "?" if left is None else f"{len(left[1])}/{OBJECTS}"
    return (f"[{time.monotonic() - t_plan:6.0f} s wall {sim_s:7.1f} s sim] objects left {objects}  "
            f"grasp attempts {p.attempts}  node {p.node}  last {p.last}")


def follow_plan(f: Follower, timeout_s: float, cell: Cell, tty: bool,
                supervise: bool = False) -> tuple[float, int | None, str]:
    """Show the plan's progress until its outcome; (wall s, sim ns of the plan, why it stopped early).

    ``supervise``: stop the plan once the box is empty (the chapter's supervisor of the random strategy,
    which never ends by itself), judged from the truth, never told to the plan.
    """
    t0 = time.monotonic()
    sim0 = f.sim_ns()
    seen = 0
    why = ""
    while not f.ended.is_set():
        if time.monotonic() - t0 > timeout_s:
            why = f"no outcome within {timeout_s:.0f} s of wall time"
            break
        left = f.box.objects_left() if supervise else None
        if left is not None and not left[1]:
            why = SUPERVISOR_EMPTY
            break
        if not cell.running():
            why = "mp up ended under the plan"
            break
        f.changed.wait(REDRAW_S)
        f.changed.clear()
        if tty:
            sys.stdout.write("\r\x1b[K" + status_line(f, t0, sim0)[: os.get_terminal_size().columns - 1])
            sys.stdout.flush()
        elif f.progress.events != seen:  # plain lines: one per plan event
            seen = f.progress.events
            print(status_line(f, t0, sim0), flush=True)
    if tty:
        print()
    sim = f.sim_ns()
    return time.monotonic() - t0, (sim - sim0) if sim is not None and sim0 is not None else None, why


def submit(bus: Bus, cell: str, inputs: dict, busy_wait_s: float = BUSY_WAIT_S) -> PlanSubmitReply:
    """Submit the plan; while the arm is busy (a plan of a killed run, resumed from the broker's store
    and being marked interrupted), try again for ``busy_wait_s``."""
    doc = tasks.parse_yaml(PLAN.read_text())
    req = PlanSubmit(task_json=json.dumps(doc), embodiment=EMBODIMENT, inputs_json=json.dumps(inputs))
    deadline = time.monotonic() + busy_wait_s
    while True:
        answer = bus.query(keys.broker_submit(cell), req, PlanSubmitReply, timeout_s=60.0)
        busy = answer.errors and all("is busy" in e for e in answer.errors)
        if answer.accepted or not busy or time.monotonic() > deadline:
            return answer
        time.sleep(2.0)


def final_left(f: Follower, after_ns: int | None, wait_s: float = 10.0) -> list[str] | None:
    """The objects in the box by a truth sample newer than ``after_ns`` (sim ns), if one comes."""
    deadline = time.monotonic() + wait_s
    while True:
        left = f.box.objects_left()
        if left is not None and (after_ns is None or left[0] > after_ns):
            return left[1]
        if time.monotonic() > deadline:
            return None if left is None else left[1]
        time.sleep(0.2)


def empty_box_job(session: zenoh.Session, args: argparse.Namespace, cell: Cell) -> tuple[int, list[str]]:
    """Submit the plan and follow it; (exit code, the summary's lines)."""
    bus = Bus(session)
    f = Follower(session, args.cell, args.seed)
    try:
        try:
            inputs = {**box_inputs(args.seed, hand_quat(bus, args.cell)), "strategy": args.strategy}
            if args.strategy != "vision":  # no none_left from random: the plan's bound on attempts ends it
                inputs["max_attempts"] = BLIND_ATTEMPTS
            if args.max_attempts is not None:
                inputs["max_attempts"] = args.max_attempts
            say(f"submitting {PLAN.relative_to(ROOT)} on {EMBODIMENT} (seed {args.seed}, {args.strategy} "
                "strategy)")
            answer = submit(bus, args.cell, inputs)
        except (TimeoutError, RuntimeError, codec.CodecError) as e:
            print(f"demo: cannot submit the plan: {e}", file=sys.stderr, flush=True)
            return 1, []
        if not answer.accepted:
            print("demo: the broker refused the plan:\n" + "\n".join(f"  {e}" for e in answer.errors),
                  file=sys.stderr, flush=True)
            return 1, []
        f.follow(answer.plan_id)
        say(f"plan {answer.plan_id} accepted")
        wall_s, sim_ns, why = follow_plan(f, args.timeout, cell, sys.stdout.isatty(),
                                          supervise=args.strategy != "vision")
        if why:
            say(f"stopping the plan: {why}")
            _cancel(bus, args.cell, answer.plan_id)
        left = final_left(f, f.sim_ns())
        return summary_lines(f.progress, left, wall_s, sim_ns, why)
    finally:
        f.close()


def _cancel(bus: Bus, cell: str, plan_id: str) -> None:
    try:
        ans = bus.query(keys.broker_cancel(cell), PlanQuery(plan_id=plan_id), PlanCancelReply, timeout_s=10.0)
        say("plan cancelled" if ans.ok else f"cancel: {ans.reason}")
    except (TimeoutError, RuntimeError, codec.CodecError) as e:
        say(f"cancel: {e}")


def summary_lines(p: Progress, left: list[str] | None, wall_s: float, sim_ns: int | None,
             why: str) -> tuple[int, list[str]]:
    removed = "?" if left is None else str(OBJECTS - len(left))
    empty = left == []
    lines = [
        f"  plan outcome:    {p.outcome or 'none'}" + (f" ({p.message})" if p.message else "")
        + (f" [{why}]" if why else ""),
        f"  objects removed: {removed} of {OBJECTS}"
        + ("" if left is None else f" (still in the box: {', '.join(left) or 'none'})"),
        f"  grasp attempts:  {p.attempts} ({p.grasped} grasped)",
        f"  sim time:        {'?' if sim_ns is None else f'{sim_ns / _NS:.1f}'} s",
        f"  wall time:       {wall_s:.1f} s",
        f"  success:         {'yes' if empty else 'no'}",
    ]
    if p.failures:
        lines.append("  failed attempts:")
        lines += [f"    {x}" + (f" (x{n})" if n > 1 else "") for x, n in _runs(p.failures)]
    return (0 if empty else 1), lines


_SUMMARY = {"removed": r"objects removed: +(\d+) of \d+", "attempts": r"grasp attempts: +(\d+) \(\d+ grasped",
            "grasped": r"grasp attempts: +\d+ \((\d+) grasped", "sim_s": r"sim time: +([\d.]+) s",
            "wall_s": r"wall time: +([\d.]+) s", "success": r"success: +(yes|no)",
            "outcome": r"plan outcome: +(\S+)"}


def read_summary(text: str) -> dict | None:
    """The figures of an empty-box summary in the demo's output (None if a figure is missing):
    ``removed``, ``attempts``, ``grasped`` (int), ``sim_s``, ``wall_s`` (float), ``success`` (bool),
    ``outcome`` (str)."""
    found = {k: re.search(p, text) for k, p in _SUMMARY.items()}
    if any(m is None for m in found.values()):
        return None
    v = {k: m.group(1) for k, m in found.items()}
    return {**{k: int(v[k]) for k in ("removed", "attempts", "grasped")},
            **{k: float(v[k]) for k in ("sim_s", "wall_s")}, "success": v["success"] == "yes",
            "outcome": v["outcome"]}


def _runs(items: list[str]) -> list[tuple[str, int]]:
    """Consecutive repeats counted: ``[a, a, b]`` -> ``[(a, 2), (b, 1)]``."""
    out: list[tuple[str, int]] = []
    for x in items:
        if out and out[-1][0] == x:
            out[-1] = (x, out[-1][1] + 1)
        else:
            out.append((x, 1))
    return out


def guarded_move_job(_session: zenoh.Session, args: argparse.Namespace, _cell: Cell) -> tuple[int, list[str]]:
    """The earlier demo: the right hand down onto the table until the wrist force passes 2 N."""
    say("guarded move of the right hand down onto the table (2 N)")
    code = _mp(args.env, "guarded-move", "--arm", "right", "--direction", "0,0,-1", "--speed", "0.005",
               "--force", "2", check=False).returncode
    return code, [f"  success:         {'yes' if code == 0 else 'no'}"]


JOBS = {"empty-box": (empty_box_job, SCENARIO), "guarded-move": (guarded_move_job, "empty")}


# ------------------------------------------------------------------ main


def newest_trace(after: float, cell: str) -> Path | None:
    runs = [p for p in runs_dir().glob(f"*-{cell}*.mcap") if p.stat().st_mtime >= after]
    return max(runs, key=lambda p: p.stat().st_mtime) if runs else None


def _rel(path: Path) -> Path:
    return path.relative_to(ROOT) if path.is_relative_to(ROOT) else path


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.tools.demo", description=__doc__.split("\n\n")[0])
    p.add_argument("--job", choices=sorted(JOBS), default="empty-box")
    p.add_argument("--seed", type=int, default=1, help="seed of the empty_box scenario (and the plan's pick)")
    p.add_argument("--strategy", choices=["vision", "random", "exploration"], default="vision",
                   help="approach vectors (Sec. 3.4.3); the demo stops the blind ones when the box is empty")
    p.add_argument("--clock", choices=["realtime", "lockstep"], default="lockstep",
                   help="lockstep (default): the sim waits for every driver, runs repeat more nearly; "
                        "realtime: paced to the wall clock")
    p.add_argument("--max-attempts", type=int, default=None,
                   help="looks before the plan gives up (default: the plan's for vision, "
                        f"{BLIND_ATTEMPTS} for the blind strategies)")
    p.add_argument("--timeout", type=float, default=3600.0,
                   help="wall seconds for the plan, then it is cancelled")
    p.add_argument("-f", "--file", default="deploy/compose.yaml")
    return add_common_args(p)


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    job, scenario = JOBS[args.job]
    t0 = time.time()
    env = {**os.environ, "MP_CELL": args.cell, "MP_CLOCK": args.clock, "MP_SCENARIO": scenario,
           "MP_SEED": str(args.seed)}
    env.setdefault("MP_CAMERA_HZ", str(CAMERA_HZ))
    if "MP_CONNECT" not in os.environ and "MP_ROUTER_PORT" in os.environ:  # the router mp up starts
        env["MP_CONNECT"] = args.connect = f"tcp/127.0.0.1:{os.environ['MP_ROUTER_PORT']}"
    args.env = env
    names = compose_services(args.file, env)
    runs_dir().mkdir(parents=True, exist_ok=True)
    log = runs_dir() / f"demo-{args.cell}-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime(t0))}.log"
    say(f"starting the cell from {args.file}: {len(names)} services, {args.clock} clock, "
        f"scenario {scenario} seed {args.seed}; their output: {_rel(log)}")
    cell = Cell(args.file, args.clock, env, log)
    code, lines = 1, []
    try:
        code, lines = _run(cell, job, args, names, t0)
    except KeyboardInterrupt:
        print(file=sys.stderr)
        say("interrupted")
    finally:
        # a Ctrl-C while the cell stops goes to mp up (its second SIGINT: it kills what is left)
        signal.signal(signal.SIGINT, lambda *_: cell.running() and cell.proc.send_signal(signal.SIGINT))
        say("stopping the cell")
        up_code = cell.stop()
    trace = newest_trace(t0, args.cell)
    started, stopped = cell.stopped_services()
    clean = [n for n in started if stopped.get(n) == "exited with code 0"]
    if lines:
        say(f"summary ({args.job}, seed {args.seed}, {args.clock} clock)")
        print("\n".join(lines), flush=True)
    say(f"trace {_rel(trace) if trace else 'none'}")
    say(f"services stopped: {len(clean)} of {len(started)} with code 0"
        + "".join(f"; {n}: {stopped.get(n, 'not stopped')}" for n in started if n not in clean)
        + f" (mp up: {up_code})")
    return code


def _run(cell: Cell, job, args: argparse.Namespace, names: list[str], t0: float) -> tuple[int, list[str]]:
    if not wait_router(cell, args.env, UP_TIMEOUT_S):
        print(f"demo: the router did not come up\n{cell.tail()}", file=sys.stderr, flush=True)
        return 1, []
    with zenoh.open(config_from_args(args)) as session:
        missing = wait_up(cell, session, args.cell, names, UP_TIMEOUT_S)
        if missing:
            print(f"demo: service(s) {', '.join(missing)} did not come up within {UP_TIMEOUT_S:.0f} s"
                  f"{'' if cell.running() else ' (mp up ended)'}; the log's end:\n{cell.tail()}",
                  file=sys.stderr, flush=True)
            return 1, []
        say(f"cell up in {time.time() - t0:.0f} s")
        return job(session, args, cell)


if __name__ == "__main__":
    sys.exit(main())
