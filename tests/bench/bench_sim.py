"""Benchmark of the sim's world (no Zenoh): physics steps per second of the torso, camera latency.

Run: ``python -m tests.bench.bench_sim`` (or ``python tests/bench/bench_sim.py``).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before MuJoCo is imported: it picks its GL backend then

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from common import codec  # noqa: E402
from common.messages import ArmHwCommand  # noqa: E402
from services.sim.camera import HEAD_CAMERA, Camera  # noqa: E402
from services.sim.world import World  # noqa: E402

FIXTURE = Path(__file__).resolve().parent.parent / "fixtures" / "mini_cell.xml"
TICKS = 1000  # 2 s of sim time at 500 Hz
SNAPSHOTS = 20


def physics(world: World, ticks: int = TICKS) -> float:
    """Physics steps per second of wall time while every arm follows a joint velocity command."""
    qd = 0.05 * np.ones(7)
    t0 = time.perf_counter()
    for _ in range(ticks):
        for side in world.arms:
            world.apply_arm(ArmHwCommand(world.stamp_ns, world.tick, side, tuple(qd)))
        world.step_tick()
    return ticks * world.substeps / (time.perf_counter() - t0)


def ticks_with_states(world: World, ticks: int = TICKS) -> float:
    """Ticks per second including what the service adds: every device state built and encoded."""
    t0 = time.perf_counter()
    for _ in range(ticks):
        for side in world.arms:
            codec.encode(world.arm_hw_state(side))
        for side in world.hands:
            codec.encode(world.hand_hw_state(side))
        world.step_tick()
    return ticks / (time.perf_counter() - t0)


def camera_latency(model: mujoco.MjModel, data: mujoco.MjData, renderer: str) -> dict:
    """p50 / p99 wall ms of an RGB-D snapshot (after one warm-up frame: context and shaders)."""
    cam = Camera(model, HEAD_CAMERA, renderer=renderer)
    try:
        cam.snapshot(data, 0)
    except Exception as e:  # noqa: BLE001 -- a machine without GL still benches the ray caster
        return {"renderer": renderer, "error": str(e)}
    times = []
    for _ in range(SNAPSHOTS):
        t0 = time.perf_counter()
        cam.snapshot(data, 0)
        times.append(time.perf_counter() - t0)
    name = cam.renderer
    cam.close()
    ms = 1e3 * np.array(times)
    return {"renderer": name, "p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
            "size": f"{cam.intr.width}x{cam.intr.height}"}


def run() -> dict:
    world = World(cell="torso", scenario="empty")
    out = {"model": "torso", "substeps_per_tick": world.substeps,
           "physics_steps_per_s": physics(world), "ticks_with_states_per_s": ticks_with_states(world)}
    cam_model = world.model
    if mujoco.mj_name2id(cam_model, mujoco.mjtObj.mjOBJ_CAMERA, HEAD_CAMERA) < 0:
        cam_model = mujoco.MjModel.from_xml_path(str(FIXTURE))  # the torso has no camera yet
    data = mujoco.MjData(cam_model)
    if cam_model is world.model:
        data = world.data
    mujoco.mj_forward(cam_model, data)
    out["camera_model"] = "torso" if cam_model is world.model else "mini_cell fixture"
    out["camera_gl"] = camera_latency(cam_model, data, "gl")
    out["camera_raycast"] = camera_latency(cam_model, data, "raycast")
    return out


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
