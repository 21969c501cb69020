"""Benchmark of ``mp experiment`` (``make bench``): trials per wall minute on 1 and 2 cells, and the
real-time factor of a trial.

Runs ``mp experiment grasp`` as a user would (its own router, K cells of real services, one recorder per
trial) on a few trials -- the cylinder and the stapler, naive and robust, without error: 4 trials, once on
one cell and once on two -- and reads ``results.json``: the harness's wall time from the cells being up to
the last trial (so the cells' start is not counted), each trial's wall and sim time.  The scaling ratio is
the 2-cell rate over the 1-cell rate (2.0 would be perfect; two shared cores bound it here).  About 3 to 5
minutes.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

from tests.zenoh_helpers import ROOT

ARGS = ["--trials", "1", "--objects", "cylinder,stapler", "--conditions", "naive,robust"]
TIMEOUT_S = 1800


def measure(cells: int) -> dict:
    """(trials per wall minute, mean wall s per trial, mean sim s per trial) of one run on ``cells``."""
    with tempfile.TemporaryDirectory(prefix="bench-experiment-") as tmp:
        out = Path(tmp) / "out"
        argv = [sys.executable, "-m", "common.cli", "experiment", "grasp", *ARGS, "--cells", str(cells), "-o",
                str(out)]
        done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=TIMEOUT_S)
        if not (out / "results.json").exists():
            raise RuntimeError(f"mp experiment wrote no results (exit {done.returncode}):\n"
                               f"{done.stderr[-2000:]}")
        doc = json.loads((out / "results.json").read_text())
    trials = [t for t in doc["trials"] if t["outcome"] != "error"]
    if not trials:
        raise RuntimeError(f"no trial was run on {cells} cell(s)")
    wall = sum(t["metrics"]["wall_s"] for t in trials) / len(trials)
    sim = sum(t["metrics"]["sim_s"] for t in trials) / len(trials)
    return {"rate": 60.0 * len(trials) / doc["wall_s"], "wall_s": wall, "sim_s": sim,
            "restarts": doc["restarts"], "n": len(trials)}


def run() -> dict:
    one, two = measure(1), measure(2)
    return {
        "grasp trials per wall minute, 1 cell": one["rate"],
        "grasp trials per wall minute, 2 cells": two["rate"],
        "scaling ratio (2 cells / 1 cell)": two["rate"] / one["rate"],
        "wall s per trial (1 cell)": one["wall_s"],
        "sim s per trial (1 cell)": one["sim_s"],
        "real-time factor, sim s per wall s (1 cell)": one["sim_s"] / one["wall_s"],
        "wall s per trial (2 cells, each)": two["wall_s"],
        "real-time factor (2 cells, each)": two["sim_s"] / two["wall_s"],
        "cell restarts (1 cell + 2 cells)": one["restarts"] + two["restarts"],
    }


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:50s} {v}")
