"""The plan broker over real Zenoh, as its own process, with a faked executor neighbour.

The fake (in the test process) answers the right executor's ``vocabulary`` query with the real
vocabulary of ``torso/right``, accepts ``run`` requests and publishes a scripted result for each (after
a delay, to catch the broker mid-plan), and records what it was asked.  The broker is started and
stopped as a subprocess (SIGINT; ``kill -9`` for the restart test); the clients are ``mp submit``,
``mp status``, ``mp plans`` and ``mp cancel``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque

import pytest

from common import codec, keys
from common.messages import (
    CancelReply,
    ExecutionQuery,
    ExecutionStatus,
    PrimitiveResult,
    RunReply,
    RunRequest,
    Vocabulary,
)
from common.service import reply
from services.executor import vocabulary
from tests.zenoh_helpers import ROOT, Service, peer, router, wait_alive

CELL = "brk"
A = [0.5, -0.2, 1.0, 0.0, 1.0, 0.0, 0.0]
B = [0.5, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0]
INPUTS = ["--input", f"object_approach={json.dumps(A)}", "--input", f"place_approach={json.dumps(B)}"]


class FakeExecutor:
    """An executor's queryables, answering from a script: {primitive: deque of (event, delay_s[, outputs])}
    (``delay_s`` a threading.Event: it runs until the test sets it).

    Its ``approach_vector`` is the scripted fake perceptual primitive of the empty_box test."""

    def __init__(self, session, side: str = "right", embodiment: str = ""):
        self.session, self.side = session, side
        self.embodiment = embodiment or f"torso/{side}"
        self.calls: list[tuple[str, dict]] = []
        self.script: dict[str, deque] = {}
        self.cancelled = threading.Event()
        self.closed = threading.Event()
        self.executions: dict[str, PrimitiveResult | None] = {}  # id -> its result, None while it runs
        voc = vocabulary.build(vocabulary.embodiment_for(self.embodiment))
        self.voc = Vocabulary(
            embodiment=self.embodiment,
            hand_kind=voc.embodiment.hand_kind,
            modules=voc.modules,
            skipped=voc.skipped,
            document_json=json.dumps(voc.document()),
        )
        self.decls = [
            session.declare_queryable(keys.executor_vocabulary(CELL, side), lambda q: reply(q, self.voc)),
            session.declare_queryable(keys.executor_run(CELL, side), self._run),
            session.declare_queryable(keys.executor_cancel(CELL, side), self._cancel),
            session.declare_queryable(keys.executor_execution(CELL, side), self._execution),
        ]
        self.pub = session.declare_publisher(keys.executor_result(CELL, side))
        self.token = session.liveliness().declare_token(keys.alive(CELL, f"executor-{side}"))

    def _run(self, query) -> None:
        req = codec.decode(query.payload, RunRequest)
        self.calls.append((req.primitive, json.loads(req.params_json)))
        self.executions[req.execution_id] = None
        reply(query, RunReply(accepted=True, execution_id=req.execution_id))
        event, delay, *outputs = (
            self.script[req.primitive].popleft() if self.script.get(req.primitive) else ("success", 0.0)
        )
        threading.Thread(target=self._finish, args=(req, event, delay, *outputs), daemon=True).start()

    def _finish(self, req: RunRequest, event: str, delay: float | threading.Event,
                outputs: dict | None = None) -> None:
        if isinstance(delay, threading.Event):  # a gate: runs until the test opens it (or a cancel)
            while not (delay.wait(0.01) or self.cancelled.is_set() or self.closed.is_set()):
                pass
            if self.cancelled.is_set():
                event = "preempted"
        elif self.cancelled.wait(delay):
            event = "preempted"
        result = PrimitiveResult(
            stamp_ns=0,
            tick=0,
            execution_id=req.execution_id,
            primitive=req.primitive,
            embodiment=self.embodiment,
            event=event,
            message=f"scripted {event}",
            measurements={},
            outputs_json=json.dumps(outputs or {}),
            duration_s=0.1,
            ticks=50,
        )
        if req.execution_id in self.executions:  # else forgotten: the executor "restarted"
            self.executions[req.execution_id] = result
        if self.closed.is_set():  # the test ended under a scripted delay: nobody waits for it
            return
        self.pub.put(codec.encode(result), encoding=codec.encoding(PrimitiveResult))

    def _execution(self, query) -> None:
        ex_id = codec.decode(query.payload, ExecutionQuery).execution_id
        if ex_id not in self.executions:
            reply(query, ExecutionStatus(execution_id=ex_id, state="unknown"))
            return
        result = self.executions[ex_id]
        reply(query, ExecutionStatus(execution_id=ex_id, state="running" if result is None else "done",
                                     result=result))

    def _cancel(self, query) -> None:
        self.cancelled.set()
        reply(query, CancelReply(ok=True, execution_id="", reason=""))

    def close(self) -> None:
        self.closed.set()
        self.cancelled.set()  # scripted delays end now
        for d in self.decls:
            d.undeclare()


def wait_calls(fake: FakeExecutor, n: int, timeout_s: float = 20.0) -> None:
    """Until the fake executor has been asked ``n`` runs."""
    deadline = time.monotonic() + timeout_s
    while len(fake.calls) < n:
        assert time.monotonic() < deadline, fake.calls
        time.sleep(0.05)


@pytest.fixture
def cell(tmp_path):
    with router() as endpoint, peer(endpoint) as session:
        fake = FakeExecutor(session)
        broker = Service(
            "services.broker", ["--db", str(tmp_path / "plans.sqlite")], endpoint, CELL, tmp_path
        )
        try:
            assert wait_alive(session, keys.alive(CELL, "broker"), 30), broker.log()
            yield endpoint, session, fake, broker, tmp_path
        finally:
            broker.stop()
            fake.close()


def mp(endpoint: str, *args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    env = {**os.environ, "MP_CONNECT": endpoint, "MP_CELL": CELL}
    return subprocess.run(
        [sys.executable, "-m", "common.cli", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


def test_a_plan_is_walked_on_the_executor_and_kept_with_its_history(cell):
    endpoint, _, fake, broker, _ = cell
    out = mp(
        endpoint, "submit", "plans/pick_and_place.yaml", "--embodiment", "torso/right", *INPUTS, "--wait"
    )
    assert out.returncode == 0, out.stdout + out.stderr + broker.log()
    assert [c[0] for c in fake.calls] == ["transport", "grasp", "transport", "place", "release"]
    assert fake.calls[0][1] == {"target": A, "waypoints": [], "obstacles": []}  # resolved by the broker
    plan_id = out.stdout.split()[1]
    status = json.loads(mp(endpoint, "status", plan_id, "--json").stdout)[0]
    assert (status["status"], status["outcome"], status["task"]) == ("done", "success", "pick_and_place")
    entered = [e["name"] for e in status["events"] if e["kind"] == "entered"]
    assert entered == ["to_object", "grasp", "carry", "put_down", "let_go"]
    listed = mp(endpoint, "plans")
    assert plan_id in listed.stdout and "done" in listed.stdout


def test_bad_plans_are_refused_with_every_error_and_the_broker_keeps_serving(cell, tmp_path):
    endpoint, _, fake, broker, _ = cell
    missing = mp(endpoint, "submit", "plans/pick_and_place.yaml", "--embodiment", "torso/right")
    assert missing.returncode == 1
    assert "missing input 'object_approach' (pose)" in missing.stdout
    assert "missing input 'place_approach' (pose)" in missing.stdout
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "task: bad\noutcomes: [success]\nnodes:\n  - id: a\n    primitive: grab\n    on: {default: success}\n"
    )
    out = mp(endpoint, "submit", str(bad), "--embodiment", "torso/right")
    assert out.returncode == 1 and "node a:primitive: unknown primitive 'grab'" in out.stdout
    nowhere = mp(endpoint, "submit", "plans/pick_and_place.yaml", "--embodiment", "torso/middle", *INPUTS)
    assert nowhere.returncode == 1 and "torso/middle" in nowhere.stdout
    assert fake.calls == []  # nothing ran
    assert broker.proc.poll() is None
    good = mp(
        endpoint, "submit", "plans/pick_and_place.yaml", "--embodiment", "torso/right", *INPUTS, "--wait"
    )
    assert good.returncode == 0, good.stdout + good.stderr


def test_one_plan_per_arm_and_cancel_preempts_the_running_primitive(cell):
    endpoint, _, fake, broker, _ = cell
    fake.script["grasp"] = deque([("success", 30.0)])  # a long grasp
    first = mp(endpoint, "submit", "plans/pick_and_place.yaml", "--embodiment", "torso/right", *INPUTS)
    plan_id = first.stdout.split()[1]
    wait_calls(fake, 2)
    second = mp(endpoint, "submit", "plans/pick_and_place.yaml", "--embodiment", "torso/right", *INPUTS)
    assert second.returncode == 1 and f"torso/right is busy: plan {plan_id} runs on it" in second.stdout
    assert mp(endpoint, "cancel", plan_id).returncode == 0
    deadline = time.monotonic() + 20
    while True:
        st = json.loads(mp(endpoint, "status", plan_id, "--json").stdout)[0]
        if st["status"] != "running":
            break
        assert time.monotonic() < deadline, st
        time.sleep(0.2)
    assert (st["status"], st["outcome"]) == ("done", "preempted"), st
    assert [c[0] for c in fake.calls] == ["transport", "grasp"]  # nothing after the cancelled grasp
    again = mp(endpoint, "cancel", plan_id)
    assert again.returncode == 1 and "is not running (done)" in again.stdout


def _kill_mid_grasp(cell, grasp_s: float) -> tuple[str, str]:
    """A finished plan, then one whose grasp takes ``grasp_s``: the broker killed (-9) during that grasp."""
    endpoint, session, fake, broker, tmp_path = cell
    done = mp(
        endpoint, "submit", "plans/pick_and_place.yaml", "--embodiment", "torso/right", *INPUTS, "--wait"
    )
    done_id = done.stdout.split()[1]
    fake.script["grasp"] = deque([("success", grasp_s)])
    started = mp(endpoint, "submit", "plans/pick_and_place.yaml", "--embodiment", "torso/right", *INPUTS)
    plan_id = started.stdout.split()[1]
    wait_calls(fake, 7)  # 5 of the first plan, then transport and grasp of this one
    os.kill(broker.proc.pid, signal.SIGKILL)
    broker.proc.wait()
    return done_id, plan_id


def _plans_after(endpoint: str, plan_id: str, timeout_s: float = 60.0) -> dict[str, dict]:
    """Every plan by id, once ``plan_id`` is no longer running."""
    deadline = time.monotonic() + timeout_s
    while True:
        plans = {p["id"]: p for p in json.loads(mp(endpoint, "plans", "--json").stdout)}
        if plans[plan_id]["status"] != "running" or time.monotonic() > deadline:
            return plans
        time.sleep(0.3)


def test_a_broker_killed_mid_primitive_resumes_the_plan_by_waiting_for_that_execution(cell):
    endpoint, session, fake, _, tmp_path = cell
    done_id, plan_id = _kill_mid_grasp(cell, grasp_s=6.0)
    restarted = Service("services.broker", ["--db", str(tmp_path / "plans.sqlite")], endpoint, CELL, tmp_path)
    try:
        assert wait_alive(session, keys.alive(CELL, "broker"), 30), restarted.log()
        plans = _plans_after(endpoint, plan_id)
        assert plans[done_id]["status"] == "done" and plans[done_id]["outcome"] == "success"
        resumed = plans[plan_id]
        assert (resumed["status"], resumed["outcome"]) == ("done", "success"), resumed
        kinds = [(e["kind"], e["name"]) for e in resumed["events"]]
        assert ("resumed", "resumed") in kinds, kinds
        entered = [name for kind, name in kinds if kind == "entered"]
        assert entered == ["to_object", "grasp", "carry", "put_down", "let_go"], entered
        # the grasp under way was waited for, not sent again
        assert [p for p, _ in fake.calls[5:]] == ["transport", "grasp", "transport", "place", "release"]
    finally:
        assert restarted.stop() == 0, restarted.log()


def test_a_plan_whose_execution_the_executor_forgot_is_marked_interrupted_and_not_rerun(cell):
    endpoint, session, fake, _, tmp_path = cell
    done_id, plan_id = _kill_mid_grasp(cell, grasp_s=30.0)
    fake.executions.clear()  # the executor restarted too: it knows nothing of the grasp
    restarted = Service("services.broker", ["--db", str(tmp_path / "plans.sqlite")], endpoint, CELL, tmp_path)
    try:
        assert wait_alive(session, keys.alive(CELL, "broker"), 30), restarted.log()
        plans = _plans_after(endpoint, plan_id)
        assert plans[done_id]["status"] == "done"
        cut = plans[plan_id]
        assert cut["status"] == "interrupted", cut
        assert "stood at pick_and_place/grasp" in cut["message"]
        assert "has no record of execution" in cut["message"]
        assert [e["name"] for e in cut["events"] if e["kind"] == "entered"] == ["to_object", "grasp"]
        assert len(fake.calls) == 7  # nothing was run again
    finally:
        assert restarted.stop() == 0, restarted.log()


def test_an_executor_lost_mid_primitive_ends_the_plan_naming_it(cell):
    endpoint, _, fake, broker, _ = cell
    fake.script["grasp"] = deque([("success", 60.0)])  # it never answers: the executor dies first
    started = mp(endpoint, "submit", "plans/pick_and_place.yaml", "--embodiment", "torso/right", *INPUTS)
    plan_id = started.stdout.split()[1]
    wait_calls(fake, 2)
    t0 = time.monotonic()
    fake.token.undeclare()  # what the router sees when the executor process dies
    while True:
        st = json.loads(mp(endpoint, "status", plan_id, "--json").stdout)[0]
        if st["status"] != "running":
            break
        assert time.monotonic() - t0 < 20, st
        time.sleep(0.2)
    assert (st["status"], st["outcome"]) == ("done", "failure"), st
    lost = [e for e in st["events"] if e["kind"] == "event" and e["name"] == "failure"]
    assert (
        lost
        and "executor-right was lost (its liveliness token went away) while it ran grasp" in lost[0]["detail"]
    )
    assert time.monotonic() - t0 < 20  # detected from the token, not after the 600 s wall timeout


TWO_ARMS = """
task: hand_over
roles: {holder: {doc: holds the bottle}, turner: {doc: turns its cap}}
inputs: {p: {type: pose}}
outcomes: [success, failure]
nodes:
  - {id: hold, primitive: grasp, role: holder, on: {success: turn, default: failure}}
  - {id: turn, primitive: unscrew, role: turner, on: {success: away, default: failure}}
  - id: away
    primitive: transport
    role: holder
    params: {target: $inputs.p}
    on: {success: success, default: failure}
"""


def test_a_plan_with_two_roles_runs_each_node_on_its_embodiment(cell):
    endpoint, session, right, broker, tmp_path = cell
    left = FakeExecutor(session, "left")
    try:
        path = tmp_path / "hand_over.yaml"
        path.write_text(TWO_ARMS)
        inputs = ["--input", f"p={json.dumps(A)}"]
        unbound = mp(endpoint, "submit", str(path), "--embodiment", "holder=torso/left", *inputs)
        assert unbound.returncode != 0 and "roles.turner: role 'turner' is not bound" in unbound.stdout
        hold = threading.Event()  # the grasp runs until the busy submit is answered (a loaded machine's
        left.script["grasp"] = deque([("success", hold)])  # CLI start outlasted a 2 s grasp, 44 min suite)
        started = mp(endpoint, "submit", str(path), "--embodiment", "holder=torso/left",
                     "--embodiment", "turner=torso/right", *inputs)
        assert started.returncode == 0, started.stdout + started.stderr
        plan_id = started.stdout.split()[1]
        busy = mp(endpoint, "submit", "plans/pick_and_place.yaml", "--embodiment", "torso/left", *INPUTS)
        assert busy.returncode != 0 and f"torso/left is busy: plan {plan_id}" in busy.stdout
        hold.set()
        plans = _plans_after(endpoint, plan_id)
        assert (plans[plan_id]["status"], plans[plan_id]["outcome"]) == ("done", "success"), plans[plan_id]
        assert plans[plan_id]["embodiment"] == "holder=torso/left,turner=torso/right"
        assert [p for p, _ in left.calls] == ["grasp", "transport"]
        assert [p for p, _ in right.calls] == ["unscrew"]
        assert left.calls[1][1]["target"] == A
    finally:
        left.close()


def test_empty_box_loops_until_the_perceptual_primitive_reports_none_left(cell):
    endpoint, _, fake, _, _ = cell
    found = [("found", 0.0, {"approach": [x, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0], "approach_waypoints": [],
                             "carry_waypoints": [], "count": 3, "preshape": "default"})
             for x in (0.40, 0.45, 0.55)]
    fake.script["approach_vector"] = deque([*found, ("none_left", 0.0)])
    inputs = ["--input", "box_min=[0.3,-0.15,0.75]", "--input", "box_max=[0.6,0.15,0.9]",
              "--input", f"place_approach={json.dumps(B)}", "--input", f"park={json.dumps(B)}"]
    done = mp(endpoint, "submit", "plans/empty_box.yaml", "--embodiment", "torso/right", *inputs, "--wait")
    assert done.returncode == 0, done.stdout + done.stderr
    plan_id = done.stdout.split()[1]
    st = json.loads(mp(endpoint, "status", plan_id, "--json").stdout)[0]
    assert (st["status"], st["outcome"]) == ("done", "success"), st
    calls = [p for p, _ in fake.calls]
    assert calls == ["approach_vector", *["transport", "grasp", "transport", "place", "release",
                                          "approach_vector"] * 3]
    grasped_at = [q["target"][0] for p, q in fake.calls if p == "transport" and q["target"] != B]
    assert grasped_at == [0.40, 0.45, 0.55]
    looks = [e for e in st["events"] if e["kind"] == "entered" and e["name"] == "look"]
    assert len(looks) == 4


def test_a_plan_needing_a_primitive_the_embodiment_cannot_have_is_refused_with_the_reason(cell):
    endpoint, session, _, _, tmp_path = cell
    panda = FakeExecutor(session, "arm", "panda/arm")
    try:
        path = tmp_path / "hand_over.yaml"
        path.write_text(TWO_ARMS)
        out = mp(endpoint, "submit", str(path), "--embodiment", "holder=torso/right",
                 "--embodiment", "turner=panda/arm", "--input", f"p={json.dumps(A)}")
        assert out.returncode != 0
        assert ("panda/arm cannot run ['unscrew'] (role 'turner')" in out.stdout
                and "[panda/arm: unscrew: needs a hand kind in ['barrett', 'sdh2'], this embodiment has "
                    "'parallel']" in out.stdout), out.stdout
        assert panda.calls == []
    finally:
        panda.close()
