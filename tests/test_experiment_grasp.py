"""``mp experiment grasp`` over real services: the fast version of Sec. 3.4.1 that CI runs.

The harness starts its router and a cell (sim, perception, the right arm's drivers and executor, each its
own process, from ``deploy/compose.yaml``) and one recorder per trial; the test reads what it left:
``results.json``, ``report.md``, the plots and every trial's MCAP trace (opened with ``mp trace``).  Then
one trial again alone, by its id, and a cell killed under a trial (restarted, the trial run again).
About 8 minutes on two shared cores.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading

import numpy as np
import pytest
import zenoh

from common import keys
from common.config import zenoh_config
from common.messages import PrimitiveFeedback
from common.service import Bus
from services.experiment import protocol, results
from services.experiment.cells import LocalCell, Router
from services.experiment.harness import Harness, Progress
from services.experiment.trial import TrialRunner
from tests.zenoh_helpers import ROOT

pytestmark = pytest.mark.slow

#: One object in the four conditions (with the stapler too, the fixture took 10 min of CI, Dec. 20).
OBJECTS = ("cylinder",)
RUN_TIMEOUT_S = 900
#: Perception of the same object pose (the same scenario seed) twice: the centroids agree within this (m).
SAME_POSE_TOL_M = 0.002


def mp(*args: str, timeout: float = RUN_TIMEOUT_S) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run([sys.executable, "-m", "common.cli", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout, env=env)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("experiment") / "grasp"
    done = mp("experiment", "grasp", "--trials", "1", "--objects", ",".join(OBJECTS), "-o", str(out))
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return out


def test_every_trial_is_run_judged_and_recorded(run_dir):
    doc = results.load(run_dir / "results.json")
    expected = protocol.trials("grasp", 1, 0, OBJECTS)
    assert sorted(r["id"] for r in doc["trials"]) == sorted(t.id for t in expected)
    by_id = {r["id"]: r for r in doc["trials"]}
    for t in expected:
        r = by_id[t.id]
        assert (r["seed"], r["approach_seed"]) == (t.scenario_seed, t.approach_seed)
        assert r["outcome"] in results.VERDICTS, r
        assert r["metrics"]["sim_s"] > 0 and r["metrics"]["wall_s"] > 0
        assert [s["step"] for s in r["steps"]][:1] == ["look"]
        if r["outcome"] in ("stable", "moved_in_hand", "not_lifted"):
            assert {"rel_motion_m", "hand_rise_m", "object_rise_m"} <= set(r["metrics"])
            assert (r["metrics"]["rel_motion_m"] < protocol.STABLE_REL_M) == r["success"]
    # the robust grasp of the cylinder from the vision approach: the chapter's easiest case
    assert by_id["grasp/robust/cylinder/00"]["outcome"] == "stable", by_id["grasp/robust/cylinder/00"]
    assert doc["restarts"] == 0 and doc["cells"] == 1


def test_each_trials_trace_opens_with_mp_trace(run_dir):
    doc = results.load(run_dir / "results.json")
    for r in doc["trials"]:
        info = mp("trace", "info", r["trace"], "--json", timeout=120)
        assert info.returncode == 0, info.stderr
        meta = json.loads(info.stdout)
        text = json.dumps(meta)
        assert r["scenario"] in text and str(r["seed"]) in text  # the run metadata names the trial's scene
        assert "executor/right/result" in text and "truth/state" in text


def test_the_report_and_plots_are_written(run_dir):
    report = (run_dir / "report.md").read_text()
    assert "## Table 3.3" in report and "| robust+error |" in report and "| 59 | 41 | 59% |" in report
    for png in ("fig_3_16a.png", "fig_3_16b.png", "table_3_3.png"):
        assert (run_dir / png).read_bytes()[:4] == b"\x89PNG"


def test_one_trial_runs_again_alone_on_a_cell_already_up_on_a_given_router(run_dir, tmp_path):
    """``--trial ID`` again, on a cell another process serves on the router (``mp experiment cells``), as
    cells on other machines would: the same scenario seed, so perception sees the same object pose."""
    first = {r["id"]: r for r in results.load(run_dir / "results.json")["trials"]}["grasp/naive/cylinder/00"]
    router = Router(tmp_path / "router.log")
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    argv = [sys.executable, "-m", "common.cli", "experiment", "cells", "--router", router.endpoint, "--first",
            "5", "-o", str(tmp_path / "cells")]
    cells = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        done = mp("experiment", "grasp", "--trial", "grasp/naive/cylinder/00", "--router", router.endpoint,
                  "--cell-names", "exp5", "-o", str(tmp_path / "again"))
        assert done.returncode == 0, done.stderr[-3000:]
    finally:
        cells.send_signal(signal.SIGINT)
        out, _ = cells.communicate(timeout=60)
        router.stop()
    assert cells.returncode == 0, out[-3000:]
    (again,) = results.load(tmp_path / "again" / "results.json")["trials"]
    assert again["cell"] == "exp5"
    assert (again["seed"], again["approach_seed"]) == (first["seed"], first["approach_seed"])
    seen = [np.array(r["steps"][0]["outputs"]["centroid"]) for r in (first, again)]
    assert np.linalg.norm(seen[0] - seen[1]) < SAME_POSE_TOL_M, seen
    # the trial repeats tick for tick, though its first run came after other trials on another cell: the
    # same events, each primitive the same sim time, the same verdict (the clock held after the reset, the
    # executor's holds for perception and planning, its results' ticks kept for the next node)
    steps = [[(s["step"], s["event"], s["sim_s"]) for s in r["steps"]] for r in (first, again)]
    assert steps[0] == steps[1], steps
    assert again["outcome"] == first["outcome"]
    for key in ("rel_motion_m", "object_rise_m"):
        if key in first["metrics"]:
            assert again["metrics"][key] == pytest.approx(first["metrics"][key], abs=1e-6), key


def test_a_cell_killed_under_a_trial_is_restarted_and_the_trial_run_again(tmp_path):
    (tmp_path / "traces").mkdir()
    trial = protocol.make_trial("grasp", "robust", "cylinder", 0, 0)
    router = Router(tmp_path / "router.log")
    cell = LocalCell("expkill", router.endpoint, tmp_path / "cell.log")
    killed = threading.Event()
    try:
        with zenoh.open(zenoh_config("peer", connect=[router.endpoint])) as session:
            assert router.wait(session)
            cell.start()
            assert cell.wait_up(session) == [], cell.log_path.read_text()[-3000:]

            def kill_on_transport(fb: PrimitiveFeedback, _key: str) -> None:
                if fb.primitive == "transport" and not killed.is_set():
                    killed.set()  # the first transport of the trial: kill the sim under it
                    threading.Thread(target=cell.kill_service, args=("sim",)).start()

            sub = Bus(session).subscribe(keys.executor_feedback("expkill", "right"), PrimitiveFeedback,
                                         kill_on_transport)
            h = Harness([trial], [cell], lambda c: TrialRunner(session, router.endpoint, c.cell,
                                                               tmp_path / "traces", tmp_path),
                        session, tmp_path, {"experiment": "grasp"}, 0, Progress(1), say=print)
            (rec,) = h.run()
            sub.undeclare()
    finally:
        cell.stop()
        router.stop()
    assert killed.is_set()
    assert rec["attempts"] == 2 and rec["restarts"] == 1 and h.restarts == 1 and cell.starts == 2
    assert rec["outcome"] in results.VERDICTS, rec
    assert results.load(tmp_path / "results.json")["restarts"] == 1
