"""``make demo``: bring the torso cell up, run a guarded move, show its trace, stop everything.

The whole cell runs from ``deploy/compose.yaml`` through ``mp up`` (router, sim,
both arm and hand drivers, recorder), exactly as a user would start it.  The
demo then runs the chapter's explore core (``mp guarded-move``: the right hand
down onto the table until the wrist force passes 2 N), stops the cell, and
prints the recorded trace's summary.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MP = [sys.executable, "-m", "common.cli"]


def _mp(*args: str, check: bool = True, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([*MP, *args], cwd=ROOT, text=True, check=check, **kw)


def wait_alive(name: str, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if _mp("ps", "--alive", name, check=False, capture_output=True).returncode == 0:
            return True
        time.sleep(1.0)
    return False


def newest_trace(after: float) -> Path | None:
    runs = sorted((ROOT / "runs").glob("*.mcap"), key=lambda p: p.stat().st_mtime)
    runs = [p for p in runs if p.stat().st_mtime >= after]
    return runs[-1] if runs else None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="demo", description=__doc__.split("\n")[0])
    p.add_argument("--clock", choices=["realtime", "lockstep"], default="realtime",
                   help="realtime: about 30 s here; lockstep: deterministic, about 3 times slower")
    p.add_argument("-f", "--file", default="deploy/compose.yaml")
    args = p.parse_args(argv)
    t0 = time.time()
    env = {**os.environ, "MP_CLOCK": args.clock}
    print(f"demo: starting the cell from {args.file} ({args.clock} clock)", flush=True)
    up = subprocess.Popen([*MP, "up", "-f", args.file, "--clock", args.clock], cwd=ROOT, env=env)
    code = 1
    try:
        for name in ("sim", "arm-right", "hand-right", "executor-right", "recorder"):
            if not wait_alive(name, 180):
                print(f"demo: service {name} did not come up", file=sys.stderr)
                return 1
        print("demo: cell is up; guarded move of the right hand down onto the table (2 N)", flush=True)
        code = _mp("guarded-move", "--arm", "right", "--direction", "0,0,-1", "--speed", "0.005",
                   "--force", "2", check=False).returncode
    finally:
        up.send_signal(signal.SIGINT)
        try:
            up.wait(60)
        except subprocess.TimeoutExpired:
            up.kill()
    trace = newest_trace(t0)
    if trace:
        print(f"demo: trace {trace.relative_to(ROOT)}", flush=True)
        _mp("trace", "info", str(trace), check=False)
        out = ROOT / "runs" / "demo-force.png"
        _mp("trace", "plot", str(trace), "--topic", "mp/*/arm/right/state", "--field", "wrench_base.2",
            "-o", str(out), check=False)
        print(f"demo: force plot {out.relative_to(ROOT)}")
    print(f"demo: {'success' if code == 0 else 'FAILED'} in {time.time() - t0:.0f} s wall")
    return code


if __name__ == "__main__":
    sys.exit(main())
