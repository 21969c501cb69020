"""Benchmark of the recorder's writer: messages/s and bytes on disk, per message kind.

``python -m services.recorder.bench [--seconds S]`` feeds the writer thread (no bus) with
typical samples and prints one line per kind: the writer's sustained rate, the file
size and the compression ratio.  The writer decodes every sample with the project's
codec, so this is the recorder's ceiling on one core.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

from common import codec, keys
from common.messages import ArmState, CameraSnapshot, HandHwState
from services.recorder.writer import McapRecorder

CELL = "bench"
KINECT_W, KINECT_H = 640, 480


def _arm(i: int) -> ArmState:
    return ArmState(stamp_ns=i * 2_000_000, tick=i, side="right", q=tuple(np.sin(i * 1e-3 + np.arange(7))),
                    qd=tuple(np.cos(i * 1e-3 + np.arange(7))), ee_pose=(0.5, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0),
                    wrench=tuple(np.random.default_rng(i).normal(size=6)), wrench_base=(0.0,) * 6,
                    mode="twist", limited=False)


def _hand(i: int) -> HandHwState:
    rng = np.random.default_rng(i)
    return HandHwState(stamp_ns=i * 2_000_000, tick=i, side="right",
                       joint_names=tuple(f"j{k}" for k in range(8)), q=tuple(rng.normal(size=8)),
                       qd=(0.0,) * 8, effort=(0.0,) * 8,
                       pad_names=("f1", "f2", "f3"), pad_shapes=((6, 14),) * 3,
                       taxels=tuple(tuple(rng.random(84)) for _ in range(3)))


def _camera(i: int) -> CameraSnapshot:
    """A smooth synthetic scene (gradients + mild noise), so compression is not that of pure noise."""
    rng = np.random.default_rng(i)
    v, u = np.mgrid[0:KINECT_H, 0:KINECT_W]
    rgb = np.stack([u * 255 // KINECT_W, v * 255 // KINECT_H, (u + v + 8 * i) % 256], axis=-1)
    rgb = (rgb + rng.integers(0, 4, rgb.shape)).clip(0, 255).astype(np.uint8)
    depth = (1.0 + 0.001 * v + 0.0005 * u).astype(np.float32)
    return CameraSnapshot(stamp_ns=i * 33_000_000, camera="head", width=KINECT_W, height=KINECT_H, fx=525.0,
                          fy=525.0, cx=319.5, cy=239.5, pose=(0.0, 0.0, 1.3, 1.0, 0.0, 0.0, 0.0),
                          rgb=rgb.tobytes(), depth=depth.tobytes(), renderer="raycast")


KINDS = {
    "ArmState": (keys.arm_state(CELL, "right"), _arm),
    "HandHwState(3x84 taxels)": (keys.hw_hand_state(CELL, "right"), _hand),
    "CameraSnapshot(640x480)": (keys.camera_stream(CELL, "head"), _camera),
}


def measure_kind(name: str, seconds: float, out_dir: str) -> tuple[float, float, float, float]:
    """(messages/s, MB/s in, file MB, compression ratio) of the writer for one message kind."""
    key, make = KINDS[name]
    samples = [make(i) for i in range(8)]
    encoded = [(str(codec.encoding(m)), codec.encode(m)) for m in samples]
    path = os.path.join(out_dir, f"{name.split('(')[0]}.mcap")
    rec = McapRecorder(path, {"bench": name}, queue_size=64)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        enc, payload = encoded[n % len(encoded)]
        rec.put_sample(key, enc, payload, time.time_ns(), block=True)  # the writer sets the pace
        n += 1
    rec.close()
    dt = time.perf_counter() - t0
    raw = sum(len(p) for _, p in encoded) / len(encoded) * n
    size = os.path.getsize(path)
    return n / dt, raw / dt / 1e6, size / 1e6, raw / max(size, 1)


def bench_kind(name: str, seconds: float, out_dir: str) -> str:
    rate, mbps, size_mb, ratio = measure_kind(name, seconds, out_dir)
    return (f"{name:<26} {rate:10.0f} msg/s  {mbps:8.1f} MB/s in  file {size_mb:8.2f} MB"
            f"  ratio {ratio:5.2f}")


def run(seconds: float = 2.0) -> dict:
    """Figures for ``make bench``."""
    out = {}
    with tempfile.TemporaryDirectory() as d:
        for name in KINDS:
            rate, mbps, _size, ratio = measure_kind(name, seconds, d)
            out[f"recorder writer {name} msg/s"] = rate
            out[f"recorder writer {name} compression ratio"] = ratio
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.recorder.bench", description=__doc__)
    p.add_argument("--seconds", type=float, default=2.0, help="wall seconds per message kind")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        for name in KINDS:
            print(bench_kind(name, args.seconds, d), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
