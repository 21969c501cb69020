"""Perception in the same process as the world: the real pipeline on an in-process camera.

For the in-process harness (``services.executor.harness.InProcessCell``): :class:`LocalPerception` is a
query port (``services.executor.queries.QueryPort``) that answers ``perception/detect`` and
``perception/cap`` questions the way the service does (``services.perception.service.Looker``), from a
snapshot of the world's own head camera taken when asked.  Nothing of the world but the rendered
image reaches the answer: the truth stays out of it, as in the service.
"""

from __future__ import annotations

import concurrent.futures
from typing import Any

from common.messages import CameraSnapshot, CapRequest, DetectRequest
from services.executor.queries import OffTick
from services.perception.service import Looker
from services.sim.camera import Camera


class LocalPerception(OffTick):
    """Answers perception questions from ``world``'s head camera (``services.sim.world.World``)."""

    def __init__(self, world, renderer: str = "auto"):
        super().__init__()
        self.world = world
        self.cameras: dict[str, Camera] = {}
        self.renderer = renderer
        self.looker = Looker(self._snapshot)
        self.asked: list[Any] = []

    def _snapshot(self, camera: str) -> CameraSnapshot:
        if camera not in self.cameras:
            self.cameras[camera] = Camera(self.world.model, camera, renderer=self.renderer)
        return self.cameras[camera].snapshot(self.world.data, self.world.stamp_ns)

    def ask(self, key: str, request: Any, reply_cls: type, timeout_s: float) -> concurrent.futures.Future:
        """Answer at once (the harness steps the world only between ticks, so the snapshot is of now)."""
        self.asked.append(request)
        f: concurrent.futures.Future = concurrent.futures.Future()
        try:
            if isinstance(request, DetectRequest):
                f.set_result(self.looker.detect(request)[0])
            elif isinstance(request, CapRequest):
                f.set_result(self.looker.cap(request)[0])
            else:
                raise TypeError(f"query {key}: perception answers DetectRequest or CapRequest, "
                                f"not {type(request).__name__}")
        except Exception as e:  # noqa: BLE001 -- the primitive reports it as its failure
            f.set_exception(e)
        return f

    def close(self) -> None:
        for cam in self.cameras.values():
            cam.close()
