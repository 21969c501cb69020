"""The arm driver as a process, over a real Zenoh router, against the real sim process.

``python -m services.sim`` and ``python -m services.arm`` run as subprocesses; the test is a client on
the bus: it moves the arm with a trajectory and a twist, lets the watchdog stop it, sends commands the
driver must refuse, and stops both processes with SIGINT.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from common import keys
from common.clock import LockstepMember
from common.messages import (
    ArmHwCommand,
    ArmState,
    DriverEvent,
    JointTrajectoryCommand,
    TareReply,
    TareRequest,
    TwistCommand,
)
from common.service import Bus
from services.arm.kinematics import ArmKinematics
from tests.arm_poses import best_direction, reachable_pose
from tests.zenoh_helpers import wait_alive

CELL = "armtest"
SIDE = "right"
START_TIMEOUT_S = 60.0
EVENT_TIMEOUT_S = 10.0
STREAM_SPEED_M_S = 0.02
STREAM_WALL_S = 0.6
STREAM_EVERY_S = 0.01  # well inside the 50 ms watchdog at realtime pace
REALTIME_DIRECTION_TOL_DEG = 5.0  # streamed at wall-clock pace, jitter included
STOPPED_TOL_M = 5e-4  # hand drift over 0.2 s once the watchdog has stopped the arm
LOCKSTEP_TICKS = 60


class Client:
    """What the test sees of the arm: its states, events and hardware commands, by arrival."""

    def __init__(self, session):
        self.bus = Bus(session)
        self.lock = threading.Lock()
        self.states: list[ArmState] = []
        self.events: list[DriverEvent] = []
        self.hw_cmds: dict[int, ArmHwCommand] = {}
        self.new_state = threading.Condition(self.lock)
        self._subs = [
            self.bus.subscribe(keys.arm_state(CELL, SIDE), ArmState, self._on_state),
            self.bus.subscribe(keys.arm_event(CELL, SIDE), DriverEvent, self._on_event),
            self.bus.subscribe(keys.hw_arm_cmd(CELL, SIDE), ArmHwCommand, self._on_hw_cmd),
        ]

    def _on_state(self, st: ArmState, _key: str) -> None:
        with self.new_state:
            self.states.append(st)
            self.new_state.notify_all()

    def _on_event(self, ev: DriverEvent, _key: str) -> None:
        with self.lock:
            self.events.append(ev)

    def _on_hw_cmd(self, cmd: ArmHwCommand, _key: str) -> None:
        with self.lock:
            self.hw_cmds[cmd.tick] = cmd

    def latest(self, timeout_s: float = EVENT_TIMEOUT_S) -> ArmState:
        deadline = time.monotonic() + timeout_s
        with self.new_state:
            while not self.states:
                assert self.new_state.wait(max(0.0, deadline - time.monotonic())), "no ArmState"
            return self.states[-1]

    def state_after(self, tick: int, timeout_s: float = EVENT_TIMEOUT_S) -> ArmState:
        deadline = time.monotonic() + timeout_s
        with self.new_state:
            while not self.states or self.states[-1].tick <= tick:
                left = deadline - time.monotonic()
                assert left > 0, f"no ArmState after tick {tick}"
                self.new_state.wait(left)
            return self.states[-1]

    def wait_event(self, kind: str, since: int, timeout_s: float = EVENT_TIMEOUT_S) -> DriverEvent:
        """The first event of ``kind`` among those received after the first ``since`` events."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                for ev in self.events[since:]:
                    if ev.kind == kind:
                        return ev
            time.sleep(0.01)
        raise AssertionError(f"no {kind!r} event within {timeout_s} s; got {self.events[since:]}")

    def n_events(self) -> int:
        with self.lock:
            return len(self.events)


def start(spawn, session, clock: str):
    # in lockstep the arm is the sim's one member; in realtime it is no member and the sim just runs
    members = "1" if clock == "lockstep" else "0"
    sim = spawn("services.sim", ["--clock", clock, "--scenario", "empty", "--wait-members", members],
                cell=CELL)
    arm = spawn("services.arm", ["--side", SIDE, "--clock", clock], cell=CELL)
    assert wait_alive(session, keys.alive(CELL, f"arm-{SIDE}"), START_TIMEOUT_S), arm.log()
    return sim, arm


@pytest.fixture(scope="module")
def kin():
    return ArmKinematics.from_cell(SIDE)


@pytest.fixture(scope="module")
def sim_model():
    """The model the sim runs for the ``empty`` scenario."""
    from services.sim.world import World

    return World(cell="torso", scenario="empty").model


def angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))))


def test_arm_service_realtime(spawn, session, kin, sim_model):
    sim, arm = start(spawn, session, "realtime")
    client = Client(session)
    st = client.latest()
    assert st.side == SIDE and len(st.q) == 7 and st.mode == "idle"

    # a trajectory away from the (maybe singular) home pose, over the bus
    goal = reachable_pose(sim_model, kin)
    n = client.n_events()
    client.bus.put(keys.arm_cmd(CELL, SIDE, "trajectory"),
                   JointTrajectoryCommand(stamp_ns=st.stamp_ns, tick=st.tick, waypoints=(tuple(goal),),
                                          source="test"))
    done = client.wait_event("trajectory_done", n, timeout_s=30.0)
    assert "reached" in done.message, done
    st = client.latest()
    assert np.max(np.abs(np.array(st.q) - goal)) < 2e-3

    # the tare query answers with the current offset
    reply = client.bus.query(keys.arm_tare(CELL, SIDE), TareRequest(), TareReply, timeout_s=5.0)
    assert reply.ok and len(reply.offset) == 6

    # streamed twist: the hand moves along it
    direction = best_direction(kin, goal)
    p0 = np.array(client.latest().ee_pose[:3])
    n = client.n_events()
    t_end = time.monotonic() + STREAM_WALL_S
    while time.monotonic() < t_end:
        st = client.latest()
        client.bus.put(keys.arm_cmd(CELL, SIDE, "twist"),
                       TwistCommand(stamp_ns=st.stamp_ns, tick=st.tick, source="test",
                                    twist=tuple((direction * STREAM_SPEED_M_S).tolist()) + (0.0, 0.0, 0.0)))
        time.sleep(STREAM_EVERY_S)
    assert client.latest().mode == "twist"

    # no more commands: the watchdog stops the arm and says so
    watchdog = client.wait_event("watchdog", n)
    assert "50 ms" in watchdog.message
    stopped = client.state_after(client.latest().tick + 25)
    moved = np.array(stopped.ee_pose[:3]) - p0
    assert angle_deg(moved, direction) < REALTIME_DIRECTION_TOL_DEG
    assert np.linalg.norm(moved) > 0.3 * STREAM_SPEED_M_S * STREAM_WALL_S
    assert stopped.mode == "idle"
    later = client.state_after(stopped.tick + 100)
    assert np.linalg.norm(np.array(later.ee_pose[:3]) - np.array(stopped.ee_pose[:3])) < STOPPED_TOL_M

    # a NaN (raw JSON: the codec would never encode one) and a too-fast twist are refused, the arm holds
    n = client.n_events()
    client.bus.session.put(keys.arm_cmd(CELL, SIDE, "twist"),
                           b'{"stamp_ns": 0, "tick": 0, "twist": [NaN, 0, 0, 0, 0, 0]}')
    refused = client.wait_event("refused", n)
    assert "twist" in refused.message and "not finite" in refused.message
    n = client.n_events()
    st = client.latest()
    client.bus.put(keys.arm_cmd(CELL, SIDE, "twist"),
                   TwistCommand(stamp_ns=st.stamp_ns, tick=st.tick, twist=(0.8, 0.0, 0.0, 0.0, 0.0, 0.0)))
    refused = client.wait_event("refused", n)
    assert "linear speed 0.8 m/s" in refused.message
    held = client.state_after(client.latest().tick + 50)
    assert held.mode == "idle"
    assert np.linalg.norm(np.array(held.ee_pose[:3]) - np.array(later.ee_pose[:3])) < STOPPED_TOL_M

    assert arm.stop() == 0, arm.log_path.read_text()
    assert "stopped" in arm.log_path.read_text()  # SIGINT ends it through its clean shutdown
    assert sim.stop() == 0, sim.log_path.read_text()


def test_arm_service_lockstep_waits_for_its_commanders(spawn, session, kin):
    """In lockstep, each tick's hardware command comes after the commanders' acks: it carries their twist."""
    sim, arm = start(spawn, session, "lockstep")
    client = Client(session)
    first = client.latest()
    member = LockstepMember(session, CELL, keys.arm_scope(SIDE), "test-commander")
    direction = best_direction(kin, first.q)  # where the arm moves best at home
    twist = tuple((0.02 * direction).tolist()) + (0.0, 0.0, 0.0)
    commanded: list[int] = []
    tick = first.tick
    while len(commanded) < LOCKSTEP_TICKS:
        st = client.state_after(tick)
        tick = st.tick
        client.bus.put(keys.arm_cmd(CELL, SIDE, "twist"),
                       TwistCommand(stamp_ns=st.stamp_ns, tick=st.tick, twist=twist, source="test-commander"))
        member.ack(st.tick, st.stamp_ns)
        commanded.append(st.tick)
    n = client.n_events()
    member.close()  # the barrier forgets us: the arm goes on, and its watchdog stops the stale twist
    client.wait_event("watchdog", n)
    with client.lock:
        cmds = dict(client.hw_cmds)
    # every tick we acked (after the first, which the twist had not reached yet) was commanded with our twist
    acked_moving = [t for t in commanded[1:] if t in cmds]
    assert len(acked_moving) >= LOCKSTEP_TICKS - 5
    assert all(np.linalg.norm(cmds[t].qd) > 0 for t in acked_moving)
    moved = np.array(client.latest().ee_pose[:3]) - np.array(first.ee_pose[:3])
    assert moved @ direction > 0.5 * 0.02 * LOCKSTEP_TICKS * 0.002
    assert arm.stop() == 0, arm.log_path.read_text()
    assert sim.stop() == 0, sim.log_path.read_text()


@pytest.mark.parametrize("bad", [b"not json", b'{"stamp_ns": 0}'])
def test_arm_service_survives_garbage(spawn, session, bad):
    sim, arm = start(spawn, session, "realtime")
    client = Client(session)
    client.latest()
    n = client.n_events()
    session.put(keys.arm_cmd(CELL, SIDE, "joint_velocity"), bad)
    refused = client.wait_event("refused", n)
    assert "joint_velocity" in refused.message
    session.put(keys.hw_arm_state(CELL, SIDE), bad)  # a broken hardware state is logged and skipped
    tick = client.latest().tick
    assert client.state_after(tick + 10).tick > tick  # still running
    assert arm.stop() == 0, arm.log_path.read_text()
    assert sim.stop() == 0, sim.log_path.read_text()
