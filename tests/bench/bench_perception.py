"""Benchmark of the perception pipeline (no Zenoh): snapshot-to-approach latency vs. Open3D alone.

Run: ``python -m tests.bench.bench_perception`` (``make bench`` runs it after the others).  On one
rendered snapshot of each scene it times, p50 / p99 wall ms over ``REPEATS`` runs:

* ``pipeline``: :func:`snapshot_cloud` + :func:`detect` (back-projection, pass-through, voxel thinning,
  RANSAC plane, DBSCAN, PCA, approaches): what a ``perception/detect`` query costs after the snapshot;
* ``open3d``: Open3D's ``segment_plane`` + ``cluster_dbscan`` alone, on the same thinned cloud the
  pipeline clusters (the floor of what the pipeline could cost with these two algorithms);
* ``open3d_full``: the same two on the pass-through cloud without thinning.

Open3D runs on one thread, as in the service.  The machine is shared and noisy: compare the ratios of
one run.
"""

from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")  # before MuJoCo is imported: it picks its GL backend then
os.environ.setdefault("OMP_NUM_THREADS", "1")  # as the service runs Open3D (services/perception/__main__.py)

import numpy as np  # noqa: E402
import open3d as o3d  # noqa: E402

from common.scenario import load_scenario  # noqa: E402
from services.perception import pipeline as P  # noqa: E402
from services.sim.camera import Camera  # noqa: E402
from services.sim.world import World  # noqa: E402

REPEATS = 30
TABLE_BOUNDS = ([0.28, -0.3, 0.7], [0.75, 0.3, 1.0])


def _box_bounds(seed: int) -> tuple[list[float], list[float]]:
    box = load_scenario("empty_box", seed).box
    x, y, z = box.pose[:3]
    ix, iy, _ = box.inner_size
    floor, inset = z + box.wall, 0.015
    return ([x - ix / 2 + inset, y - iy / 2 + inset, floor - 0.02],
            [x + ix / 2 - inset, y + iy / 2 - inset, floor + 0.3])


def _snapshot(scenario: str, seed: int):
    world = World(scenario=scenario, seed=seed)
    cam = Camera(world.model)
    snap = cam.snapshot(world.data, world.stamp_ns)
    renderer = cam.renderer
    cam.close()
    return snap, renderer


def _percentiles(times_s: list[float]) -> tuple[float, float]:
    ms = 1e3 * np.asarray(times_s)
    return float(np.percentile(ms, 50)), float(np.percentile(ms, 99))


def _time(fn, repeats: int = REPEATS) -> tuple[float, float]:
    fn()  # warm-up
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return _percentiles(out)


def _open3d_alone(points: np.ndarray) -> None:
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    _, inliers = pcd.segment_plane(P.PLANE_DIST_M, P.PLANE_RANSAC_N, P.PLANE_ITERATIONS)
    rest = pcd.select_by_index(inliers, invert=True)
    rest.cluster_dbscan(P.DBSCAN_EPS_M, P.DBSCAN_MIN_POINTS, print_progress=False)


def bench_scene(scenario: str, seed: int, bounds) -> dict:
    """Latencies on one scene; keys prefixed by the scene's name."""
    snap, renderer = _snapshot(scenario, seed)
    pts, pix = P.snapshot_cloud(snap)
    seg, clusters = P.detect(pts, pix, *bounds, seed=seed)
    inside = pts[P.crop(pts, *P.check_bounds(*bounds))]
    thinned = inside[P.voxel_indices(inside)]
    results = {}

    def pipeline() -> None:
        p, i = P.snapshot_cloud(snap)
        P.detect(p, i, *bounds, seed=seed)

    for name, fn in (("pipeline", pipeline), ("open3d", lambda: _open3d_alone(thinned)),
                     ("open3d_full", lambda: _open3d_alone(inside))):
        p50, p99 = _time(fn)
        results[f"{scenario}: {name} p50 ms"] = p50
        results[f"{scenario}: {name} p99 ms"] = p99
    results[f"{scenario}: points in bounds / thinned / clustered"] = \
        f"{len(inside)}/{len(thinned)}/{int((seg.labels >= 0).sum())}"
    results[f"{scenario}: clusters (renderer {renderer})"] = len(clusters)
    results[f"{scenario}: pipeline / open3d (p50)"] = results[f"{scenario}: pipeline p50 ms"] / max(
        results[f"{scenario}: open3d p50 ms"], 1e-9)
    return results


def run() -> dict:
    out = {}
    out.update(bench_scene("empty_box", 0, _box_bounds(0)))
    out.update(bench_scene("clear_table", 0, TABLE_BOUNDS))
    return out


def main() -> int:
    print("== perception (tests.bench.bench_perception)", flush=True)
    t0 = time.time()
    for k, v in run().items():
        print(f"  {k:62s} {v:12.3f}" if isinstance(v, float) else f"  {k:62s} {v!s:>12}")
    print(f"  ({time.time() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
