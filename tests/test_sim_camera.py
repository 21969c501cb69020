"""services/sim/camera.py: intrinsics, optical pose, depth geometry, EGL vs. ray casting, the GL fallback."""

from __future__ import annotations

import math
import threading
from pathlib import Path

import mujoco
import numpy as np
import pytest

import services.sim  # noqa: F401  (MUJOCO_GL=egl before MuJoCo picks a backend)
from common.messages import CameraRequest
from services.sim import camera as cam
from services.sim.camera import Camera, decode_depth, decode_rgb, intrinsics, optical_pose

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "mini_cell.xml"
PLANE_TOL_M = 2e-3  # a back-projected table pixel lies on the table plane
RENDERER_AGREE_TOL_M = 1e-3  # EGL and ray-cast depth of one table pixel
POSE_TOL = 1e-9
TABLE_GEOM = "table_top"


@pytest.fixture(scope="module")
def scene():
    model = mujoco.MjModel.from_xml_path(str(FIXTURE))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


@pytest.fixture(scope="module")
def gl_camera(scene):
    model, _ = scene
    try:
        c = Camera(model, renderer="gl")
        assert c.renderer != "raycast"
    except cam.CameraError as e:
        pytest.skip(f"no OpenGL context on this machine: {e}")
    yield c
    c.close()


def back_project(snap, depth: np.ndarray) -> np.ndarray:
    """(h, w, 3) base-frame points of every pixel, with the snapshot's own intrinsics and pose."""
    v, u = np.mgrid[0:snap.height, 0:snap.width].astype(float)
    local = np.stack([(u - snap.cx) / snap.fx * depth, (v - snap.cy) / snap.fy * depth, depth], axis=-1)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, np.array(snap.pose[3:]))
    return local @ rot.reshape(3, 3).T + np.array(snap.pose[:3])


def table_pixels(model, data, snap) -> tuple[np.ndarray, float]:
    """Mask of pixels whose ray hits the table top's upper face (eroded by a pixel), and that face's z."""
    c = Camera(model, renderer="raycast")
    rays = c.intr.rays()
    pos, rot = optical_pose(model, data)
    n = len(rays)
    geom, dist, normal = np.zeros(n, np.int32), np.zeros(n), np.zeros(3 * n)
    mujoco.mj_multiRay(model, data, pos, (rays @ rot.T).ravel(), None, True, -1, geom, dist, normal, n, 100.0)
    top = (geom == model.geom(TABLE_GEOM).id) & (normal.reshape(n, 3)[:, 2] > 0.99)
    mask = top.reshape(snap.height, snap.width)
    eroded = mask.copy()
    inner = mask[1:-1, 1:-1]
    eroded[1:-1, 1:-1] = inner & mask[:-2, 1:-1] & mask[2:, 1:-1] & mask[1:-1, :-2] & mask[1:-1, 2:]
    g = model.geom(TABLE_GEOM).id
    z_top = data.geom_xpos[g, 2] + model.geom_size[g, 2]
    return eroded, float(z_top)


def test_intrinsics_follow_fovy_and_resolution(scene):
    model, _ = scene
    i = intrinsics(model)
    assert (i.width, i.height) == (320, 240)
    assert i.fy == pytest.approx(120 / math.tan(math.radians(22.5)))
    assert i.fx == i.fy and (i.cx, i.cy) == (159.5, 119.5)


def test_unknown_camera_is_named(scene):
    with pytest.raises(cam.CameraError, match="no camera 'nope'"):
        intrinsics(scene[0], "nope")


def test_optical_frame_looks_along_the_camera(scene):
    model, data = scene
    snap = Camera(model, renderer="raycast").snapshot(data, 7)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, np.array(snap.pose[3:]))
    rot = rot.reshape(3, 3)
    mj = data.cam_xmat[model.camera("head_rgbd").id].reshape(3, 3)
    np.testing.assert_allclose(rot[:, 2], -mj[:, 2], atol=POSE_TOL)  # forward: MuJoCo's -z
    np.testing.assert_allclose(rot[:, 1], -mj[:, 1], atol=POSE_TOL)  # down: MuJoCo's -y
    np.testing.assert_allclose(rot[:, 0], mj[:, 0], atol=POSE_TOL)
    assert snap.stamp_ns == 7 and snap.camera == "head_rgbd"


@pytest.mark.parametrize("renderer", ["gl", "raycast"])
def test_table_pixels_back_project_onto_the_table_plane(scene, gl_camera, renderer):
    model, data = scene
    c = gl_camera if renderer == "gl" else Camera(model, renderer="raycast")
    snap = c.snapshot(data, 0)
    depth = decode_depth(snap)
    assert depth.dtype == np.float32 and depth.shape == (240, 320)
    mask, z_top = table_pixels(model, data, snap)
    assert mask.sum() > 0.2 * mask.size  # the table fills a good part of the view
    points = back_project(snap, depth.astype(float))
    err = np.abs(points[mask][:, 2] - z_top)
    assert err.max() < PLANE_TOL_M, f"{renderer}: worst table pixel {err.max() * 1e3:.2f} mm off the plane"


def test_egl_and_raycast_depth_agree_on_the_table(scene, gl_camera):
    model, data = scene
    gl = decode_depth(gl_camera.snapshot(data, 0))
    ray = decode_depth(Camera(model, renderer="raycast").snapshot(data, 0))
    mask, _ = table_pixels(model, data, gl_camera.snapshot(data, 0))
    diff = np.abs(gl[mask] - ray[mask])
    assert diff.max() < RENDERER_AGREE_TOL_M, f"worst {diff.max() * 1e3:.3f} mm"


def test_rgb_shows_the_table_colour(scene, gl_camera):
    model, data = scene
    table = model.geom_rgba[model.geom(TABLE_GEOM).id, :3]
    for c in (gl_camera, Camera(model, renderer="raycast")):
        snap = c.snapshot(data, 0)
        mask, _ = table_pixels(model, data, snap)
        mean = decode_rgb(snap)[mask].mean(axis=0) / 255.0
        # hue of the table (brightness depends on the lighting): the direction of the colour vector
        cos = mean @ table / (np.linalg.norm(mean) * np.linalg.norm(table))
        assert cos > 0.98, (c.renderer, mean, table)


@pytest.mark.parametrize("renderer", ["gl", "raycast"])
def test_no_return_is_zero_depth(gl_camera, renderer):
    spec = mujoco.MjSpec.from_file(str(FIXTURE))
    spec.delete(spec.geom("floor"))  # the sky above the horizon, and below the table too
    bare = spec.compile()
    d = mujoco.MjData(bare)
    mujoco.mj_forward(bare, d)
    c = Camera(bare, renderer=renderer)
    depth = decode_depth(c.snapshot(d, 0))
    c.close()
    assert (depth == 0).any() and (depth > 0).any()
    assert depth.max() < 3.0  # nothing but the table (and the arm) is in view: every return is near


def test_only_what_is_asked_is_filled(scene):
    model, data = scene
    snap = Camera(model, renderer="raycast").snapshot(data, 0, rgb=False, depth=True)
    assert snap.rgb == b"" and len(snap.depth) == 4 * 320 * 240


def test_falls_back_to_raycast_without_gl(scene, monkeypatch):
    def no_gl(*args, **kwargs):
        raise RuntimeError("Cannot initialize a EGL device display")

    monkeypatch.setattr(mujoco, "Renderer", no_gl)
    model, data = scene
    c = Camera(model, renderer="auto")
    snap = c.snapshot(data, 0)
    assert snap.renderer == "raycast" and (decode_depth(snap) > 0).any()
    with pytest.raises(cam.CameraError, match="no OpenGL context"):
        Camera(model, renderer="gl").snapshot(data, 0)


# ------------------------------------------------------------------ the real torso


@pytest.fixture(scope="module")
def torso_scene():
    cell = pytest.importorskip("common.cell")
    model = cell.build_cell("torso")
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "head_rgbd") < 0:
        pytest.skip("the torso has no head_rgbd camera yet")
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def test_torso_head_camera_intrinsics_match_the_model(torso_scene):
    model, _ = torso_scene
    i = intrinsics(model)
    given = cam.custom_numeric(model, "head_rgbd_intrinsics")
    np.testing.assert_allclose([i.width, i.height, i.fx, i.fy, i.cx, i.cy], given, atol=cam.INTRINSICS_TOL_PX)


def test_torso_head_camera_sees_the_table_in_both_renderers(torso_scene, gl_camera):
    model, data = torso_scene
    depths = {}
    for renderer in ("gl", "raycast"):
        c = Camera(model, renderer=renderer)
        snap = c.snapshot(data, 0)
        c.close()
        mask, z_top = table_pixels(model, data, snap)
        assert mask.sum() > 0.2 * mask.size
        depths[renderer] = decode_depth(snap)
        err = np.abs(back_project(snap, depths[renderer].astype(float))[mask][:, 2] - z_top)
        assert err.max() < PLANE_TOL_M, f"{renderer}: worst table pixel {err.max() * 1e3:.2f} mm off"
    diff = np.abs(depths["gl"] - depths["raycast"])[mask]
    assert diff.max() < RENDERER_AGREE_TOL_M, f"worst {diff.max() * 1e3:.3f} mm"


def test_worker_renders_the_state_at_submission(scene):
    model, data0 = scene
    data = mujoco.MjData(model)
    mujoco.mj_copyData(data, model, data0)
    expected = decode_depth(Camera(model, renderer="raycast").snapshot(data, 3))
    worker = cam.CameraWorker(renderer="raycast")
    results = []
    done = threading.Event()

    def collect(result):
        results.append(result)
        if len(results) == 2:
            done.set()

    worker.submit(model, data, 3, "head_rgbd", CameraRequest(), collect)
    # the world steps on at once: lift the cube out of view; the queued frame must not see it
    data.qpos[model.joint("obj_cube").qposadr[0] + 2] += 5.0
    mujoco.mj_forward(model, data)
    worker.submit(model, data, 4, "nope", CameraRequest(), collect)
    assert done.wait(10.0)
    worker.close()
    snap, error = results
    assert snap.stamp_ns == 3
    np.testing.assert_array_equal(decode_depth(snap), expected)
    assert isinstance(error, cam.CameraError) and "nope" in str(error)
    assert not worker.busy
