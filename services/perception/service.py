"""The perception process: ``perception/detect`` and ``perception/cap`` over one head-camera snapshot each.

Queries are queued by the Zenoh callbacks and answered by :meth:`Perception.serve` in the service's own
thread (asking the sim's camera for a snapshot takes a round trip and a render, the pipeline some
100 ms): the callback thread is never blocked.  Every failure (a malformed request, bad bounds, no
camera answer, nothing inside the bounds, no support plane) is answered as a reply with ``error`` set,
naming what is wrong; the service serves on.  After every query answered from a snapshot an
:class:`AnnotatedImage` is published (clusters tinted, centroids and approach axes drawn, a caption).
"""

from __future__ import annotations

import logging
import queue
import re
import threading
import time
from collections.abc import Callable, Sequence
from functools import partial

import cv2
import numpy as np
import zenoh

from common import codec, keys
from common.geometry import quat_to_rot
from common.messages import (
    AnnotatedImage,
    CameraRequest,
    CameraSnapshot,
    CapReply,
    CapRequest,
    DetectReply,
    DetectRequest,
    ObjectCluster,
)
from common.service import Bus, reply, serve_queued
from services.perception import pipeline as P

NAME = "perception"
CAMERA_TIMEOUT_S = 5.0
#: Queries waiting beyond this are answered at once with an error (the service is overloaded).
QUEUE_SIZE = 16
JPEG_QUALITY = 85
AXIS_LEN_M = 0.04  # drawn length of an approach's hand axes
_CAMERA_RE = re.compile(r"^[A-Za-z0-9_\-]+$")
_PALETTE = ((230, 25, 75), (60, 180, 75), (0, 130, 200), (245, 130, 48), (145, 30, 180), (70, 240, 240),
            (240, 50, 230), (210, 245, 60), (250, 190, 212), (0, 128, 128))

log = logging.getLogger(NAME)

Snapshotter = Callable[[str], CameraSnapshot]


class Perception:
    """Queryables ``perception/detect`` and ``perception/cap`` of one cell, answered from :meth:`serve`.

    Args:
        session: the open Zenoh session.
        cell: cell id.
        camera_timeout_s: how long to wait for the sim's snapshot, s.
        snapshot: override of the snapshot source (camera name -> snapshot), for tests.
    """

    def __init__(self, session: zenoh.Session, cell: str, camera_timeout_s: float = CAMERA_TIMEOUT_S,
                 snapshot: Snapshotter | None = None):
        self.cell = cell
        self.bus = Bus(session)
        self.camera_timeout_s = camera_timeout_s
        self.looker = Looker(snapshot or self._query_camera)
        self.requests: queue.Queue = queue.Queue(maxsize=QUEUE_SIZE)
        self.answered = 0
        self.decls = [
            session.declare_queryable(keys.perception_detect(cell), self._enqueue("detect")),
            session.declare_queryable(keys.perception_cap(cell), self._enqueue("cap")),
        ]

    def _enqueue(self, kind: str) -> Callable[[zenoh.Query], None]:
        def cb(query: zenoh.Query) -> None:
            try:
                self.requests.put_nowait((kind, query))
            except queue.Full:
                cls = DetectReply if kind == "detect" else CapReply
                reply(query, _error_reply(cls, f"{kind}: {QUEUE_SIZE} queries already wait; try again"))
        return cb

    def _query_camera(self, camera: str) -> CameraSnapshot:
        return self.bus.query(keys.camera_snapshot(self.cell, camera), CameraRequest(rgb=True, depth=True),
                              CameraSnapshot, timeout_s=self.camera_timeout_s)

    def close(self) -> None:
        for d in self.decls:
            d.undeclare()
        self.bus.close()

    # -------------------------------------------------------------- the query loop

    def serve(self, stop: threading.Event) -> None:
        """Answer queued queries until ``stop`` is set."""
        serve_queued(self.requests, stop, self.answer)

    def answer(self, kind: str, query: zenoh.Query) -> None:
        """Decode, run and reply to one query (never raises for a bad request)."""
        looker = self.looker
        req_cls, handler = (DetectRequest, looker.detect) if kind == "detect" else (CapRequest, looker.cap)
        reply_cls = DetectReply if kind == "detect" else CapReply
        try:
            if query.payload is None:
                raise codec.CodecError(f"no payload (a {req_cls.__name__} is required)")
            msg = codec.decode(query.payload, req_cls)
        except (codec.CodecError, TypeError, ValueError) as e:
            reply(query, _error_reply(reply_cls, f"{kind}: malformed {req_cls.__name__}: {e}"))
            return
        t0 = time.perf_counter()
        self.looker.snapshot_s = 0.0
        try:
            out, image = handler(msg)
        except Exception as e:  # noqa: BLE001 -- one bad request must not stop the service
            log.exception("%s failed", kind)
            out, image = _error_reply(reply_cls, f"{kind}: {type(e).__name__}: {e}"), None
        reply(query, out)
        self.answered += 1
        replied = time.perf_counter() - t0
        if image is not None:  # drawn after the reply: the client does not wait for the picture
            self.bus.put(keys.perception_annotated(self.cell), image())
        log.info("%s: %s, replied in %.0f ms (snapshot %.0f ms), image after %.0f ms", kind,
                 out.error or _summary(out), 1e3 * replied, 1e3 * self.looker.snapshot_s,
                 1e3 * (time.perf_counter() - t0))

class Looker:
    """The handlers of the perception queries, with no bus: a request in, a reply (and its picture) out.

    Args:
        snapshot: camera name -> one RGB-D snapshot (the sim's over the bus, or an in-process camera).
    """

    def __init__(self, snapshot: Snapshotter):
        self._snapshot = snapshot
        self.snapshot_s = 0.0  # wall time of the last query's snapshot, s (for the log)

    def _take_snapshot(self, camera: str) -> CameraSnapshot:
        if not isinstance(camera, str) or not _CAMERA_RE.match(camera):
            raise P.PerceptionError(f"camera must be a name of letters, digits, _ and -, got {camera!r}")
        t0 = time.perf_counter()
        try:
            return self._snapshot(camera)
        except (TimeoutError, RuntimeError, codec.CodecError) as e:
            raise P.PerceptionError(f"no snapshot from camera {camera!r}: {e}") from e
        finally:
            self.snapshot_s = time.perf_counter() - t0

    def detect(self, req: DetectRequest) -> tuple[DetectReply, Callable[[], AnnotatedImage] | None]:
        """Objects inside the request's bounds: the reply, and what draws its annotated image (None: no
        snapshot to draw on)."""
        try:
            P.check_bounds(req.bounds_min, req.bounds_max)
            snap = self._take_snapshot(req.camera)
        except P.PerceptionError as e:
            return DetectReply(stamp_ns=0, error=str(e)), None
        try:
            pts, pix = P.snapshot_cloud(snap)
            seg, clusters = P.detect(pts, pix, req.bounds_min, req.bounds_max, seed=req.seed)
        except P.PerceptionError as e:
            return (DetectReply(stamp_ns=snap.stamp_ns, error=str(e)),
                    partial(annotate, snap, caption=f"detect: {e}"))
        out = DetectReply(stamp_ns=snap.stamp_ns, clusters=clusters, plane=tuple(seg.plane.tolist()),
                          n_points=seg.n_inside)
        plural = "s" if len(clusters) != 1 else ""
        caption = f"{len(clusters)} cluster{plural} ({seg.n_inside} points in bounds)"
        return out, partial(annotate, snap, seg.pixels, seg.labels, clusters, caption)

    def cap(self, req: CapRequest) -> tuple[CapReply, Callable[[], AnnotatedImage] | None]:
        """The cap near the request's point: the reply, and what draws its annotated image (None: no
        snapshot to draw on)."""
        try:
            P.check_point(req.near, "near")
            snap = self._take_snapshot(req.camera)
        except P.PerceptionError as e:
            return CapReply(stamp_ns=0, found=False, error=str(e)), None
        try:
            pts, pix = P.snapshot_cloud(snap)
            cap = P.find_cap(pts, req.near, req.radius_m)
        except P.PerceptionError as e:
            return (CapReply(stamp_ns=snap.stamp_ns, found=False, error=str(e)),
                    partial(annotate, snap, caption=f"cap: {e}"))
        out = CapReply(stamp_ns=snap.stamp_ns, found=True, centre=tuple(cap.centre.tolist()),
                       approach=cap.approach, diameter_m=cap.diameter_m)
        caption = (f"cap at {np.round(cap.centre, 3).tolist()}, {cap.diameter_m * 1e3:.0f} mm "
                   f"({len(cap.points)} points)")
        return out, partial(annotate, snap, caption=caption, approaches=[(cap.centre, cap.approach)],
                            highlight=cap.points)



def _error_reply(cls: type, text: str):
    return DetectReply(stamp_ns=0, error=text) if cls is DetectReply else CapReply(stamp_ns=0, found=False,
                                                                                    error=text)


def _summary(out: DetectReply | CapReply) -> str:
    if isinstance(out, DetectReply):
        return f"{len(out.clusters)} clusters"
    return f"cap at {np.round(out.centre, 3).tolist()}"


# ------------------------------------------------------------------ the annotated image


def annotate(snap: CameraSnapshot, pixels: np.ndarray | None = None, labels: np.ndarray | None = None,
             clusters: Sequence[ObjectCluster] = (), caption: str = "",
             approaches: Sequence[tuple[np.ndarray, Sequence[float]]] = (),
             highlight: np.ndarray | None = None) -> AnnotatedImage:
    """The snapshot's RGB with what perception found drawn in, as a JPEG :class:`AnnotatedImage`.

    Args:
        snap: the snapshot the answer came from.
        pixels, labels: (M,) flat pixel indices of the segmented points and their clusters (tinted).
        clusters: drawn as their centroid (a circle, numbered) and their first approach's hand axes.
        caption: text written at the top (e.g. the count).
        approaches: further (point (3,), pose (7,)) to draw; highlight: (k, 3) base-frame points to mark.
    """
    rgb = P.rgb_image(snap)
    img = np.zeros((snap.height, snap.width, 3), np.uint8) if rgb is None else rgb.copy()
    if pixels is not None and labels is not None:
        _tint(img, pixels[labels >= 0], labels[labels >= 0])
    if highlight is not None and len(highlight):
        for u, v in _pixels(snap, highlight):
            img[v, u] = (255, 255, 0)
    for i, c in enumerate(clusters):
        colour = _PALETTE[i % len(_PALETTE)]
        uv = P.project(np.array([c.centroid]), snap)[0]
        if np.all(np.isfinite(uv)):
            centre = (int(round(uv[0])), int(round(uv[1])))
            cv2.circle(img, centre, 5, colour, 2, cv2.LINE_AA)
            cv2.putText(img, str(i), (centre[0] + 7, centre[1] - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1,
                        cv2.LINE_AA)
        if c.approaches:
            _draw_axes(img, snap, c.approaches[0])
    for _, pose in approaches:
        _draw_axes(img, snap, pose)
    if caption:
        cv2.rectangle(img, (0, 0), (snap.width, 22), (0, 0, 0), -1)
        cv2.putText(img, caption, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    head = {"stamp_ns": snap.stamp_ns, "camera": snap.camera, "width": snap.width, "height": snap.height,
            "caption": caption}
    if not ok:  # pragma: no cover -- OpenCV always encodes an RGB image
        return AnnotatedImage(encoding="rgb8", data=img.tobytes(), **head)
    return AnnotatedImage(encoding="jpeg", data=jpeg.tobytes(), **head)


def _tint(img: np.ndarray, pixels: np.ndarray, labels: np.ndarray) -> None:
    v, u = np.divmod(pixels, img.shape[1])
    colours = np.array(_PALETTE, dtype=float)[labels % len(_PALETTE)]
    img[v, u] = (0.5 * img[v, u] + 0.5 * colours).astype(np.uint8)


def _pixels(snap: CameraSnapshot, points: np.ndarray) -> list[tuple[int, int]]:
    uv = P.project(points, snap)
    ok = np.all(np.isfinite(uv), axis=1)
    uv = np.round(uv[ok]).astype(int)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < snap.width) & (uv[:, 1] >= 0) & (uv[:, 1] < snap.height)
    return [tuple(p) for p in uv[inside]]


def _draw_axes(img: np.ndarray, snap: CameraSnapshot, pose: Sequence[float]) -> None:
    """The hand frame of an approach: x red, y green, z (the approach direction) blue."""
    origin = np.asarray(pose[:3], dtype=float)
    rot = quat_to_rot(pose[3:])
    ends = np.vstack([origin, origin + AXIS_LEN_M * rot.T])
    uv = P.project(ends, snap)
    if not np.all(np.isfinite(uv)):
        return
    o = tuple(int(round(x)) for x in uv[0])
    for k, colour in enumerate(((255, 0, 0), (0, 255, 0), (0, 0, 255))):
        cv2.line(img, o, tuple(int(round(x)) for x in uv[k + 1]), colour, 2, cv2.LINE_AA)
