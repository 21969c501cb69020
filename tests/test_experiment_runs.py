"""``mp experiment unscrew`` and ``mp experiment empty_box`` over real services: the fast versions CI runs.

As ``tests/test_experiment_grasp.py`` for the grasp: the harness starts its router and a cell of real
services, a recorder per trial, and the test reads what it left.  One unscrew of bottle 2 with the
reactive adaptation (Sec. 3.4.2), one run of the vision strategy on the box (Sec. 3.4.3), bounded to a few
looks.  About 6 minutes on two shared cores.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from services.experiment import protocol, results
from tests.test_experiment_empty_box import assert_attempts_judged
from tests.zenoh_helpers import ROOT

pytestmark = pytest.mark.slow

RUN_TIMEOUT_S = 1800
#: Looks of the vision run (``--looks``; 3 took 13 min of CI, Dec. 22: one judges and counts as well).
CI_LOOKS = 1


def mp(*args: str, timeout: float = RUN_TIMEOUT_S) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run([sys.executable, "-m", "common.cli", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout, env=env)


def run(tmp_path, *args: str) -> dict:
    out = tmp_path / "run"
    done = mp("experiment", *args, "-o", str(out))
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    doc = results.load(out / "results.json")
    for r in doc["trials"]:  # every trial's trace opens and names its scene
        info = mp("trace", "info", r["trace"], "--json", timeout=120)
        assert info.returncode == 0, info.stderr
        assert r["scenario"] in info.stdout and "truth/state" in info.stdout
    return {"doc": doc, "report": (out / "report.md").read_text(), "dir": out}


def test_the_reactive_unscrew_of_bottle_2_takes_its_cap_off_and_is_judged_on_the_truth(tmp_path):
    got = run(tmp_path, "unscrew", "--trials", "1", "--objects", "bottle_2", "--conditions", "reactive")
    (r,) = got["doc"]["trials"]
    assert (r["id"], r["scenario"]) == ("unscrew/reactive/bottle_2/00", "held_bottle_2")
    assert [s["step"] for s in r["steps"]][:4] == ["look", "find_cap", "ready", "turn"]
    m = r["metrics"]
    # bottle 2's cap comes free after 1.25 turns: at least 15 of the chapter's 30 deg twists
    assert m["twist_moves"] >= 15 and m["time_s"] > 0
    # the cap comes off its thread; whether it is then held and put down varies from run to run over the
    # bus (placed in 17 twists in one run, lost from the pinch after 61 in another, Dec. 2026): the verdict
    # is checked against what the truth says, not required to be a success
    assert m["cap_unscrewed"] and m["cap_free"], r
    placed = r["outcome"] == "cap_placed"
    put_down = [s["event"] for s in r["steps"] if s["step"] == "put_cap"] == ["success"]
    assert not placed or (put_down and m["cap_away_m"] > protocol.CAP_AWAY_M), r
    assert f"| reactive | {int(placed)}/1 ({100.0 * placed:.1f}%) | 1/1 (100.0%) |" in got["report"]
    for png in ("fig_3_20.png", "fig_3_21.png", "fig_3_22.png", "fig_3_23.png"):
        assert (got["dir"] / png).exists()


def test_a_vision_run_is_judged_with_the_supervisor_counting_attempts(tmp_path):
    # a few looks, not the plan's 24: the test asks for a run judged and counted, not for an empty box
    # (4 looks emptied it in 383 s, Dec. 20; 24 looks of a box that does not empty take 25 min of CI)
    got = run(tmp_path, "empty_box", "--trials", "1", "--conditions", "vision", "--looks", str(CI_LOOKS))
    (r,) = got["doc"]["trials"]
    trial = protocol.trials("empty_box", 1, 0, conditions=("vision",))[0]
    assert (r["id"], r["seed"]) == (trial.id, trial.scenario_seed)
    m = r["metrics"]
    assert m["objects"] == 5 and m["attempts"] == len(m["per_attempt"])
    assert 1 <= m["attempts"] <= CI_LOOKS, m  # --looks reached the plan
    # the supervisor's count (an attempt may take two objects out), none left when emptied
    assert_attempts_judged(m["per_attempt"], 5, m["left"], m["removed"])
    assert (r["outcome"] == "emptied") == (m["removed"] == 5) == (m["left"] == [])
    assert any(s["primitive"] == "approach_vector" for s in r["steps"])
    assert "## Table 3.6" in got["report"] and "| vision | 1 |" in got["report"]
    assert json.loads(json.dumps(m["per_attempt"]))[0][0] == 5  # the first attempt had all five in the box
