"""The broker's SQLite store: records round trip, concurrent writers, and a writer killed with SIGKILL
mid-stream leaves only whole records; running plans are then marked interrupted with where they stood."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from services.broker.store import PlanStore
from tests.zenoh_helpers import ROOT

DOC = {
    "task": "t",
    "outcomes": ["success"],
    "nodes": [{"id": "a", "primitive": "explore", "on": {"default": "success"}}],
}


def test_a_plan_round_trips_with_its_state_events_and_outcome(tmp_path):
    store = PlanStore(tmp_path / "b.sqlite")
    store.add("p1", "t", DOC, "torso/right", {"x": 1}, stamp_ns=10)
    store.save_state("p1", {"frames": [{"task": "t", "node": "a"}], "steps": 1}, stamp_ns=20)
    store.add_event("p1", 21, "entered", "t/a", "a")
    store.add_event("p1", 22, "event", "t/a", "contact", "wrist")
    store.finish("p1", "done", "success", "t ended 'success'", stamp_ns=30)
    rec = store.get("p1")
    assert (rec.task_doc, rec.inputs, rec.status, rec.outcome, rec.updated_ns) == (
        DOC,
        {"x": 1},
        "done",
        "success",
        30,
    )
    assert rec.state["frames"][0]["node"] == "a"
    assert [e["name"] for e in store.events("p1")] == ["a", "contact"]
    assert [e["seq"] for e in store.events("p1")] == [0, 1]
    assert store.get("nope") is None
    with pytest.raises(ValueError, match="status 'finished' is not one of"):
        store.finish("p1", "finished", "", "", 40)
    store.close()
    again = PlanStore(tmp_path / "b.sqlite")  # what a restarted broker reads
    assert [r.id for r in again.plans()] == ["p1"] and again.get("p1").status == "done"


def test_concurrent_event_writers_get_contiguous_sequence_numbers(tmp_path):
    store = PlanStore(tmp_path / "b.sqlite")
    store.add("p", "t", DOC, "torso/right", {}, stamp_ns=1)

    def write(k: int) -> None:
        for i in range(50):
            store.add_event("p", i, "event", "t/a", f"w{k}-{i}")

    threads = [threading.Thread(target=write, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    seqs = [e["seq"] for e in store.events("p")]
    assert seqs == list(range(200))


WRITER = """
import sys, time
from services.broker.store import PlanStore
store = PlanStore(sys.argv[1])
for i in range(100000):
    pid = f"p{i}"
    store.add(pid, "t", {"task": "t"}, "torso/right", {"i": i}, stamp_ns=i)
    for k in range(3):
        store.save_state(pid, {"frames": [{"task": "t", "node": f"n{k}"}], "steps": k, "pad": "x" * 2000}, i)
        store.add_event(pid, i, "entered", "t", f"n{k}")
    if i % 2:
        store.finish(pid, "done", "success", "", i)
    if i == 5:
        print("ready", flush=True)
"""


def test_a_writer_killed_mid_stream_leaves_whole_records_and_running_plans_are_interrupted(tmp_path):
    db = tmp_path / "b.sqlite"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(db)], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(0.5)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    store = PlanStore(db)
    plans = store.plans()
    assert len(plans) > 6
    for rec in plans:  # every row whole: its JSON parses, its events contiguous
        assert rec.inputs == {"i": int(rec.id[1:])}
        seqs = [e["seq"] for e in store.events(rec.id)]
        assert seqs == list(range(len(seqs)))
    running = [r.id for r in plans if r.status == "running"]
    assert running  # the even ones and the one under way
    assert [r.id for r in store.running()] == running
    for pid in running:
        store.interrupt(pid, "test", stamp_ns=10**12)
    # The first running plan has saved state; the last may have been killed before its first save.
    rec = store.get(running[0])
    assert rec.status == "interrupted"
    assert rec.message.startswith("the broker stopped while the plan stood at t/n")
    assert rec.message.endswith("not resumed: test")
    assert json.dumps(rec.state)  # the last saved state is kept, to show where it stood
    assert all(r.status in ("done", "interrupted") for r in store.plans())
