"""Benchmarks of the manipulation primitives (``make bench``).

* **Lockstep control ticks per wall second while each primitive runs** in the distributed cell:
  router, sim (``--clock lockstep --wait-members 2``), the right arm and hand drivers and the right
  executor, each its own process.  Every primitive of the right vocabulary runs once through
  ``mp run``'s client (:func:`services.executor.cli.run_primitive`), in a situation where it works
  for a few sim seconds (the sim is reset to a scenario and the hand brought there by a transport
  first); its rate is ``result.ticks`` over the wall time around the call, and the ratio is to the
  same cell's rate while idle with :class:`tests.bench.bench_cell.Commander` streaming twists (the
  plain lockstep loop, no executor in it).  The primitives need not succeed for a rate figure;
  their events are printed too.
* **Success rate of the robust grasp vs the naive grasp** (Sec. 3.4.1) over N perturbed top
  approaches in the in-process harness: the approach pose above the object (from the sim's truth,
  as tests/test_primitive_grasp.py places it) plus the chapter's uniform error, U(0, 5) cm on
  each base axis and U(0, 15) deg about each hand axis, each with a random sign; a seeded RNG
  gives the same N draws to both primitives.  Success is judged as in the tests: on a 10 cm lift
  the object rose >= 7 cm and moved with the hand within 1 cm.  The same draws are run once more
  without their rotations (position error only) when ``MP_BENCH_GRASP_ABLATION=1`` (some 8 more
  minutes), to show which part of the error the primitives do not absorb.

``MP_BENCH_QUICK=1`` (or ``--quick``) uses 4 approaches instead of 20.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from common import keys
from common.geometry import axis_angle, down_rotation, rot_to_quat
from common.messages import ArmState, ClockTick, ResetReply, ResetRequest, TruthState
from common.service import Bus
from services.executor.cli import run_primitive
from services.executor.primitives.grasp import Grasp, NaiveGrasp
from services.executor.primitives.unscrew import FINGERS_CENTRE
from services.hand.hands import KIND_OF_SIDE
from tests.bench.bench_cell import CELL, Commander
from tests.test_primitive_grasp import (
    FINGER_LENGTH_M,
    HELD_REL_TOL_M,
    ROSE_MIN_M,
    TOP_M,
    lift_relative_motion,
    run_grasp,
)
from tests.test_primitive_unscrew import GRASP_HEIGHT_M, GRASP_YAW_RAD, PRE_GRASP_LIFT_M
from tests.zenoh_helpers import Service, peer, router, wait_alive

SIDE = "right"
EMBODIMENT = "torso/right"
#: The hand 8 cm below home, fingertips some 4 cm above the table (as in tests/test_executor_service.py).
NEAR_TABLE = [0.6, -0.35, 0.93, 0.0, 1.0, 0.0, 0.0]
#: Hand frame above the cylinder's base for the distributed grasps: its height, the Barrett's finger
#: length and 5.5 cm clearance (4 cm more than tests/test_primitive_grasp.py's top approach, so that the
#: transport there does not brush the cylinder with a finger; the grasp closes the gap itself).
CYLINDER_APPROACH_HEIGHT_M = TOP_M["grasp_cylinder"] + FINGER_LENGTH_M[SIDE] + 0.055
IDLE_WARMUP_S = 2.0
IDLE_MEASURE_S = 8.0
WALL_TIMEOUT_S = 120.0  # per primitive run; a run that takes longer is reported as no result

#: The chapter's approach error (Sec. 3.4.1): U(0, 5) cm per axis, U(0, 15) deg per axis.
POS_ERROR_M = 0.05
ROT_ERROR_DEG = 15.0
APPROACHES = 20
QUICK_APPROACHES = 4
GRASP_SEED = 2026


def quick() -> bool:
    return os.environ.get("MP_BENCH_QUICK", "") not in ("", "0") or "--quick" in sys.argv


# ------------------------------------------------------------------ part 1: the distributed cell


@contextlib.contextmanager
def executor_cell(endpoint: str, log_dir: Path):
    """Router-connected sim (lockstep, two drivers), right arm and hand, right executor."""
    procs = [
        Service("services.sim", ["--clock", "lockstep", "--wait-members", "2", "--scenario", "empty"],
                endpoint, CELL, log_dir),
        Service("services.arm", ["--side", SIDE, "--clock", "lockstep"], endpoint, CELL, log_dir),
        Service("services.hand", ["--side", SIDE, "--clock", "lockstep"], endpoint, CELL, log_dir),
        Service("services.executor", ["--embodiment", EMBODIMENT], endpoint, CELL, log_dir),
    ]
    try:
        yield procs
    finally:
        for p in reversed(procs):
            p.stop()


class Watch:
    """The latest right ArmState and TruthState, and the clock ticks with their wall times."""

    def __init__(self, session):
        bus = Bus(session)
        self.lock = threading.Lock()
        self.arm: ArmState | None = None
        self.truth: TruthState | None = None
        self.ticks: list[tuple[float, int]] = []
        self.subs = [
            bus.subscribe(keys.arm_state(CELL, SIDE), ArmState, self._arm),
            bus.subscribe(keys.truth(CELL, "state"), TruthState, self._truth),
            bus.subscribe(keys.clock(CELL), ClockTick, self._tick),
        ]

    def _arm(self, m, _k):
        with self.lock:
            self.arm = m

    def _truth(self, m, _k):
        with self.lock:
            self.truth = m

    def _tick(self, m, _k):
        with self.lock:
            self.ticks.append((time.perf_counter(), m.tick))

    def fresh(self, since_ns: int, timeout_s: float = 30.0) -> tuple[ArmState, TruthState]:
        """The first arm and truth states stamped after ``since_ns`` (sim time)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                arm, truth = self.arm, self.truth
            if arm is not None and truth is not None and min(arm.stamp_ns, truth.stamp_ns) > since_ns:
                return arm, truth
            time.sleep(0.02)
        raise RuntimeError("bench: no fresh arm and truth state")

    def rate(self, seconds: float) -> float:
        with self.lock:
            n0 = len(self.ticks)
        time.sleep(seconds)
        with self.lock:
            window = self.ticks[n0:]
        (t0, k0), (t1, k1) = window[0], window[-1]
        return (k1 - k0) / (t1 - t0)

    def close(self):
        for s in self.subs:
            s.undeclare()


def _reset(bus: Bus, watch: Watch, scenario: str) -> tuple[ArmState, TruthState]:
    request = ResetRequest(scenario=scenario, seed=0)
    reply = bus.query(keys.sim_reset(CELL), request, ResetReply, timeout_s=30.0)
    if not reply.ok:
        raise RuntimeError(f"bench: reset to {scenario}: {reply.error}")
    return watch.fresh(reply.stamp_ns)


def _run(session, name: str, params: dict) -> dict:
    t0 = time.perf_counter()
    reply, result = run_primitive(session, CELL, SIDE, name, params, WALL_TIMEOUT_S)
    wall = time.perf_counter() - t0
    if not reply.accepted:
        return {"event": f"refused: {reply.reason}", "ticks": 0, "sim_s": 0.0, "wall_s": wall}
    if result is None:
        return {"event": "no result", "ticks": 0, "sim_s": 0.0, "wall_s": wall}
    return {"event": result.event, "ticks": result.ticks, "sim_s": result.duration_s, "wall_s": wall}


def primitive_rates() -> dict:
    """Each primitive of the right vocabulary once in the distributed lockstep cell."""
    runs: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp, router() as ep, peer(ep) as session:
        with executor_cell(ep, Path(tmp)) as procs:
            for name in ("sim", "arm-right", "hand-right", "executor-right"):
                if not wait_alive(session, keys.alive(CELL, name), 90):
                    raise RuntimeError(f"bench: {name} did not come up\n" + procs[-1].log()[-2000:])
            if not wait_alive(session, keys.vocabulary_token(CELL, SIDE), 30):
                raise RuntimeError("bench: the executor offers no vocabulary")
            bus = Bus(session)
            watch = Watch(session)
            try:
                # the plain lockstep loop: a commander streaming zero twists, the executor idle
                cmd = Commander(session)
                time.sleep(IDLE_WARMUP_S)
                idle = watch.rate(IDLE_MEASURE_S)
                cmd.close()

                # on the empty table: down near it, touch it, place, slide on it, open the hand
                runs["transport"] = _run(session, "transport", {"target": NEAR_TABLE, "timeout_s": 10.0})
                runs["explore"] = _run(session, "explore", {"direction": [0, 0, -1], "velocity_m_s": 0.01,
                                                            "max_distance_m": 0.15, "timeout_s": 10.0})
                runs["place"] = _run(session, "place", {"approach": NEAR_TABLE, "velocity_m_s": 0.01,
                                                        "timeout_s": 10.0})
                arm, _ = watch.fresh(0)
                target = [arm.ee_pose[0], arm.ee_pose[1] + 0.03, arm.ee_pose[2]]
                runs["slide"] = _run(session, "slide", {"target_position": target,
                                                        "target_velocity_m_s": 0.01, "timeout_s": 8.0})
                runs["release"] = _run(session, "release", {"velocity_m_s": 0.005, "opening_rate_per_s": 0.5,
                                                            "timeout_s": 6.0})

                # the cylinder: the hand brought over it by a transport, then each grasp from there
                for name in ("grasp", "naive_grasp"):
                    arm, truth = _reset(bus, watch, "grasp_cylinder")
                    obj = np.array(truth.objects[0].pose[:3])
                    above = [*(obj + [0, 0, CYLINDER_APPROACH_HEIGHT_M]).tolist(), *arm.ee_pose[3:]]
                    runs[f"transport (over the cylinder, before {name})"] = _run(
                        session, "transport", {"target": above, "timeout_s": 10.0})
                    arm, _ = watch.fresh(arm.stamp_ns)
                    runs[name] = _run(session, name, {"approach": list(arm.ee_pose), "timeout_s": 10.0})

                # the bottle: the hand over the cap, the middle of its pinching fingers on the cap's axis,
                # coming down from 6 cm above (as tests/test_primitive_unscrew.py's hand_over_cap); the
                # bottle held where it stands by the scenario's fixture
                arm, truth = _reset(bus, watch, "held_bottle_2")
                cap = np.array(next(o.pose for o in truth.objects if o.name == truth.caps[0].name)[:3])
                rot = down_rotation(GRASP_YAW_RAD[SIDE])
                centre = np.array([*FINGERS_CENTRE[(KIND_OF_SIDE[SIDE], "pinch")], 0.0])
                over = cap + [0.0, 0.0, GRASP_HEIGHT_M[SIDE]] - rot @ centre
                quat = rot_to_quat(rot).tolist()
                above_cap = [*(over + [0.0, 0.0, PRE_GRASP_LIFT_M]).tolist(), *quat]
                runs["transport (over the cap)"] = _run(session, "transport", {
                    "target": [*over.tolist(), *quat], "waypoints": [above_cap], "timeout_s": 10.0})
                runs["unscrew"] = _run(session, "unscrew", {"timeout_s": 8.0})
            finally:
                watch.close()
    out: dict = {"lockstep ticks/s, idle cell + commander (no executor)": idle}
    for name, r in runs.items():
        rate = r["ticks"] / r["wall_s"] if r["ticks"] else 0.0
        out[f"{name}: ticks/s"] = rate
        out[f"{name}: ratio to idle"] = rate / idle
        out[f"{name}: event"] = r["event"]
        out[f"{name}: sim s / wall s"] = f"{r['sim_s']:.2f} / {r['wall_s']:.1f}"
    return out


# ------------------------------------------------------------------ part 2: robust vs naive grasp


def approach_errors(n: int, seed: int = GRASP_SEED) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` draws of (position error (3,) m, rotation error (3, 3)): |e| ~ U(0, max) per axis, random signs.

    Position errors are along the base axes; the rotation is Rx Ry Rz of the three angles, applied in
    the hand frame (for the top approach the hand's x and y are the base's up to sign).
    """
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        pos = rng.uniform(0.0, POS_ERROR_M, 3) * rng.choice([-1.0, 1.0], 3)
        ang = np.radians(rng.uniform(0.0, ROT_ERROR_DEG, 3)) * rng.choice([-1.0, 1.0], 3)
        rot = axis_angle((1, 0, 0), ang[0]) @ axis_angle((0, 1, 0), ang[1]) @ axis_angle((0, 0, 1), ang[2])
        out.append((pos, rot))
    return out


def grasp_success_rates(n: int | None = None, scenario: str = "grasp_cylinder", side: str = "right",
                        orientation_error: bool = True) -> dict:
    """Robust vs naive grasp over ``n`` perturbed approaches (the same draws for both).

    ``orientation_error=False`` keeps the draws' position errors and drops their rotations (an
    ablation: which part of the chapter's error the primitives do not absorb).
    """
    n = n if n is not None else (QUICK_APPROACHES if quick() else APPROACHES)
    errors = [(pos, rot if orientation_error else np.eye(3)) for pos, rot in approach_errors(n)]
    what = scenario if orientation_error else f"{scenario}, position error only"
    out: dict = {f"{what}: approaches": n}
    for label, cls in (("grasp", Grasp), ("naive_grasp", NaiveGrasp)):
        ok, sim_s, wall_s, events = 0, 0.0, 0.0, {}
        for err in errors:
            t0 = time.perf_counter()
            cell, run = run_grasp(scenario, side=side, cls=cls, approach_error=err)
            rel, rose = lift_relative_motion(cell, side)
            wall_s += time.perf_counter() - t0
            sim_s += cell.world.stamp_ns * 1e-9
            ok += int(rose >= ROSE_MIN_M and rel < HELD_REL_TOL_M)
            events[run.outcome.event] = events.get(run.outcome.event, 0) + 1
        out[f"{what}: {label} successes"] = ok
        out[f"{what}: {label} success rate"] = ok / n
        out[f"{what}: {label} events"] = json.dumps(events, sort_keys=True)
        out[f"{what}: {label} mean sim s per attempt"] = sim_s / n
        out[f"{what}: {label} mean wall s per attempt"] = wall_s / n
    return out


def run() -> dict:
    out = {**primitive_rates(), **grasp_success_rates()}
    if os.environ.get("MP_BENCH_GRASP_ABLATION", "") not in ("", "0"):  # some 8 more minutes
        out.update(grasp_success_rates(orientation_error=False))
    return out


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:60s} {v:10.3f}" if isinstance(v, float) else f"{k:60s} {v}")
