"""``python -m services.sim`` as a subprocess over a real Zenoh router.

Most tests run the small fixture cell (fast to load); one runs the real torso.  In lockstep a
:class:`LockstepMember` of the test gates the ticks, like a driver.
"""

from __future__ import annotations

import json
import queue
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from common import codec, keys
from common.clock import LockstepMember
from common.messages import (
    ArmHwCommand,
    ArmHwState,
    CameraRequest,
    CameraSnapshot,
    ClockTick,
    HandHwState,
    ResetReply,
    ResetRequest,
    SimEvent,
    SimInfo,
    TruthState,
)
from common.service import Bus
from tests.zenoh_helpers import Service, peer, router, wait_alive

FIXTURE = str(Path(__file__).resolve().parent / "fixtures" / "mini_cell.xml")
PERIOD_NS = 2_000_000
JOINT_TOL_RAD = 2e-3  # joint vs. qd * t after a lockstep move (servo transient)
START_TIMEOUT_S = 30.0  # a subprocess importing MuJoCo and Zenoh on a loaded machine
WAIT_S = 10.0
STREAM_HZ = 2.0  # of sim time


class Inbox:
    """Typed messages of one key, kept in arrival order."""

    def __init__(self, session, key: str, cls):
        self.q: queue.Queue = queue.Queue()
        self.sub = Bus(session).subscribe(key, cls, lambda m, _k: self.q.put(m))

    def get(self, timeout_s: float = WAIT_S, where=lambda m: True):
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("no matching message")
            try:
                msg = self.q.get(timeout=left)
            except queue.Empty:
                raise TimeoutError("no matching message") from None
            if where(msg):
                return msg

    def drain(self) -> list:
        out = []
        while not self.q.empty():
            out.append(self.q.get_nowait())
        return out


@pytest.fixture(scope="module")
def bus_endpoint():
    with router() as endpoint:
        yield endpoint


@pytest.fixture(scope="module")
def client(bus_endpoint):
    with peer(bus_endpoint) as s:
        yield s


def log_of(svc: Service) -> str:
    """The service's output (also after ``stop()``, which closes the helper's own handle)."""
    return svc.log_path.read_text(errors="replace")


def start_sim(endpoint: str, tmp_path: Path, cell: str, *args: str) -> Service:
    return Service("services.sim", ["--cell-model", FIXTURE, *args], endpoint, cell, tmp_path)


@pytest.fixture(scope="module")
def realtime_sim(bus_endpoint, client, tmp_path_factory):
    """One realtime sim on the fixture cell, shared by the tests that only observe or query it."""
    svc = start_sim(bus_endpoint, tmp_path_factory.mktemp("sim"), "rt", "--truth-every", "5",
                    "--camera-stream-hz", str(STREAM_HZ))
    try:
        assert wait_alive(client, keys.alive("rt", "sim"), START_TIMEOUT_S), log_of(svc)
        yield svc
    finally:
        assert svc.stop() == 0, log_of(svc)


# ------------------------------------------------------------------ realtime


def test_clock_then_states_every_tick(realtime_sim, client):
    ticks = Inbox(client, keys.clock("rt"), ClockTick)
    arms = Inbox(client, keys.hw_arm_state("rt", "right"), ArmHwState)
    hands = Inbox(client, keys.hw_hand_state("rt", "right"), HandHwState)
    first = ticks.get()
    later = [ticks.get() for _ in range(20)]
    assert [t.tick for t in later] == list(range(first.tick + 1, first.tick + 21))
    assert all(t.stamp_ns == t.tick * PERIOD_NS and t.mode == "realtime" for t in later)
    arm = arms.get(where=lambda s: s.tick > first.tick)
    assert arm.stamp_ns == arm.tick * PERIOD_NS and len(arm.q) == 7 and arm.side == "right"
    hand = hands.get(where=lambda s: s.tick > first.tick)
    assert hand.pad_names == ("f1", "f2") and hand.pad_shapes == ((3, 4), (3, 4))
    for inbox in (ticks, arms, hands):
        inbox.sub.undeclare()


def test_info_queryable(realtime_sim, client):
    info = Bus(client).query(keys.sim_info("rt"), None, SimInfo)
    assert (info.cell, info.mode, info.period_ns) == ("rt", "realtime", PERIOD_NS)
    assert info.physics_dt_ns == 1_000_000
    assert info.arms == ("right",) and info.hands == ("right",) and info.cameras == ("head_rgbd",)


def test_camera_snapshot_queryable(realtime_sim, client):
    snap = Bus(client).query(keys.camera_snapshot("rt", "head_rgbd"), CameraRequest(), CameraSnapshot, 20)
    depth = np.frombuffer(snap.depth, np.float32).reshape(snap.height, snap.width)
    assert (snap.width, snap.height) == (320, 240) and len(snap.rgb) == 320 * 240 * 3
    assert snap.renderer in ("egl", "osmesa", "raycast") and (depth > 0).mean() > 0.9
    only_depth = Bus(client).query(keys.camera_snapshot("rt", "head_rgbd"), CameraRequest(rgb=False),
                                   CameraSnapshot, 20)
    assert only_depth.rgb == b"" and len(only_depth.depth) == 4 * 320 * 240


def test_camera_stream_at_its_rate_of_sim_time(realtime_sim, client):
    frames = Inbox(client, keys.camera_stream("rt", "head_rgbd"), CameraSnapshot)
    a, b = frames.get(), frames.get()
    gap = b.stamp_ns - a.stamp_ns  # a whole number of stream periods (a frame is dropped while one draws)
    assert gap > 0 and gap % round(1e9 / STREAM_HZ) == 0
    assert len(b.depth) == 4 * b.width * b.height
    frames.sub.undeclare()


def test_truth_only_under_the_truth_key(realtime_sim, client):
    truth = Inbox(client, keys.truth("rt", "state"), TruthState)
    a, b = truth.get(), truth.get()
    assert "obj_cube" in [o.name for o in a.objects]
    assert b.stamp_ns - a.stamp_ns == 5 * PERIOD_NS
    truth.sub.undeclare()


def test_bad_commands_are_refused_with_an_event_and_the_sim_runs_on(realtime_sim, client):
    events = Inbox(client, keys.sim_event("rt"), SimEvent)
    ticks = Inbox(client, keys.clock("rt"), ClockTick)
    key = keys.hw_arm_cmd("rt", "right")
    nan = json.dumps({"stamp_ns": 0, "tick": 0, "side": "right", "qd": [0, 0, float("nan"), 0, 0, 0, 0]})
    client.put(key, nan.encode())
    client.put(key, b"{not json")
    client.put(key, codec.encode(ArmHwCommand(0, 0, "right", (0.1,) * 3)))
    client.put(key, codec.encode(ArmHwCommand(0, 0, "left", (0.0,) * 7)))
    bad = [events.get(where=lambda e: e.kind == "bad_command") for _ in range(4)]
    text = " | ".join(e.message for e in bad)
    assert "not finite" in text or "NaN" in text, text
    assert "not JSON" in text, text
    assert "3 values, expected 7" in text, text
    assert "side 'left'" in text, text
    before = ticks.get().tick
    assert ticks.get(where=lambda t: t.tick >= before + 10)
    assert realtime_sim.proc.poll() is None
    events.sub.undeclare()
    ticks.sub.undeclare()


def test_reset_queryable(realtime_sim, client):
    events = Inbox(client, keys.sim_event("rt"), SimEvent)
    bus = Bus(client)
    bad = bus.query(keys.sim_reset("rt"), ResetRequest(scenario="no_such_scenario"), ResetReply)
    assert not bad.ok and "no_such_scenario" in bad.error and "empty" in bad.error
    good = bus.query(keys.sim_reset("rt"), ResetRequest(scenario="empty", seed=3), ResetReply)
    assert good.ok and good.error == "" and good.seed == 3
    assert events.get(where=lambda e: e.kind == "reset")
    assert bus.query(keys.sim_info("rt"), None, SimInfo).seed == 3
    # a scenario drawn on the fixture's table: its object is in the truth
    drawn = bus.query(keys.sim_reset("rt"), ResetRequest(scenario="grasp_cylinder", seed=1), ResetReply)
    assert drawn.ok, drawn.error
    truth = Inbox(client, keys.truth("rt", "state"), TruthState)
    names = truth.get(where=lambda t: t.stamp_ns >= drawn.stamp_ns).objects
    assert "obj_cylinder" in [o.name for o in names]
    truth.sub.undeclare()
    # the clock goes on across the reset
    ticks = Inbox(client, keys.clock("rt"), ClockTick)
    assert ticks.get().stamp_ns >= good.stamp_ns
    malformed = client.get(keys.sim_reset("rt"), payload=b"[]", timeout=WAIT_S)
    reply = next(iter(malformed))
    assert not codec.decode(reply.ok.payload, ResetReply).ok
    events.sub.undeclare()
    ticks.sub.undeclare()


# ------------------------------------------------------------------ lockstep


class LockstepDriver:
    """A lockstep member that, per tick, optionally sends an arm command, then acks (like a driver)."""

    def __init__(self, session, cell: str, name: str = "tester"):
        self.session, self.cell = session, cell
        self.ticks = Inbox(session, keys.clock(cell), ClockTick)
        self.states = Inbox(session, keys.hw_arm_state(cell, "right"), ArmHwState)
        self.bus = Bus(session)
        # last: the sim starts ticking when it sees the member, by then the inboxes listen
        self.member = LockstepMember(session, cell, keys.SIM_SCOPE, name)

    def step(self, qd=None) -> ClockTick:
        tick = self.ticks.get()
        if qd is not None:
            self.bus.put(keys.hw_arm_cmd(self.cell, "right"),
                         ArmHwCommand(stamp_ns=tick.stamp_ns, tick=tick.tick, side="right", qd=tuple(qd)))
        self.member.ack(tick.tick, tick.stamp_ns)
        return tick

    def close(self) -> None:
        self.ticks.sub.undeclare()
        self.states.sub.undeclare()
        self.member.close()


def test_lockstep_member_gates_the_ticks(bus_endpoint, client, tmp_path):
    cell = "ls1"
    events = Inbox(client, keys.sim_event(cell), SimEvent)
    ticks = Inbox(client, keys.clock(cell), ClockTick)
    sim = start_sim(bus_endpoint, tmp_path, cell, "--clock", "lockstep", "--wait-members", "1",
                    "--lockstep-timeout-s", "1.0")
    try:
        assert wait_alive(client, keys.alive(cell, "sim"), START_TIMEOUT_S), log_of(sim)
        with pytest.raises(TimeoutError):  # no member yet: no tick
            ticks.get(timeout_s=1.0)
        drv = LockstepDriver(client, cell)
        for k in range(10):
            assert drv.step().tick == k
        held = drv.ticks.get()  # published, and the member does not ack it
        assert held.tick == 10
        t_held = time.monotonic()
        with pytest.raises(TimeoutError):  # no new tick while a member holds this one
            drv.ticks.get(timeout_s=0.6)
        timeout = events.get(timeout_s=5.0, where=lambda e: e.kind == "lockstep_timeout")
        assert timeout.members == ("tester",)
        assert "tester" in timeout.message and "tick 10" in timeout.message
        assert drv.ticks.get(timeout_s=5.0).tick == 11
        assert time.monotonic() - t_held >= 0.9  # the 1 s timeout, less the delivery of tick 10
        drv.close()
    finally:
        assert sim.stop() == 0, log_of(sim)


def test_lockstep_joint_velocity_command_moves_the_joint(bus_endpoint, client, tmp_path):
    cell = "ls2"
    sim = start_sim(bus_endpoint, tmp_path, cell, "--clock", "lockstep", "--wait-members", "1")
    try:
        assert wait_alive(client, keys.alive(cell, "sim"), START_TIMEOUT_S), log_of(sim)
        # named as the arm's driver: the sim then waits for its command of each tick, as it does for the
        # real driver's (as "tester" a command delivered after its ack was a tick late: 2 of 100 lost, CI)
        drv = LockstepDriver(client, cell, "arm-right")
        qd = np.array([0.2, -0.1, 0.3, 0.2, -0.3, 0.4, 0.5])
        start = drv.states.get()
        t0 = drv.step(qd).tick  # the command of tick t0 acts from t0 to t0 + 1
        n = 100
        for _ in range(n - 1):
            drv.step(qd)
        end = drv.states.get(where=lambda s: s.tick == t0 + n)
        moved = np.array(end.q) - np.array(start.q)
        np.testing.assert_allclose(moved, qd * n * PERIOD_NS * 1e-9, atol=JOINT_TOL_RAD)
        drv.close()
    finally:
        assert sim.stop() == 0, log_of(sim)


def test_a_member_joining_mid_tick_is_not_waited_for_on_the_tick_it_missed(bus_endpoint, client, tmp_path):
    cell = "ls3"
    events = Inbox(client, keys.sim_event(cell), SimEvent)
    sim = start_sim(bus_endpoint, tmp_path, cell, "--clock", "lockstep", "--wait-members", "1",
                    "--lockstep-timeout-s", "1.0")
    try:
        assert wait_alive(client, keys.alive(cell, "sim"), START_TIMEOUT_S), log_of(sim)
        first = LockstepDriver(client, cell, "first")
        first.step()
        held = first.ticks.get()  # published, waiting for "first"
        late = LockstepDriver(client, cell, "late")  # joins now: it never saw tick `held`
        time.sleep(0.3)  # its token reaches the sim while the tick is still open
        first.member.ack(held.tick, held.stamp_ns)
        for _ in range(10):
            a, b = first.step(), late.step()
            assert a.tick == b.tick
        assert a.tick >= held.tick + 10
        timeouts = [e for e in events.drain() if e.kind == "lockstep_timeout"]
        assert not timeouts, timeouts
        first.close()
        late.close()
    finally:
        assert sim.stop() == 0, log_of(sim)


# ------------------------------------------------------------------ the real torso


def test_torso_sim_publishes_both_arms(bus_endpoint, client, tmp_path):
    pytest.importorskip("common.cell")
    cell = "torso1"
    arms = {s: Inbox(client, keys.hw_arm_state(cell, s), ArmHwState) for s in keys.SIDES}
    sim = Service("services.sim", ["--scenario", "empty"], bus_endpoint, cell, tmp_path)
    try:
        assert wait_alive(client, keys.alive(cell, "sim"), START_TIMEOUT_S), log_of(sim)
        info = Bus(client).query(keys.sim_info(cell), None, SimInfo)
        assert info.arms == ("right", "left") and info.model == "torso"
        for side, inbox in arms.items():
            st = inbox.get()
            assert st.side == side and len(st.q) == 7
            # the static hand load on the sensor: finite and about a hand's weight
            assert 1.0 < np.linalg.norm(st.force) < 100.0
    finally:
        assert sim.stop() == 0, log_of(sim)


def test_a_device_state_no_one_took_reaches_a_subscriber_that_comes_later(bus_endpoint, client, tmp_path):
    """The sim builds a device's state only for its lockstep driver or a subscriber: one that comes
    after the sim started gets it from its first ticks on."""
    cell = "late1"
    sim = Service("services.sim", ["--scenario", "empty"], bus_endpoint, cell, tmp_path)
    try:
        assert wait_alive(client, keys.alive(cell, "sim"), START_TIMEOUT_S), log_of(sim)
        ticks = Inbox(client, keys.clock(cell), ClockTick)
        ticks.get()  # the clock runs
        late = Inbox(client, keys.hw_hand_state(cell, "left"), HandHwState)
        assert late.get().side == "left"
        assert Inbox(client, keys.hw_arm_state(cell, "left"), ArmHwState).get().side == "left"
    finally:
        assert sim.stop() == 0, log_of(sim)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_sim_stops_on_a_signal_and_drops_its_token(bus_endpoint, client, tmp_path, signum):
    cell = f"stop{int(signum)}"
    sim = start_sim(bus_endpoint, tmp_path, cell)
    try:
        assert wait_alive(client, keys.alive(cell, "sim"), START_TIMEOUT_S), log_of(sim)
        seen, gone = threading.Event(), threading.Event()

        def on_token(sample):
            (gone if sample.kind == zenoh.SampleKind.DELETE else seen).set()

        sub = client.liveliness().declare_subscriber(keys.alive(cell, "sim"), on_token, history=True)
        assert seen.wait(WAIT_S)  # the subscription is in place
        sim.proc.send_signal(signum)
        assert sim.proc.wait(WAIT_S) == 0, log_of(sim)
        assert gone.wait(WAIT_S)
        assert "stopped at tick" in log_of(sim)
        sub.undeclare()
    finally:
        sim.stop()


def test_an_unknown_scenario_on_the_command_line_is_a_clear_error(bus_endpoint, tmp_path):
    sim = start_sim(bus_endpoint, tmp_path, "bad", "--scenario", "no_such_scenario")
    try:
        assert sim.proc.wait(START_TIMEOUT_S) == 2
    finally:
        sim.stop()
    text = log_of(sim)
    assert "unknown scenario 'no_such_scenario'" in text and "empty" in text
