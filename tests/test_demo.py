"""`make demo` end to end: `mp up` brings the whole cell up from deploy/compose.yaml, the guarded
move runs as a client over the bus and stops on the table, in both clock modes; the trace is kept."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

from tests.zenoh_helpers import ROOT, free_port


@pytest.mark.slow
@pytest.mark.parametrize("clock", ["realtime", "lockstep"])
def test_demo_runs_the_cell_and_stops_on_the_table(clock):
    port = free_port()
    env = {**os.environ, "MP_ROUTER_PORT": str(port), "MP_CONNECT": f"tcp/127.0.0.1:{port}",
           "MP_CELL": f"demo{clock}"}
    out = subprocess.run([sys.executable, "-m", "services.tools.demo", "--clock", clock], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=900)
    text = out.stdout + out.stderr
    assert out.returncode == 0, text[-4000:]
    assert "event: contact" in text
    contact = re.search(r"contact at x=(\S+) y=(\S+) z=(\S+) m", text)
    assert contact, text[-2000:]
    trace = re.search(r"demo: trace (\S+\.mcap)", text)
    assert trace and (ROOT / trace.group(1)).exists()
    assert re.search(rf"mp/demo{clock}/arm/right/state\s+mp.ArmState\s+\d+", text)
    # every service the launcher started was stopped, cleanly
    started = re.findall(r"launcher +\| (\S+) started \(pid", text)
    assert len(started) >= 9, text[-4000:]  # router, sim, 2 arms, 2 hands, 2 executors, recorder
    assert len(re.findall(r"stopped \(exited with code 0\)", text)) == len(started), text[-4000:]
