"""The executor service over real Zenoh: sim, arm, hand and executor as subprocesses, lockstep clock.

``mp run explore`` ends in contact with the table; a cancel stops the arm within 20 ms of sim
time with the outcome ``preempted``; an unknown primitive, an out-of-range parameter, a
malformed request and a busy arm are refused with reasons that name the problem; ``mp
primitives`` lists the vocabulary.
"""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from common import codec, keys
from common.messages import (
    ArmState,
    CancelReply,
    CancelRequest,
    DetectReply,
    DetectRequest,
    ExecutionQuery,
    ExecutionStatus,
    ObjectCluster,
    PrimitiveFeedback,
    PrimitiveResult,
    RunReply,
    RunRequest,
    TwistCommand,
    Vocabulary,
)
from common.service import Bus
from common.service import reply as send_reply
from services.executor import vocabulary
from services.executor.cli import run_primitive
from services.executor.service import LINGER_S
from tests.zenoh_helpers import ROOT, Service, peer, router, wait_alive

CELL = "exec"
SIDE = "right"
EMBODIMENT = "torso/right"
CANCEL_STOP_S = 0.020  # sim seconds from the cancel to a zero twist and a stopped hand
STOP_PROGRESS_TOL_M = 1e-4  # the hand gains no more than this along the move once stopped
SETTLE_TOL_M = 3e-3  # the arm servo's settling after a stop stays within this
TABLE_Z_M = 0.75
FINGER_REACH_M = 0.18  # the palm is at most this far above the table when the fingertips touch it
#: Near the table: explore then takes a few sim seconds, not tens.
APPROACH = [0.6, -0.35, 0.93, 0.0, 1.0, 0.0, 0.0]


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    """Router, lockstep sim with the right arm and hand, and the right executor; torn down with SIGINT."""
    logs = tmp_path_factory.mktemp("exec_logs")
    with router() as endpoint, peer(endpoint) as session:
        services = [
            Service("services.sim", ["--clock", "lockstep", "--wait-members", "2", "--scenario", "empty"],
                    endpoint, CELL, logs),
            Service("services.arm", ["--side", SIDE, "--clock", "lockstep"], endpoint, CELL, logs),
            Service("services.hand", ["--side", SIDE, "--clock", "lockstep"], endpoint, CELL, logs),
            Service("services.executor", ["--embodiment", EMBODIMENT], endpoint, CELL, logs),
        ]
        try:
            for svc, name in zip(services[1:], ("arm-right", "hand-right", "executor-right"), strict=True):
                assert wait_alive(session, keys.alive(CELL, name), 60), svc.log()
            assert wait_alive(session, keys.vocabulary_token(CELL, SIDE), 10)
            yield endpoint, session, services
        finally:
            codes = [svc.stop() for svc in reversed(services)]
        assert codes[0] == 0, services[-1].log()  # the executor stopped cleanly on SIGINT
        # the executor kept up with the drivers' lockstep barriers: it acked every tick it took part in
        for svc in services[1:3]:
            assert "executor-right" not in "".join(
                line for line in svc.log().splitlines(keepends=True) if "no ack" in line), svc.log()


class Follow:
    """Collects an executor's feedback and results and the arm's states and twist commands."""

    def __init__(self, session):
        bus = Bus(session)
        self.results: queue.Queue[PrimitiveResult] = queue.Queue()
        self.feedback: list[PrimitiveFeedback] = []
        self.states: dict[int, ArmState] = {}
        self.twists: list[TwistCommand] = []
        self.lock = threading.Lock()
        self.subs = [
            bus.subscribe(keys.executor_result(CELL, SIDE), PrimitiveResult,
                          lambda m, _k: self.results.put(m)),
            bus.subscribe(keys.executor_feedback(CELL, SIDE), PrimitiveFeedback, self._fb),
            bus.subscribe(keys.arm_state(CELL, SIDE), ArmState, self._state),
            bus.subscribe(keys.arm_cmd(CELL, SIDE, "twist"), TwistCommand, self._twist),
        ]

    def _fb(self, m, _k):
        with self.lock:
            self.feedback.append(m)

    def _state(self, m, _k):
        with self.lock:
            self.states[m.stamp_ns] = m

    def _twist(self, m, _k):
        with self.lock:
            self.twists.append(m)

    def close(self):
        for s in self.subs:
            s.undeclare()


def run_request(bus: Bus, primitive: str, **params) -> RunReply:
    request = RunRequest(primitive=primitive, params_json=json.dumps(params))
    return bus.query(keys.executor_run(CELL, SIDE), request, RunReply, timeout_s=10.0)


def execution(bus: Bus, execution_id: str) -> ExecutionStatus:
    return bus.query(keys.executor_execution(CELL, SIDE), ExecutionQuery(execution_id=execution_id),
                     ExecutionStatus)


def mp(endpoint: str, *args: str, timeout_s: float = 240.0) -> subprocess.CompletedProcess:
    env = {**os.environ, "MP_CONNECT": endpoint, "MP_CELL": CELL}
    return subprocess.run([sys.executable, "-m", "common.cli", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout_s)


def test_vocabulary_registers_what_imports_and_skips_the_rest():
    """No bus: a module that does not import is skipped with its reason; both hands get the basic four."""
    for name, kind in (("torso/right", "barrett"), ("torso/left", "sdh2")):
        voc = vocabulary.build(vocabulary.embodiment_for(name), modules=("basic", "no_such_module"))
        assert voc.modules == ("basic",) and voc.embodiment.hand_kind == kind
        assert len(voc.skipped) == 1 and voc.skipped[0].startswith("no_such_module: ModuleNotFoundError")
        doc = {e["name"]: e for e in voc.document()}
        assert set(doc) == {"explore", "place", "release", "slide"}
        slide = doc["slide"]
        assert slide["implementation"] == "slide_force_band" and not slide["perceptual"]
        assert {"name", "type", "unit", "default", "min", "max", "choices", "doc"} <= set(slide["params"][0])
        assert {p["name"] for p in slide["common_params"]} == {"approach", "timeout_s"}
        json.dumps(doc)  # the document travels as JSON
    with pytest.raises(ValueError, match="unknown embodiment 'torso/middle'"):
        vocabulary.embodiment_for("torso/middle")


def test_mp_primitives_lists_the_vocabulary(cell):
    endpoint, session, _ = cell
    out = mp(endpoint, "primitives", "--json", timeout_s=60)
    assert out.returncode == 0, out.stderr
    (voc,) = json.loads(out.stdout)
    assert voc["embodiment"] == EMBODIMENT and voc["hand_kind"] == "barrett"
    assert "basic" in voc["modules"]
    entries = {e["name"]: e for e in voc["document"]}
    assert {"explore", "place", "release", "slide"} <= set(entries)
    place = {p["name"]: p for p in entries["place"]["params"]}
    assert place["force_threshold_n"]["default"] == 5.0 and place["force_threshold_n"]["unit"] == "N"
    assert "contact" in entries["explore"]["events"] and "wrist_ft" in entries["place"]["requires"]
    bus = Bus(session)
    typed = bus.query(keys.executor_vocabulary(CELL, SIDE), None, Vocabulary)
    assert typed.embodiment == EMBODIMENT
    text = mp(endpoint, "primitives", "--embodiment", EMBODIMENT, timeout_s=60)
    assert text.returncode == 0, text.stderr
    assert "torso/right (barrett hand)" in text.stdout and "place  <- place_force_guarded" in text.stdout
    assert "force_threshold_n = 5.0 N [0.2, 50.0]" in text.stdout
    bad = mp(endpoint, "primitives", "--embodiment", "torso/middle", timeout_s=60)
    assert bad.returncode == 2 and "not one of torso/right, torso/left" in bad.stderr


@pytest.mark.slow  # ~34 s of wall time here: `make test` kept under 15 min
def test_mp_run_explore_ends_in_contact(cell):
    endpoint, session, _ = cell
    out = mp(endpoint, "run", "explore", "--embodiment", EMBODIMENT,
             "--param", f"approach={json.dumps(APPROACH)}", "--param", "velocity_m_s=0.01",
             "--param", "direction=[0,0,-1]", "--timeout", "30", "--json")
    assert out.returncode == 0, out.stdout + out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["event"] == "contact" and result["primitive"] == "explore"
    assert result["outputs"]["sensor"] == "wrist" or result["outputs"]["sensor"].startswith("tactile:")
    z = result["outputs"]["contact_pose"][2]
    assert TABLE_Z_M < z < TABLE_Z_M + FINGER_REACH_M
    assert result["measurements"]["distance_m"] > 0.005 and result["duration_s"] > 0
    # the human-readable form prints feedback lines and the event
    out = mp(endpoint, "run", "explore", "--embodiment", EMBODIMENT, "--param", "direction=[0,0,1]",
             "--param", "max_distance_m=0.01", "--param", "velocity_m_s=0.01", "--param", "tare=false")
    assert out.returncode == 1, out.stdout + out.stderr  # no_contact is not a success
    assert "event: no_contact" in out.stdout and "explore moving" in out.stdout


def test_cancel_stops_the_arm_at_once_and_reports_preempted(cell):
    _, session, _ = cell
    bus = Bus(session)
    follow = Follow(session)
    try:
        reply = run_request(bus, "explore", direction=[0, 0, 1], velocity_m_s=0.02, max_distance_m=0.15,
                            timeout_s=60.0)
        assert reply.accepted, reply.reason
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # until it has been moving for a while
            with follow.lock:
                if any(f.phase == "moving" and f.measurements.get("distance_m", 0) > 0.01
                       for f in follow.feedback):
                    break
            time.sleep(0.02)
        else:
            pytest.fail("explore never got moving")
        assert execution(bus, reply.execution_id).state == "running"
        cancelled = bus.query(keys.executor_cancel(CELL, SIDE),
                              CancelRequest(execution_id=reply.execution_id), CancelReply)
        assert cancelled.ok, cancelled.message
        result = follow.results.get(timeout=30)
        assert result.event == "preempted" and result.execution_id == reply.execution_id
        # the executor keeps the result for whoever asks later (a restarted broker)
        kept = execution(bus, reply.execution_id)
        assert (kept.state, kept.result) == ("done", result)
        assert execution(bus, "no-such-run").state == "unknown"
        assert result.stamp_ns - cancelled.stamp_ns <= CANCEL_STOP_S * 1e9
        time.sleep(LINGER_S + 0.5)  # the cell kept the result's tick for a next run first
        with follow.lock:
            zero = [t for t in follow.twists if t.stamp_ns >= cancelled.stamp_ns and not any(t.twist)]
            states = dict(follow.states)
        assert zero and zero[0].stamp_ns - cancelled.stamp_ns <= CANCEL_STOP_S * 1e9
        stamps = sorted(s for s in states if s >= cancelled.stamp_ns + CANCEL_STOP_S * 1e9)
        assert len(stamps) > 5
        # no further progress along the move (+z) from 20 ms after the cancel: the arm's servo only
        # settles (its own dynamics: a sag of about a millimetre over the next 50 ms)
        z_stop = states[stamps[0]].ee_pose[2]
        assert max(states[s].ee_pose[2] for s in stamps) - z_stop < STOP_PROGRESS_TOL_M
        assert min(states[s].ee_pose[2] for s in stamps) > z_stop - SETTLE_TOL_M
        before = [states[s] for s in sorted(states) if s <= cancelled.stamp_ns][-10:]
        span_s = (before[-1].stamp_ns - before[0].stamp_ns) * 1e-9
        rise_m_s = (before[-1].ee_pose[2] - before[0].ee_pose[2]) / span_s
        assert rise_m_s > 0.5 * 0.02  # it was moving up at (about) the commanded 20 mm/s until the cancel
    finally:
        follow.close()


def test_bad_requests_are_refused_with_reasons(cell):
    _, session, _ = cell
    bus = Bus(session)
    r = run_request(bus, "fly")
    assert not r.accepted and "unknown primitive 'fly'" in r.reason and "explore" in r.reason
    r = run_request(bus, "place", velocity_m_s=3.0)
    assert not r.accepted and "velocity_m_s = 3.0 m/s is out of range" in r.reason
    r = run_request(bus, "place", speed=1.0)
    assert not r.accepted and "unknown parameter(s) ['speed']" in r.reason
    r = bus.query(keys.executor_run(CELL, SIDE), RunRequest(primitive="place", params_json="[1, 2"), RunReply)
    assert not r.accepted and "params_json is not JSON" in r.reason
    for reply in session.get(keys.executor_run(CELL, SIDE), payload=b"{not json", timeout=10.0):
        garbled = codec.decode(reply.ok.payload, RunReply)
        assert not garbled.accepted and "malformed run request" in garbled.reason
    nothing = bus.query(keys.executor_cancel(CELL, SIDE), CancelRequest(), CancelReply)
    assert not nothing.ok and "nothing is running" in nothing.message
    follow = Follow(session)
    try:
        first = run_request(bus, "explore", direction=[0, 0, 1], velocity_m_s=0.005, max_distance_m=0.05,
                            timeout_s=30.0)
        assert first.accepted, first.reason
        busy = run_request(bus, "place")
        assert not busy.accepted and "busy" in busy.reason and first.execution_id in busy.reason
        assert bus.query(keys.executor_cancel(CELL, SIDE), CancelRequest(), CancelReply).ok
        assert follow.results.get(timeout=30).event == "preempted"
    finally:
        follow.close()


def test_the_arm_is_free_for_the_next_primitive_as_soon_as_a_result_is_heard(cell):
    """A client that sends the next primitive the moment it hears a result is never refused as busy: the
    executor frees the arm before it publishes the result (a run of the experiment harness was refused so)."""
    _, session, _ = cell
    bus = Bus(session)
    follow = Follow(session)
    try:
        for _ in range(5):
            r = run_request(bus, "release", timeout_s=5.0)
            assert r.accepted, r.reason
            done = follow.results.get(timeout=60)
            nxt = run_request(bus, "release", timeout_s=5.0)  # at once, on hearing the result
            assert done.execution_id == r.execution_id and nxt.accepted, nxt.reason
            assert follow.results.get(timeout=60).execution_id == nxt.execution_id
    finally:
        follow.close()


#: One object on the table, seen from above: what the scripted perception answers.
FOUND = DetectReply(stamp_ns=1, n_points=900, clusters=(ObjectCluster(
    centroid=(0.5, -0.2, 0.79), axes=tuple(np.eye(3).ravel().tolist()), extent=(0.06, 0.06, 0.07),
    top_z=0.82, n_points=900, approaches=((0.5, -0.2, 0.82, 0.0, 1.0, 0.0, 0.0),)),))  # top: hand z down


def detect_with_scripted_perception(session, answer) -> PrimitiveResult | None:
    """``detect_objects`` on the real executor, a queryable of this process (``answer(query)``) as
    perception."""
    fake = session.declare_queryable(keys.perception_detect(CELL), answer)
    try:
        _, result = run_primitive(session, CELL, SIDE, "detect_objects", {"pick": "largest"}, 120.0)
    finally:
        fake.undeclare()
    return result


def test_a_perceptual_primitive_asks_perception_over_the_bus_and_fails_named_without_it(cell):
    """A scripted perception neighbour (in this test process) answers the real executor's detect_objects."""
    _, session, _ = cell
    asked = []

    def answer(query) -> None:
        asked.append(codec.decode(query.payload, DetectRequest))
        send_reply(query, FOUND)

    result = detect_with_scripted_perception(session, answer)
    assert result is not None and result.event == "found", result
    approach = json.loads(result.outputs_json)["approach"]
    assert approach[:2] == pytest.approx([0.5, -0.2]) and approach[2] > 0.82 + 0.1  # the Barrett's fingers
    assert asked and asked[0].bounds_min[2] < TABLE_Z_M
    _, result = run_primitive(session, CELL, SIDE, "detect_objects", {"query_timeout_s": 1.0}, 120.0)
    assert result is not None and result.event == "failure"
    assert "perception did not answer" in result.message and keys.perception_detect(CELL) in result.message


ANSWER_DELAY_S = 0.5  # wall seconds the scripted perception takes to answer


def test_in_lockstep_a_slow_query_takes_a_tick_of_sim_time_not_its_wall_time(cell):
    """The executor holds the tick while the query is open, so the cell waits: the sim time the primitive
    takes does not depend on how long perception took (a trial repeats tick for tick)."""
    _, session, _ = cell

    def answer(query) -> None:
        time.sleep(ANSWER_DELAY_S)  # a zenoh callback thread: the reply goes when it returns
        send_reply(query, FOUND)

    result = detect_with_scripted_perception(session, answer)
    assert result is not None and result.event == "found", result
    # free-running, the 0.5 s wall would be hundreds of 4 ms ticks; held, the answer is in by the next one
    assert result.ticks <= 3, f"{result.ticks} ticks ({result.duration_s:.3f} s sim) for one query"


def test_in_lockstep_the_next_run_starts_at_the_tick_after_the_last_result(cell):
    """A run sent on hearing a result starts at the next tick: the cell kept the result's tick for it, so
    a plan's nodes follow each other at the same ticks whatever the wall time between them."""
    _, session, _ = cell
    for _ in range(3):
        _, first = run_primitive(session, CELL, SIDE, "release", {"timeout_s": 5.0}, 60.0)
        time.sleep(0.1)  # slow to send the next one, as a loaded machine is (within LINGER_S)
        _, second = run_primitive(session, CELL, SIDE, "release", {"timeout_s": 5.0}, 60.0)
        assert first is not None and second is not None
        # the second's first tick is the one after the first's last: its duration counts from there
        assert second.tick - second.ticks == first.tick + 1, (first, second)
