"""``python -m services.hand`` as a subprocess over a real Zenoh router.

The test process plays the sim in lockstep with the real torso model
(:mod:`tests.hand_sim`): each tick it publishes the HandHwState, waits on the sim
scope's barrier for the driver's ack, and applies the HandHwCommand the driver
sent for that tick.
"""

from __future__ import annotations

import dataclasses
import json
import queue
import threading
import time

import numpy as np
import pytest

from common import codec, keys
from common.cell import build_cell
from common.clock import LockstepMember, TickBarrier
from common.messages import DriverEvent, HandCommand, HandHwCommand, HandState
from common.service import Bus
from services.hand import hands
from tests.hand_sim import HandSim
from tests.zenoh_helpers import wait_alive

CELL = "thand"
SIDE = "right"
JOINT_TOL_RAD = 0.03  # preshape spread reached, rad
PRESHAPE_TICKS = 1000  # 2 s of sim time: the spread servo settles in about 1.5 s
SETTLE_NS = 200_000_000  # sim time for fingers stopped on the palm to come to rest (about 70 ms)
WAIT_S = 20.0  # wall seconds for the service to come up / answer


class Inbox:
    """Collects typed messages from one key, thread-safe."""

    def __init__(self, bus: Bus, key: str, cls):
        self.items: list = []
        self._cv = threading.Condition()
        self.sub = bus.subscribe(key, cls, self._add)

    def _add(self, msg, _key):
        with self._cv:
            self.items.append(msg)
            self._cv.notify_all()

    def wait_for(self, pred, timeout_s: float = WAIT_S):
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while True:
                hits = [m for m in self.items if pred(m)]
                if hits:
                    return hits[-1]
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cv.wait(left)


class LockstepPlayer:
    """The sim's side of the lockstep protocol for one hand, played in the test process."""

    def __init__(self, session, sim: HandSim):
        self.bus, self.sim = Bus(session), sim
        self.barrier = TickBarrier(session, CELL, keys.SIM_SCOPE, timeout_s=5.0)
        self.cmds = Inbox(self.bus, keys.hw_hand_cmd(CELL, SIDE), HandHwCommand)
        self.missed: list[tuple[int, list[str]]] = []

    def tick(self) -> None:
        t = self.sim.tick
        self.bus.put(keys.hw_hand_state(CELL, SIDE), self.sim.hw_state(SIDE))
        missing = self.barrier.wait(t)
        if missing:
            self.missed.append((t, missing))
        cmd = self.cmds.wait_for(lambda c: c.tick == t, timeout_s=0.0)
        if cmd is not None:
            self.sim.apply(cmd)
        self.sim.step_tick()

    def close(self) -> None:
        self.cmds.sub.undeclare()
        self.barrier.close()
        self.bus.close()


@pytest.fixture(scope="module")
def model():
    return build_cell("torso")


def test_lockstep_service_drives_the_hand(spawn, session, model):
    svc = spawn("services.hand", ["--side", SIDE, "--clock", "lockstep"], cell=CELL)
    assert wait_alive(session, keys.alive(CELL, f"hand-{SIDE}")), svc.log()
    bus = Bus(session)
    states = Inbox(bus, keys.hand_state(CELL, SIDE), HandState)
    events = Inbox(bus, keys.hand_event(CELL, SIDE), DriverEvent)
    player = LockstepPlayer(session, HandSim(model))
    try:
        assert player.barrier.wait_members(1, WAIT_S), "the driver never joined the sim's lockstep scope"
        assert "hand-right" in player.barrier.members
        for _ in range(5):
            player.tick()
        bus.put(keys.hand_cmd(CELL, SIDE), HandCommand(stamp_ns=player.sim.stamp_ns, tick=player.sim.tick,
                                                       mode="preshape", preshape="spherical", aperture=1.0))
        time.sleep(0.2)  # the command is asynchronous to the ticks; let it land
        for _ in range(PRESHAPE_TICKS):
            player.tick()
        assert player.missed == [], f"driver missed lockstep acks: {player.missed[:3]}\n{svc.log()}"
        last = states.wait_for(lambda s: s.tick == player.sim.tick - 1)
        assert last is not None, svc.log()
        assert last.preshape == "spherical" and last.mode == "preshape"
        layout = hands.bind(model, SIDE)
        spread = last.q[last.joint_names.index(layout.act_joints[layout.spread_act])]
        assert abs(spread - np.radians(60.0)) < JOINT_TOL_RAD
        assert abs(last.aperture - 1.0) < 0.03

        # bad commands: unknown preshape, then a NaN that the codec refuses; the service stays up
        bus.put(keys.hand_cmd(CELL, SIDE), HandCommand(stamp_ns=0, tick=0, mode="preshape", preshape="fist"))
        ev = events.wait_for(lambda e: e.kind == "refused" and "fist" in e.message)
        assert ev is not None and "preshape" in ev.message
        raw = json.dumps({"stamp_ns": 0, "tick": 0, "mode": "aperture"}).replace("}", ',"aperture":NaN}')
        session.put(keys.hand_cmd(CELL, SIDE), raw.encode(), encoding=codec.encoding(HandCommand))
        ev = events.wait_for(lambda e: e.kind == "refused" and "aperture" in e.message)
        assert ev is not None, svc.log()
        # a malformed hardware state: reported, acked (the sim must not stall), and the driver goes on
        bad = dataclasses.replace(player.sim.hw_state(SIDE), q=(0.0,))
        bus.put(keys.hw_hand_state(CELL, SIDE), bad)
        assert player.barrier.wait(bad.tick) == []
        ev = events.wait_for(lambda e: e.kind == "bad_state")
        assert ev is not None and "HandHwState.q has 1 values" in ev.message
        for _ in range(5):
            player.tick()
        assert player.missed == []
        assert svc.proc.poll() is None, svc.log()
    finally:
        player.close()
        bus.close()
    assert svc.stop() == 0, svc.log()


def test_with_the_real_sim_the_hands_commander_gates_the_ticks(spawn, session):
    """sim + hand driver in lockstep; the test is the hand's commander (a member of scope hand/right)."""
    pytest.importorskip("services.sim.__main__")
    sim = spawn("services.sim", ["--clock", "lockstep", "--wait-members", "1"], cell=CELL)
    hand = spawn("services.hand", ["--side", SIDE, "--clock", "lockstep", "--lockstep-timeout-s", "30"],
                 cell=CELL)
    bus = Bus(session)
    inbox: queue.Queue[HandState] = queue.Queue()
    sub = bus.subscribe(keys.hand_state(CELL, SIDE), HandState, lambda m, _k: inbox.put(m))
    member = LockstepMember(session, CELL, keys.hand_scope(SIDE), "test")
    try:
        assert wait_alive(session, keys.alive(CELL, f"hand-{SIDE}")), hand.log()
        first = inbox.get(timeout=WAIT_S)
        time.sleep(0.5)  # no ack from us: the driver waits, so the sim waits
        assert all(s.tick == first.tick for s in _drain(inbox)), "ticks went on without the commander's ack"
        bus.put(keys.hand_cmd(CELL, SIDE), HandCommand(stamp_ns=first.stamp_ns, tick=first.tick,
                                                       mode="preshape", preshape="pinch", aperture=1.0))
        member.ack(first.tick, first.stamp_ns)
        state = first
        while state.tick < first.tick + PRESHAPE_TICKS:
            state = inbox.get(timeout=WAIT_S)
            member.ack(state.tick, state.stamp_ns)
        layout = hands.bind(build_cell("torso"), SIDE)
        spread = state.q[state.joint_names.index(layout.act_joints[layout.spread_act])]
        assert state.preshape == "pinch" and abs(spread - np.radians(90.0)) < JOINT_TOL_RAD
    finally:
        member.close()
        sub.undeclare()
        bus.close()
    assert hand.stop() == 0, hand.log()
    assert sim.stop() == 0, sim.log()


def _drain(q: queue.Queue) -> list:
    out = []
    while True:
        try:
            out.append(q.get_nowait())
        except queue.Empty:
            return out


def test_realtime_with_the_real_sim_closes_the_hand(spawn, session):
    pytest.importorskip("services.sim.__main__")
    sim = spawn("services.sim", ["--clock", "realtime"], cell=CELL)
    hand = spawn("services.hand", ["--side", SIDE], cell=CELL)
    bus = Bus(session)
    states = Inbox(bus, keys.hand_state(CELL, SIDE), HandState)
    events = Inbox(bus, keys.hand_event(CELL, SIDE), DriverEvent)
    try:
        assert wait_alive(session, keys.alive(CELL, f"hand-{SIDE}")), hand.log()
        assert states.wait_for(lambda s: True) is not None, sim.log()
        members = session.liveliness().get(keys.lockstep_member(CELL, keys.SIM_SCOPE, "*"), timeout=1.0)
        assert not [r for r in members if r.ok is not None]  # realtime: not a lockstep member
        bus.put(keys.hand_cmd(CELL, SIDE), HandCommand(stamp_ns=0, tick=0, mode="close"))
        done = events.wait_for(lambda e: e.kind == "close_done")
        assert done is not None, hand.log()
        # the fingertips fold onto the palm, hitting it (the pads read the impact), then rest there
        last = states.wait_for(lambda s: s.mode == "close" and s.stamp_ns >= done.stamp_ns + SETTLE_NS)
        assert last is not None and all(f.blocked for f in last.fingers)
    finally:
        bus.close()
    assert hand.stop() == 0, hand.log()
    assert sim.stop() == 0, sim.log()
