"""The run: trials fanned out over K cells, one worker thread per cell, results written as they come.

Each worker takes the next trial from one shared queue and runs it on its cell.  A cell that dies under a
trial (:class:`~services.experiment.trial.CellDied`) is restarted whole and the trial run again, up to
``max_attempts`` times (then the trial is recorded as ``error``); every such restart is counted, per trial
(its record's ``restarts``) and for the run.  A cell that does not come back leaves its trial to the
others and stops taking trials.  ``results.json`` is rewritten after every trial, so that a run cut
short keeps what it measured.

With a wall-time budget a worker starts only a trial expected to end within it (:func:`wall_estimate_s`):
a trial of an hour or more cut short by the end of a machine's booking is an hour of two cores lost, since
only a trial that ends is recorded.  The trials left are not recorded; ``--resume`` runs them later.
"""

from __future__ import annotations

import math
import queue
import statistics
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from services.experiment import protocol, results
from services.experiment.trial import CellDied

#: Times a trial is started before it is recorded as ``error`` (its cell died under it every time).
MAX_ATTEMPTS = 3


class CellLike(Protocol):
    cell: str
    restartable: bool

    def restart(self, session) -> list[str]: ...


class RunnerLike(Protocol):
    def run(self, trial: protocol.Trial) -> dict[str, Any]: ...

    def close(self) -> None: ...


def wall_estimate_s(records: list[dict[str, Any]], trial: protocol.Trial) -> float | None:
    """The wall seconds ``trial`` is expected to take: the median over the judged records of its experiment
    and condition, else the longest such median of its experiment's other conditions (the blind
    strategies' first run of exploration, whose looks sweep, takes longer than random's), else None.

    Args:
        records: trial records (:func:`results.record`), with ``metrics["wall_s"]`` where measured.
        trial: the trial to run.
    """
    by_condition: dict[str, list[float]] = {}
    for r in records:
        wall = (r.get("metrics") or {}).get("wall_s")
        if r.get("experiment") == trial.experiment and r.get("outcome") != "error" and wall:
            by_condition.setdefault(r["condition"], []).append(float(wall))
    medians = {c: statistics.median(w) for c, w in by_condition.items()}
    if trial.condition in medians:
        return medians[trial.condition]
    return max(medians.values()) if medians else None


def eta_text(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"


class Progress:
    """Trials done, successes so far and the time left: a bar redrawn in place on a terminal, else one
    plain line per trial."""

    def __init__(self, total: int, out=None, tty: bool | None = None, width: int = 30):
        self.total, self.width = total, width
        self.out = out or sys.stdout
        self.tty = self.out.isatty() if tty is None else tty
        self.t0 = time.monotonic()
        self.done = self.successes = self.restarts = 0

    def left_s(self) -> float:
        if not self.done:
            return math.nan
        return (time.monotonic() - self.t0) / self.done * (self.total - self.done)

    def line(self, last: str = "") -> str:
        if self.tty:
            filled = int(self.width * self.done / max(self.total, 1))
            bar = "#" * filled + "." * (self.width - filled)
            return (f"[{bar}] {self.done}/{self.total} trials, {self.successes} successes, "
                    f"{self.restarts} restarts, {eta_text(self.left_s())} left")
        return (f"trial {self.done}/{self.total} {last}; {self.successes} successes so far, "
                f"{self.restarts} restarts, {eta_text(self.left_s())} left")

    def update(self, rec: dict[str, Any] | None = None, restarts: int = 0) -> None:
        self.restarts += restarts
        last = ""
        if rec is not None:
            self.done += 1
            self.successes += int(bool(rec["success"]))
            last = f"{rec['id']}: {rec['outcome']}"
        if self.tty:
            self.out.write("\r\x1b[K" + self.line())
        elif rec is not None:
            self.out.write(self.line(last) + "\n")
        self.out.flush()

    def close(self) -> None:
        if self.tty:
            self.out.write("\n")
            self.out.flush()


class Harness:
    """Runs ``trials`` on ``cells`` (each with a runner from ``make_runner(cell)``), writing ``results.json``.

    Args:
        trials: what to run.
        cells: the cells, up (see :mod:`services.experiment.cells`).
        make_runner: a trial runner for a cell.
        session: the Zenoh session (passed to a cell's restart).
        out_dir: where ``results.json`` goes.
        header: the run's facts for ``results.json`` (command, seed, ...).
        run_seed: the run's seed (recorded per trial).
        progress: the progress display.
        max_attempts: see :data:`MAX_ATTEMPTS`.
        say: where the harness's notes go (a restart, a cell lost).
        records: records of an earlier part of the same run, kept in ``results.json`` (``--resume``; the
            header's ``wall_s_before`` and ``restarts_before`` add that part's wall time and restarts).
        budget_s: wall seconds from now within which the trials started are expected to end (None: no
            limit).  A trial with no estimate (no judged trial of its experiment yet) starts while any of
            the budget is left; one expected to end after it is left (:attr:`left`).
        clock: monotonic seconds (the tests' own clock).
    """

    def __init__(self, trials: list[protocol.Trial], cells: list[CellLike],
                 make_runner: Callable[[CellLike], RunnerLike], session, out_dir: Path,
                 header: dict[str, Any],
                 run_seed: int, progress: Progress, max_attempts: int = MAX_ATTEMPTS,
                 say: Callable[[str], None] | None = None, records: list[dict[str, Any]] | None = None,
                 budget_s: float | None = None, clock: Callable[[], float] = time.monotonic):
        self.cells, self.make_runner, self.session = cells, make_runner, session
        self.out_dir, self.header, self.run_seed, self.progress = out_dir, header, run_seed, progress
        self.max_attempts = max_attempts
        self.say = say or (lambda text: print(f"experiment: {text}", file=sys.stderr, flush=True))
        self.pending: queue.Queue[protocol.Trial] = queue.Queue()
        for t in trials:
            self.pending.put(t)
        self.records: list[dict[str, Any]] = list(records or [])
        self._kept = len(self.records)  # the parts before this one ran these
        self.restarts = 0
        self.lost_cells: list[str] = []
        self.stop = threading.Event()
        self._lock = threading.Lock()
        self.clock = clock
        self.t0 = time.monotonic()
        self.deadline = None if budget_s is None else clock() + budget_s
        self.left: list[protocol.Trial] = []  # not started: expected to end after the budget

    # -------------------------------------------------------------- results

    def _save(self) -> None:
        before = {k: self.header.get(k, 0) for k in ("wall_s_before", "restarts_before")}
        header = {k: v for k, v in self.header.items() if k not in before}
        header.update(restarts=before["restarts_before"] + self.restarts,
                      wall_s=before["wall_s_before"] + time.monotonic() - self.t0,
                      lost_cells=list(self.lost_cells), finished=results.now_iso())
        if header.get("parts"):  # this part's count: the trials it ran so far, not the ones it was given
            header["parts"] = [*header["parts"][:-1],
                               {**header["parts"][-1], "trials": len(self.records) - self._kept}]
        results.save(self.out_dir / results.RESULTS_FILE, header, self.records)

    def _add(self, rec: dict[str, Any]) -> None:
        with self._lock:
            self.records.append(rec)
            self._save()
        self.progress.update(rec)

    # -------------------------------------------------------------- workers

    def _attempt(self, cell: CellLike, runner: RunnerLike, trial: protocol.Trial
                 ) -> tuple[dict[str, Any] | None, RunnerLike | None]:
        """Run ``trial`` until it is judged or out of attempts; (its record, the runner to go on with:
        None when the cell is lost, the record then None too and the trial back in the queue)."""
        attempts = 0
        while True:
            attempts += 1
            try:
                return results.record(trial, self.run_seed, runner.run(trial), attempts), runner
            except CellDied as e:
                if self.stop.is_set():
                    return None, None
                with self._lock:
                    self.restarts += 1
                self.progress.update(restarts=1)
                self.say(f"cell {cell.cell} died under {trial.id} (attempt {attempts}): {e}; restarting it")
                runner.close()
                missing = cell.restart(self.session)
                if missing:
                    self.say(f"cell {cell.cell} did not come back ({', '.join(missing)} missing): "
                             f"{trial.id} goes to another cell")
                    with self._lock:
                        self.lost_cells.append(cell.cell)
                    self.pending.put(trial)
                    return None, None
                runner = self.make_runner(cell)
                if attempts >= self.max_attempts:
                    return results.error_record(trial, self.run_seed, str(e), attempts), runner
            except Exception as e:  # noqa: BLE001 -- a trial that cannot be run is recorded, the run goes on
                self.say(f"{trial.id} could not be run on {cell.cell}: {type(e).__name__}: {e}")
                why = f"{type(e).__name__}: {e}"
                return results.error_record(trial, self.run_seed, why, attempts), runner

    def _work(self, cell: CellLike) -> None:
        runner = self.make_runner(cell)
        try:
            while not self.stop.is_set():
                try:
                    trial = self.pending.get_nowait()
                except queue.Empty:
                    return
                if not self._fits(trial):
                    continue
                rec, runner = self._attempt(cell, runner, trial)
                if rec is not None:
                    self._add(rec)
                if runner is None:
                    return
        finally:
            if runner is not None:
                runner.close()

    def _fits(self, trial: protocol.Trial) -> bool:
        """Whether ``trial`` is expected to end within the budget (:func:`wall_estimate_s`); when not, it
        is left (:attr:`left`) and said so."""
        if self.deadline is None:
            return True
        with self._lock:
            estimate = wall_estimate_s(self.records, trial)
        left_s = self.deadline - self.clock()
        if (estimate or 0.0) <= left_s:
            return True
        with self._lock:
            self.left.append(trial)
            self.progress.total -= 1  # the time left counts the trials that will run
        took = "an unknown time" if estimate is None else f"about {eta_text(estimate)}"
        self.say(f"{trial.id} left for --resume: it takes {took}, {eta_text(max(left_s, 0.0))} of the "
                 "budget is left")
        return False

    def run(self) -> list[dict[str, Any]]:
        """Every trial (but those :attr:`left` by the budget), on every cell at once; the records (also in
        ``results.json``)."""
        workers = [threading.Thread(target=self._work, args=(c,), name=f"worker-{c.cell}", daemon=True)
                   for c in self.cells]
        for w in workers:
            w.start()
        try:
            for w in workers:
                while w.is_alive():
                    w.join(0.5)
        except KeyboardInterrupt:
            self.stop.set()
            raise
        finally:
            self.progress.close()
            with self._lock:
                self._save()
        while not self.pending.empty():  # no cell left to run them
            t = self.pending.get_nowait()
            self._add(results.error_record(t, self.run_seed, "no cell left to run it", 0))
        return self.records
