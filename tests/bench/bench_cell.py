"""Benchmarks of the distributed cell (``make bench``).

* lockstep control ticks per wall second with every process (router, sim, two
  arm and two hand drivers, one commander streaming twists to the right arm),
  against the same loop inside one process without Zenoh (World + drivers +
  commander logic): the ratio is the cost of distribution;
* the codec: encode and decode of the biggest per-tick message (a hand's tactile state), orjson's fast
  path against the standard ``json`` the codec falls back to;
* realtime mode at 500 Hz: sensor-to-command latency at the sim's side of the
  bus (hw state of tick k leaves the sim -> the driver's hw command for tick k
  arrives), p50 and p99, as seen by an observer peer.
"""

from __future__ import annotations

import contextlib
import queue
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from common import keys
from common.cell import build_cell
from common.clock import LockstepMember
from common.messages import ArmHwCommand, ArmHwState, ArmState, ClockTick, TwistCommand
from common.service import Bus
from tests.zenoh_helpers import Service, peer, router, wait_alive

CELL = "bench"
TWIST = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # a held pose: the loop's cost, not the motion's


def inprocess_ticks_per_s(ticks: int = 1500) -> float:
    """The control loop of the whole cell in one process, no bus."""
    from services.arm.driver import ArmDriver
    from services.arm.kinematics import ArmKinematics
    from services.hand.driver import HandDriver
    from services.sim.world import World

    world = World(cell="torso", scenario="empty")
    model = build_cell("torso")
    arms = {s: ArmDriver(ArmKinematics.from_cell(s)) for s in keys.SIDES}
    hands = {s: HandDriver(model, s) for s in keys.SIDES}
    t0 = time.perf_counter()
    for _ in range(ticks):
        tick = world.tick
        for s in keys.SIDES:
            st = arms[s].on_hw_state(world.arm_hw_state(s))
            if s == "right":  # the commander
                arms[s].set_twist(TwistCommand(stamp_ns=st.stamp_ns, tick=tick, twist=TWIST))
            world.apply_arm(arms[s].command(tick))
            hands[s].on_hw_state(world.hand_hw_state(s))
            world.apply_hand(hands[s].command(tick))
        world.step_tick()
    return ticks / (time.perf_counter() - t0)


@contextlib.contextmanager
def cell_processes(endpoint: str, clock: str, log_dir: Path):
    members = "4" if clock == "lockstep" else "0"
    procs = [Service("services.sim", ["--clock", clock, "--wait-members", members], endpoint, CELL, log_dir)]
    for s in keys.SIDES:
        procs.append(Service("services.arm", ["--side", s, "--clock", clock], endpoint, CELL, log_dir))
        procs.append(Service("services.hand", ["--side", s, "--clock", clock], endpoint, CELL, log_dir))
    try:
        yield procs
    finally:
        for p in reversed(procs):
            p.stop()


class Commander:
    """Streams a twist to the right arm on every ArmState and acks the arm's lockstep scope."""

    def __init__(self, session):
        self.bus = Bus(session)
        self.member = LockstepMember(session, CELL, keys.arm_scope("right"), "bench-commander")
        self.q: queue.Queue[ArmState] = queue.Queue()
        self.sub = self.bus.subscribe(keys.arm_state(CELL, "right"), ArmState, lambda m, _k: self.q.put(m))
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        key = keys.arm_cmd(CELL, "right", "twist")
        while not self.stop.is_set():
            try:
                st = self.q.get(timeout=0.2)
            except queue.Empty:
                continue
            self.bus.put(key, TwistCommand(stamp_ns=st.stamp_ns, tick=st.tick, twist=TWIST,
                                           source=self.member.name))
            self.member.ack(st.tick, st.stamp_ns, sent=1)

    def close(self):
        self.stop.set()
        self.thread.join()
        self.member.close()
        self.sub.undeclare()


def _wait_cell(session) -> None:
    for name in ("sim", "arm-right", "arm-left", "hand-right", "hand-left"):
        if not wait_alive(session, keys.alive(CELL, name), 90):
            raise RuntimeError(f"bench: {name} did not come up")


def distributed_lockstep_ticks_per_s(seconds: float = 10.0) -> float:
    ticks: list[tuple[float, int]] = []
    with tempfile.TemporaryDirectory() as tmp, router() as ep, peer(ep) as session:
        with cell_processes(ep, "lockstep", Path(tmp)):
            _wait_cell(session)
            cmd = Commander(session)
            sub = Bus(session).subscribe(keys.clock(CELL), ClockTick,
                                         lambda m, _k: ticks.append((time.perf_counter(), m.tick)))
            time.sleep(2.0)  # warm-up
            n0 = len(ticks)
            time.sleep(seconds)
            window = ticks[n0:]
            sub.undeclare()
            cmd.close()
    (t0, k0), (t1, k1) = window[0], window[-1]
    return (k1 - k0) / (t1 - t0)


def realtime_latency_ms(seconds: float = 8.0) -> tuple[float, float, int]:
    """p50, p99 (ms) of hw state (tick k) -> hw command (tick k) at an observer, and the sample count."""
    sent: dict[int, float] = {}
    back: dict[int, float] = {}
    with tempfile.TemporaryDirectory() as tmp, router() as ep, peer(ep) as session:
        with cell_processes(ep, "realtime", Path(tmp)):
            _wait_cell(session)
            cmd = Commander(session)
            bus = Bus(session)
            s1 = bus.subscribe(keys.hw_arm_state(CELL, "right"), ArmHwState,
                               lambda m, _k: sent.setdefault(m.tick, time.perf_counter()))
            s2 = bus.subscribe(keys.hw_arm_cmd(CELL, "right"), ArmHwCommand,
                               lambda m, _k: back.setdefault(m.tick, time.perf_counter()))
            time.sleep(1.0)
            sent.clear()
            back.clear()
            time.sleep(seconds)
            s1.undeclare()
            s2.undeclare()
            cmd.close()
    lat = np.array([back[k] - sent[k] for k in sent if k in back]) * 1e3
    return float(np.percentile(lat, 50)), float(np.percentile(lat, 99)), len(lat)


def _per_call_us(fn, n: int = 3000) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def codec_us() -> dict:
    """us per encode + decode of a Barrett-sized HandHwState (8 joints, 4 pads of 24 taxels)."""
    import json

    from common import codec
    from common.messages import HandHwState
    rng = np.random.default_rng(0)
    msg = HandHwState(stamp_ns=123_456_789, tick=1000, side="right",
                      joint_names=tuple(f"j{i}" for i in range(8)),
                      q=tuple(rng.random(8)), qd=tuple(rng.random(8)), effort=tuple(rng.random(8)),
                      pad_names=("f1", "f2", "f3", "palm"), pad_shapes=((8, 3),) * 3 + ((4, 6),),
                      taxels=tuple(tuple(rng.random(24)) for _ in range(4)))
    import orjson

    data = codec.encode(msg)
    fast = _per_call_us(lambda: codec.decode(codec.encode(msg), HandHwState))
    slow = _per_call_us(lambda: codec._build(HandHwState, json.loads(
        json.dumps(codec.to_dict(msg), separators=(",", ":"), allow_nan=False).encode()), "HandHwState"))
    generated = _per_call_us(lambda: codec.from_json(orjson.loads(data), HandHwState))
    field_by_field = _per_call_us(lambda: codec._build(HandHwState, orjson.loads(data), "HandHwState"))
    return {"codec HandHwState bytes": len(data), "codec encode+decode us (orjson)": fast,
            "codec encode+decode us (json)": slow, "codec speed-up (json / orjson)": slow / fast,
            "codec decode us (generated check)": generated, "codec decode us (_build, field by field)":
            field_by_field, "codec decode speed-up (_build / generated)": field_by_field / generated}


def run() -> dict:
    codec_figures = codec_us()
    inproc = inprocess_ticks_per_s()
    dist = distributed_lockstep_ticks_per_s()
    p50, p99, n = realtime_latency_ms()
    return {
        "lockstep ticks/s, 5 processes + commander over Zenoh": dist,
        "lockstep ticks/s, same loop in one process, no Zenoh": inproc,
        "distribution cost (in-process / distributed)": inproc / dist,
        "lockstep real-time factor at 2 ms ticks": dist * 0.002,
        "realtime 500 Hz sensor-to-command latency p50 ms": p50,
        "realtime 500 Hz sensor-to-command latency p99 ms": p99,
        "realtime latency samples": n,
        **codec_figures,
    }


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:60s} {v:10.3f}" if isinstance(v, float) else f"{k:60s} {v}")
