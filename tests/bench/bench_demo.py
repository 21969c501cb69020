"""Benchmark of ``make demo`` (``make bench``): one empty-the-box run of the whole cell, vision strategy.

Runs ``python -m services.tools.demo`` on one seed, as a user would (every service its own process, lockstep
clock, its own router port, cell and runs folder), and reports its summary's figures: wall and sim time of
the plan, their ratio (sim seconds per wall second), objects removed and grasp attempts.  About 10 to 20
minutes on two shared cores.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

from services.tools.demo import read_summary
from tests.zenoh_helpers import ROOT, free_port

SEED = 1
CLOCK = "lockstep"
TIMEOUT_S = 3600


def run() -> dict:
    port = free_port()
    with tempfile.TemporaryDirectory(prefix="bench-demo-") as runs:
        env = {**os.environ, "MP_ROUTER_PORT": str(port), "MP_CONNECT": f"tcp/127.0.0.1:{port}",
               "MP_CELL": "benchdemo", "MP_RUNS_DIR": runs, "MP_STATE_FILE": os.path.join(runs, "mp-up.json")}
        t0 = time.monotonic()
        argv = [sys.executable, "-m", "services.tools.demo", "--seed", str(SEED), "--clock", CLOCK]
        out = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
        total_s = time.monotonic() - t0
    fig = read_summary(out.stdout)
    if fig is None:
        tail = (out.stdout + out.stderr)[-2000:]
        raise RuntimeError(f"the demo printed no summary (exit {out.returncode}):\n{tail}")
    return {
        f"empty_box seed {SEED} ({CLOCK}): plan wall time, s": fig["wall_s"],
        f"empty_box seed {SEED} ({CLOCK}): plan sim time, s": fig["sim_s"],
        "sim s per wall s": fig["sim_s"] / fig["wall_s"] if fig["wall_s"] > 0 else float("nan"),
        "demo wall time, up to down, s": total_s,
        "objects removed (of 5)": fig["removed"],
        "grasp attempts": fig["attempts"],
    }


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:50s} {v}")
