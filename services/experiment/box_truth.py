"""Which objects are still in the box: the verdict of the empty-the-box job, from the sim's ground truth.

Used by ``make demo`` (``services.tools.demo``: its progress line and summary) and by the in-process test
(``tests/test_empty_box.py``); neither passes it to the plan.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np
import zenoh

from common import codec, keys
from common.geometry import quat_to_rot, yaw_of
from common.messages import ObjectTruth, TruthState
from common.scenario import OBJECT_PREFIX, BoxFixture, load_scenario, object_info

#: An object still in the box: its centre inside the box's inner footprint grown by this, m ...
IN_BOX_MARGIN_M = 0.02
#: ... and higher than this over the box's bottom, m.
ABOVE_TABLE_M = 0.0


def box_of(seed: int, scenario: str = "empty_box") -> BoxFixture:
    """The box of ``scenario`` drawn with ``seed`` (loading a scenario takes about half a second)."""
    return box_judge(seed, scenario).box


@dataclass(frozen=True)
class BoxJudge:
    """The verdict on a truth: which objects are in the box.

    An object is judged by the centre of its bounding box, not by its body origin: a file's origin is at
    the bottom of the object as it stands (the tennis ball's is on its surface), so a rolled or tipped
    object's origin can be 3 cm from the object's middle.

    Attributes:
        box: the open box.
        centres: each object's body name -> the centre of its bounding box in its body frame, (3,) m.
    """
    box: BoxFixture
    centres: dict[str, tuple[float, float, float]]

    def centre(self, o: ObjectTruth) -> np.ndarray:
        """Where ``o``'s middle is in the world, (3,) m (its origin for an object the scenario lacks)."""
        p = np.asarray(o.pose[:3], dtype=float)
        c = self.centres.get(o.name)
        return p if c is None else p + quat_to_rot(o.pose[3:]) @ np.asarray(c)

    def inside(self, truth: TruthState) -> list[str]:
        """The names of the objects of ``truth`` whose centre is inside the box."""
        x, y, z = self.box.pose[:3]
        yaw = yaw_of(self.box.pose[3:])  # the box turns about z only
        c, s = math.cos(yaw), math.sin(yaw)
        half_x, half_y = (n / 2 + IN_BOX_MARGIN_M for n in self.box.inner_size[:2])
        inside = []
        for o in truth.objects:
            px, py, pz = self.centre(o)
            u, v = c * (px - x) + s * (py - y), -s * (px - x) + c * (py - y)  # in the box frame
            if abs(u) < half_x and abs(v) < half_y and pz > z + ABOVE_TABLE_M:
                inside.append(o.name)
        return inside


def box_judge(seed: int, scenario: str = "empty_box") -> BoxJudge:
    """The judge of ``scenario`` drawn with ``seed``; ValueError when it has no box."""
    drawn = load_scenario(scenario, seed)
    if drawn.box is None:
        raise ValueError(f"scenario {scenario!r} seed {seed} has no box")
    centres = {}
    for pl in drawn.placements:
        info = object_info(pl.kind)
        fx, fy = info.footprint_center
        centres[OBJECT_PREFIX + pl.instance] = (fx, fy, (info.bottom + info.height) / 2)
    return BoxJudge(drawn.box, centres)


class BoxWatch:
    """The latest ground truth of a cell on the bus, judged on demand (decoding only what is asked for).

    Args:
        session: an open Zenoh session.
        cell: the cell id.
        seed: the ``empty_box`` scenario's seed the sim runs.
    """

    def __init__(self, session: zenoh.Session, cell: str, seed: int, scenario: str = "empty_box"):
        self.judge = box_judge(seed, scenario)
        self._lock = threading.Lock()
        self._payload: bytes | None = None
        self._received = 0
        self._sub = session.declare_subscriber(keys.truth(cell, "state"), self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._lock:  # the sim publishes at 25 Hz: only the newest is kept, undecoded
            self._payload = sample.payload.to_bytes()
            self._received += 1

    @property
    def received(self) -> int:
        """Truth samples received so far."""
        with self._lock:
            return self._received

    def objects_left(self) -> tuple[int, list[str]] | None:
        """(sim time of the newest truth, ns; the objects still in the box), or None before the first."""
        with self._lock:
            payload = self._payload
        if payload is None:
            return None
        try:
            state = codec.decode(payload, TruthState)
        except codec.CodecError:
            return None
        return state.stamp_ns, self.judge.inside(state)

    def nearest(self, point) -> str:
        """The name of the object whose centre is nearest ``point`` (3,) m, and how far, by the newest
        truth ("?" before the first)."""
        with self._lock:
            payload = self._payload
        try:
            state = codec.decode(payload, TruthState) if payload is not None else None
        except codec.CodecError:
            state = None
        if state is None or not state.objects:
            return "?"
        d, name = min((math.dist(self.judge.centre(o), point[:3]), o.name) for o in state.objects)
        return f"{name}, {100 * d:.0f} cm off"

    def close(self) -> None:
        self._sub.undeclare()
