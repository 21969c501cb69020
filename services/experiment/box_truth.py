"""Which objects are still in the box: the verdict of the empty-the-box job, from the sim's ground truth.

Used by ``make demo`` (``services.tools.demo``: its progress line and summary) and by the in-process test
(``tests/test_empty_box.py``); neither passes it to the plan.
"""

from __future__ import annotations

import math
import threading

import zenoh

from common import codec, keys
from common.messages import TruthState
from common.scenario import BoxFixture, load_scenario

#: An object still in the box: its origin inside the box's inner footprint grown by this, m ...
IN_BOX_MARGIN_M = 0.02
#: ... and higher than this over the box's bottom, m.
ABOVE_TABLE_M = 0.0


def box_of(seed: int, scenario: str = "empty_box") -> BoxFixture:
    """The box of ``scenario`` drawn with ``seed`` (loading a scenario takes about half a second)."""
    box = load_scenario(scenario, seed).box
    if box is None:
        raise ValueError(f"scenario {scenario!r} seed {seed} has no box")
    return box


def objects_in_box(box: BoxFixture, truth: TruthState) -> list[str]:
    """The names of the objects of ``truth`` whose origin is inside ``box``."""
    x, y, z = box.pose[:3]
    ix, iy, _ = box.inner_size
    return [o.name for o in truth.objects
            if abs(o.pose[0] - x) < ix / 2 + IN_BOX_MARGIN_M and abs(o.pose[1] - y) < iy / 2 + IN_BOX_MARGIN_M
            and o.pose[2] > z + ABOVE_TABLE_M]


class BoxWatch:
    """The latest ground truth of a cell on the bus, judged on demand (decoding only what is asked for).

    Args:
        session: an open Zenoh session.
        cell: the cell id.
        seed: the ``empty_box`` scenario's seed the sim runs.
    """

    def __init__(self, session: zenoh.Session, cell: str, seed: int, scenario: str = "empty_box"):
        self.box = box_of(seed, scenario)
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
        return state.stamp_ns, objects_in_box(self.box, state)

    def nearest(self, point) -> str:
        """The name of the object whose origin is nearest ``point`` (3,) m, and how far, by the newest
        truth ("?" before the first)."""
        with self._lock:
            payload = self._payload
        try:
            state = codec.decode(payload, TruthState) if payload is not None else None
        except codec.CodecError:
            state = None
        if state is None or not state.objects:
            return "?"
        d, name = min((math.dist(o.pose[:3], point[:3]), o.name) for o in state.objects)
        return f"{name}, {100 * d:.0f} cm off"

    def close(self) -> None:
        self._sub.undeclare()
