"""The head RGB-D camera: snapshots of a MuJoCo camera as :class:`~common.messages.CameraSnapshot`.

Two renderers give the same geometry:

* ``egl`` (or ``osmesa``): :class:`mujoco.Renderer`, RGB and the linearised depth buffer;
* ``raycast``: one :func:`mujoco.mj_multiRay` ray per pixel centre, no OpenGL at all; RGB is then the
  geoms' colours shaded by the surface normals (a stand-in picture, the depth is exact).

Depth is metres along the optical axis (``z`` of the OpenCV optical frame), float32, 0 where nothing
is hit.  Intrinsics follow the pixel-index convention of OpenCV: pixel ``(u, v)`` (column, row) sees the
ray through ``((u - cx) / fx, (v - cy) / fy, 1)``, so ``cx = (width - 1) / 2`` for MuJoCo's centred
principal point, and ``fy = (height / 2) / tan(fovy / 2)`` with square pixels.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import queue
import threading
from collections.abc import Callable

import mujoco
import numpy as np

from common.messages import CameraRequest, CameraSnapshot
from services.sim.world import custom_numeric

log = logging.getLogger(__name__)

HEAD_CAMERA = "head_rgbd"
DEFAULT_SIZE = (640, 480)
#: Pixels further than this fraction of the far clipping plane are "no return".
FAR_FRACTION = 0.999
#: Allowed disagreement between the ``<cam>_intrinsics`` numeric and the camera's fovy, px.
INTRINSICS_TOL_PX = 1.0
RENDERERS = ("auto", "gl", "raycast")
_SKY_RGB = np.array([46, 52, 64], dtype=float)
_AMBIENT = 0.35


class CameraError(RuntimeError):
    """The camera cannot be used as asked (no such camera, no GL when GL was required)."""


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics, pixels; ``(u, v) = (fx x/z + cx, fy y/z + cy)`` with pixel indices."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def rays(self) -> np.ndarray:
        """Ray of every pixel centre in the optical frame, z = 1.

        Returns:
            (height * width, 3) float64, row-major pixels.
        """
        u, v = np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height, dtype=float))
        x = (u.ravel() - self.cx) / self.fx
        y = (v.ravel() - self.cy) / self.fy
        return np.stack([x, y, np.ones_like(x)], axis=1)


def intrinsics(model: mujoco.MjModel, name: str = HEAD_CAMERA) -> Intrinsics:
    """Intrinsics of camera ``name`` from its fovy and resolution.

    The resolution is the ``<name>_intrinsics`` custom numeric's ``[width, height, ...]`` when present,
    else the camera's ``resolution``, else 640 x 480.  The numeric's focal lengths and principal point
    are checked against the fovy (a warning when they disagree by more than ``INTRINSICS_TOL_PX``):
    the rendered picture follows the fovy, so the computed values are the ones published.

    Raises:
        CameraError: no such camera.
    """
    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if cid < 0:
        raise CameraError(f"no camera {name!r} in the model")
    numeric = custom_numeric(model, f"{name}_intrinsics")
    if numeric is not None and numeric.size >= 2:
        width, height = int(numeric[0]), int(numeric[1])
    elif model.cam_resolution[cid, 0] > 1 and model.cam_resolution[cid, 1] > 1:
        width, height = (int(v) for v in model.cam_resolution[cid])
    else:
        width, height = DEFAULT_SIZE
    f = 0.5 * height / math.tan(math.radians(model.cam_fovy[cid]) / 2)
    intr = Intrinsics(width=width, height=height, fx=f, fy=f, cx=(width - 1) / 2, cy=(height - 1) / 2)
    if numeric is not None and numeric.size >= 6:
        given = numeric[2:6]
        computed = np.array([intr.fx, intr.fy, intr.cx, intr.cy])
        if np.max(np.abs(given - computed)) > INTRINSICS_TOL_PX:
            log.warning("camera %s: %s_intrinsics %s disagree with fovy %.3f deg (%s); publishing the latter",
                        name, name, given.tolist(), model.cam_fovy[cid], computed.round(3).tolist())
    return intr


def optical_pose(model: mujoco.MjModel, data: mujoco.MjData, name: str = HEAD_CAMERA):
    """The OpenCV optical frame (x right, y down, z forward) of a camera in the world frame.

    Returns:
        (position (3,), rotation (3, 3) whose columns are the optical axes in the world frame).
    """
    cid = model.camera(name).id
    # MuJoCo's camera looks along -z with y up: the optical frame is it turned half a turn about x.
    rot = data.cam_xmat[cid].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
    return data.cam_xpos[cid].copy(), rot


def _pose_tuple(pos: np.ndarray, rot: np.ndarray) -> tuple[float, ...]:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.ravel())
    return tuple(np.concatenate([pos, quat]).tolist())


def geom_colours(model: mujoco.MjModel) -> np.ndarray:
    """Flat colour of every geom for the ray caster: its material's (times the mean of the material's
    texture, if any), else its own rgba.

    Returns:
        (ngeom, 3) float in 0..1.
    """
    colours = model.geom_rgba[:, :3].copy()
    role = int(mujoco.mjtTextureRole.mjTEXROLE_RGB)
    for g in range(model.ngeom):
        mat = model.geom_matid[g]
        if mat < 0:
            continue
        colours[g] = model.mat_rgba[mat, :3]
        tex = model.mat_texid[mat, role]
        if tex >= 0 and model.tex_nchannel[tex] >= 3:
            channels = model.tex_nchannel[tex]
            n = model.tex_width[tex] * model.tex_height[tex] * channels
            pixels = model.tex_data[model.tex_adr[tex]:model.tex_adr[tex] + n].reshape(-1, channels)
            colours[g] *= pixels[:, :3].mean(axis=0) / 255.0
    return colours


def _scene_option() -> mujoco.MjvOption:
    opt = mujoco.MjvOption()
    # sites (taxels, frames) are not seen by the ray caster; hide them so both renderers agree
    opt.sitegroup[:] = 0
    return opt


class Camera:
    """Snapshots of one MuJoCo camera.

    Args:
        model: the cell's model.
        name: camera name.
        renderer: ``auto`` (OpenGL if a context can be made, else ray casting), ``gl`` (OpenGL or
            :class:`CameraError`) or ``raycast``.
    """

    def __init__(self, model: mujoco.MjModel, name: str = HEAD_CAMERA, renderer: str = "auto"):
        if renderer not in RENDERERS:
            raise CameraError(f"renderer {renderer!r} is not one of {RENDERERS}")
        self.model = model
        self.name = name
        self.intr = intrinsics(model, name)
        self._want = renderer
        self._gl: mujoco.Renderer | None = None
        self._gl_failed = renderer == "raycast"
        self._opt = _scene_option()
        self._rays = self.intr.rays()
        self._far = model.vis.map.zfar * model.stat.extent
        self._colours = geom_colours(model)

    @property
    def renderer(self) -> str:
        """``egl`` | ``osmesa`` | ``glfw`` once OpenGL works, ``raycast`` otherwise."""
        self._ensure_gl()
        return "raycast" if self._gl is None else (os.environ.get("MUJOCO_GL") or "glfw").lower()

    def _ensure_gl(self) -> None:
        if self._gl is not None or self._gl_failed:
            return
        try:
            self._gl = mujoco.Renderer(self.model, height=self.intr.height, width=self.intr.width)
        except Exception as e:  # noqa: BLE001 -- any GL failure means: fall back to rays
            self._gl_failed = True
            if self._want == "gl":
                gl = os.environ.get("MUJOCO_GL")
                raise CameraError(f"camera {self.name}: no OpenGL context ({e}); MUJOCO_GL={gl!r} must name "
                                  "a working backend (egl, osmesa) before MuJoCo is first imported") from e
            log.warning("camera %s: no OpenGL context (%s); depth by ray casting", self.name, e)

    def snapshot(self, data: mujoco.MjData, stamp_ns: int, rgb: bool = True,
                 depth: bool = True) -> CameraSnapshot:
        """One RGB-D frame of the current state (``data`` after ``mj_forward``).

        Args:
            data: the world's MjData (kinematics up to date).
            stamp_ns: sim time of the frame.
            rgb, depth: what to fill; a part not asked for is empty bytes.
        """
        self._ensure_gl()
        if self._gl is not None:
            img, dep = self._render_gl(data, rgb, depth)
        else:
            img, dep = self._render_rays(data, rgb, depth)
        pos, rot = optical_pose(self.model, data, self.name)
        i = self.intr
        return CameraSnapshot(stamp_ns=int(stamp_ns), camera=self.name, width=i.width, height=i.height,
                              fx=i.fx, fy=i.fy, cx=i.cx, cy=i.cy, pose=_pose_tuple(pos, rot),
                              rgb=img.tobytes() if img is not None else b"",
                              depth=dep.tobytes() if dep is not None else b"", renderer=self.renderer)

    def _render_gl(self, data: mujoco.MjData, rgb: bool, depth: bool):
        r = self._gl
        r.update_scene(data, camera=self.name, scene_option=self._opt)
        img = dep = None
        if rgb:
            img = r.render()
        if depth:
            r.enable_depth_rendering()
            try:
                dep = r.render().astype(np.float32)
            finally:
                r.disable_depth_rendering()
            dep[dep >= FAR_FRACTION * self._far] = 0.0
        return img, dep

    def _render_rays(self, data: mujoco.MjData, rgb: bool, depth: bool):
        m = self.model
        pos, rot = optical_pose(m, data, self.name)
        n = self._rays.shape[0]
        vec = np.ascontiguousarray(self._rays @ rot.T)
        geom = np.zeros(n, dtype=np.int32)
        dist = np.zeros(n)
        normal = np.zeros(3 * n) if rgb else None
        # with z = 1 ray vectors, the hit parameter is the depth along the optical axis
        groups = np.asarray(self._opt.geomgroup, dtype=np.uint8)
        mujoco.mj_multiRay(m, data, pos, vec.ravel(), groups, True, -1, geom, dist, normal, n, self._far)
        hit = geom >= 0
        h, w = self.intr.height, self.intr.width
        dep = np.where(hit, dist, 0.0).astype(np.float32).reshape(h, w) if depth else None
        img = self._shade(vec, geom, normal.reshape(n, 3), hit).reshape(h, w, 3) if rgb else None
        return img, dep

    def _shade(self, vec: np.ndarray, geom: np.ndarray, normal: np.ndarray, hit: np.ndarray) -> np.ndarray:
        """Geom colours lit from the camera (Lambert, plus ambient), sky where nothing is hit."""
        colour = np.tile(_SKY_RGB, (len(geom), 1))
        unit = vec[hit] / np.linalg.norm(vec[hit], axis=1, keepdims=True)
        lambert = np.abs(np.sum(normal[hit] * unit, axis=1))
        colour[hit] = 255.0 * self._colours[geom[hit]] * (_AMBIENT + (1 - _AMBIENT) * lambert)[:, None]
        return np.clip(colour, 0, 255).astype(np.uint8)

    def close(self) -> None:
        if self._gl is not None:
            self._gl.close()
            self._gl = None


Done = Callable[[CameraSnapshot | Exception], None]


class CameraWorker:
    """Renders snapshots in a thread of its own, from copies of the world's data.

    The thread owns the OpenGL contexts (a context is current in one thread), and rendering releases
    the GIL: the sim's loop goes on ticking while a frame is drawn.  A job carries the model it belongs
    to; after a reset (a new model) the worker makes new cameras.

    Args:
        renderer: as for :class:`Camera`.
    """

    def __init__(self, renderer: str = "auto"):
        self.renderer = renderer
        self._jobs: queue.Queue = queue.Queue()
        self._pending = 0
        self._lock = threading.Lock()
        self._cameras: dict[str, Camera] = {}
        self._model: mujoco.MjModel | None = None
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)
        self._thread.start()

    @property
    def busy(self) -> bool:
        """A frame is being drawn or waits to be."""
        with self._lock:
            return self._pending > 0

    def submit(self, model: mujoco.MjModel, data: mujoco.MjData, stamp_ns: int, camera: str,
               request: CameraRequest, done: Done) -> None:
        """Queue a snapshot of ``data`` as it is now; ``done`` gets the snapshot or the error, in the worker.

        The data is copied here (tens of microseconds), so the caller may step on at once.
        """
        copy = mujoco.MjData(model)
        mujoco.mj_copyData(copy, model, data)
        with self._lock:
            self._pending += 1
        self._jobs.put((model, copy, stamp_ns, camera, request, done))

    def _camera(self, model: mujoco.MjModel, name: str) -> Camera:
        if model is not self._model:
            self._close_cameras()
            self._model = model
        if name not in self._cameras:
            self._cameras[name] = Camera(model, name, renderer=self.renderer)
        return self._cameras[name]

    def _run(self) -> None:
        while (job := self._jobs.get()) is not None:
            model, data, stamp_ns, name, req, done = job
            try:
                result = self._camera(model, name).snapshot(data, stamp_ns, req.rgb, req.depth)
            except Exception as e:  # noqa: BLE001 -- the caller is told; the worker serves on
                log.exception("camera %s: snapshot failed", name)
                result = e
            try:
                done(result)
            except Exception:  # noqa: BLE001
                log.exception("camera %s: delivering the snapshot failed", name)
            finally:
                with self._lock:
                    self._pending -= 1
        self._close_cameras()

    def _close_cameras(self) -> None:
        for c in self._cameras.values():
            c.close()
        self._cameras.clear()

    def close(self, timeout_s: float = 5.0) -> None:
        """Finish the queued frames and stop the thread."""
        self._jobs.put(None)
        self._thread.join(timeout_s)


def decode_depth(snap: CameraSnapshot) -> np.ndarray:
    """(height, width) float32 metres of a snapshot."""
    return np.frombuffer(snap.depth, dtype=np.float32).reshape(snap.height, snap.width)


def decode_rgb(snap: CameraSnapshot) -> np.ndarray:
    """(height, width, 3) uint8 of a snapshot."""
    return np.frombuffer(snap.rgb, dtype=np.uint8).reshape(snap.height, snap.width, 3)
