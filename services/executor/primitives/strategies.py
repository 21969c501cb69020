"""Approach-vector generation (Sec. 3.4.3): where to try the next grasp when emptying a box.

``approach_vector`` is a perceptual primitive with a ``strategy``:

* ``random``: a top approach at a uniformly random point of the known region (the box's inside), at a
  random yaw; it never runs out (a supervisor outside the plan decides the box is empty);
* ``vision``: the top approach of a randomly chosen cluster perception finds in the region (its first
  approach vector); ``none_left`` when there is none.

``error`` adds the chapter's perturbation to the approach (seeded, recorded in the outputs):
``sec_3_4_1``: U(0, 5) cm on each axis and U(0, 15) deg about each axis; ``sec_3_4_2``: U(0, 1.5) cm on
each axis (the chapter gives the ranges of the magnitudes; each axis gets a random sign here).
The random draws are seeded by ``seed`` and the tick's stamp, so repeated attempts differ while a
lockstep run repeats exactly; the seed used is an output.

The third strategy of the chapter, ``exploration`` (Fig. 3.26a: guarded moves over the box), is not
here yet: it moves the arm, and belongs in a task of explore nodes.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import math

import numpy as np

from common import keys
from common.geometry import axis_angle, down_rotation, quat_to_rot
from common.messages import DetectReply, DetectRequest
from services.executor.primitive import BaseEvent, Commands, Outcome, Tick, param
from services.executor.primitives.basic import BASE_EVENTS
from services.executor.primitives.perception import (
    TABLE_BOUNDS_MAX,
    TABLE_BOUNDS_MIN,
    _Asking,
    _bounds_doc,
    _pose,
    check_bounds,
)

STRATEGIES = ("random", "vision")
#: name -> (position error range per axis m, rotation error range per axis rad)
ERRORS = {"none": (0.0, 0.0), "sec_3_4_1": (0.05, math.radians(15.0)), "sec_3_4_2": (0.015, 0.0)}


@dataclasses.dataclass(frozen=True)
class ApproachVectorParams:
    strategy: str = param("vision", choices=STRATEGIES, doc="random | vision (Sec. 3.4.3)")
    bounds_min: tuple[float, ...] = param(TABLE_BOUNDS_MIN, unit="m", length=3, lo=-5.0, hi=5.0,
                                          doc=_bounds_doc("lower"))
    bounds_max: tuple[float, ...] = param(TABLE_BOUNDS_MAX, unit="m", length=3, lo=-5.0, hi=5.0,
                                          doc=_bounds_doc("upper"))
    random_top_m: float | None = param(None, unit="m", lo=-5.0, hi=5.0,
                                       doc="random: the height the fingertips start at; None: bounds_max z")
    error: str = param("none", choices=tuple(ERRORS), doc="the chapter's approach error added (see module)")
    seed: int = param(0, lo=0, hi=2**31 - 1, doc="seed of the draws (with the tick's stamp)")
    min_points: int = param(30, lo=1, hi=100_000, doc="vision: clusters with fewer points are not objects")
    clearance_m: float = param(0.015, unit="m", lo=0.0, hi=0.3, doc="fingertips this far above the object")
    above_m: float = param(0.08, unit="m", lo=0.0, hi=0.5, doc="the waypoint above the approach")
    fingertip_m: float | None = param(None, unit="m", lo=0.0, hi=0.5,
                                      doc="fingertips past the hand frame; None: the hand kind's")
    query_timeout_s: float = param(10.0, unit="s", lo=0.1, hi=120.0, doc="wall seconds for the answer")

    def validate(self) -> None:
        check_bounds(self.bounds_min, self.bounds_max)


class ApproachVector(_Asking):
    """One approach vector by a strategy of Sec. 3.4.3, with the chapter's error if asked.

    Events: ``found`` (outputs ``approach``, ``approach_waypoints`` / ``carry_waypoints`` (``[above]``),
    ``strategy``, ``seed`` (the one drawn with), ``error_m`` (3,), ``error_rad`` (3,)), ``none_left``
    (vision: no cluster), ``failure`` (perception did not answer, or said why not).
    """

    name = "approach_vector"
    implementation = "approach_vector_strategies"
    Params = ApproachVectorParams
    events = (*BASE_EVENTS, "found", "none_left")

    def __init__(self, params, common, embodiment):
        super().__init__(params, common, embodiment)
        self.fingertip = self.fingertip_m(params.fingertip_m)

    def initialise(self, tick: Tick) -> Commands:
        self.draw_seed = (self.params.seed * 1_000_003 + tick.stamp_ns) % 2**31
        self.rng = np.random.default_rng(self.draw_seed)
        return super().initialise(tick)

    def ask(self) -> concurrent.futures.Future:
        p = self.params
        if p.strategy == "random":  # nothing to ask: answered at once
            f: concurrent.futures.Future = concurrent.futures.Future()
            f.set_result(None)
            return f
        request = DetectRequest(bounds_min=tuple(p.bounds_min), bounds_max=tuple(p.bounds_max),
                                seed=self.draw_seed)
        return self.port.ask(keys.perception_detect(self.embodiment.cell), request, DetectReply,
                             p.query_timeout_s)

    def decide(self, tick: Tick, answer: DetectReply | None) -> Outcome:
        p = self.params
        if p.strategy == "random":
            lo, hi = np.array(p.bounds_min), np.array(p.bounds_max)
            top = hi[2] if p.random_top_m is None else p.random_top_m
            point = np.array([*self.rng.uniform(lo[:2], hi[:2]), top])
            rot = down_rotation(float(self.rng.uniform(-math.pi / 2, math.pi / 2)))
            return self._found(point, rot, "random point in the region")
        if answer.error:
            return Outcome(BaseEvent.FAILURE.value, f"approach_vector: perception: {answer.error}")
        objects = [c for c in answer.clusters if c.n_points >= p.min_points and c.approaches]
        if not objects:
            return Outcome("none_left", f"no object in the region ({len(answer.clusters)} clusters)",
                           measurements={"count": 0.0})
        chosen = objects[int(self.rng.integers(len(objects)))]
        grasp = chosen.approaches[0]
        self.measurements["count"] = float(len(objects))
        return self._found(np.array(grasp[:3]), quat_to_rot(grasp[3:]),
                           f"cluster of {chosen.n_points} points at {np.round(chosen.centroid, 3).tolist()}")

    def _found(self, point: np.ndarray, rot: np.ndarray, what: str) -> Outcome:
        """The hand pose over ``point`` (3,) at rotation ``rot`` (3, 3), with the error added."""
        dp_max, dr_max = ERRORS[self.params.error]
        signs = lambda: self.rng.choice([-1.0, 1.0], size=3)  # noqa: E731 -- two draws alike
        dp = signs() * self.rng.uniform(0.0, dp_max, 3) if dp_max > 0 else np.zeros(3)
        dr = signs() * self.rng.uniform(0.0, dr_max, 3) if dr_max > 0 else np.zeros(3)
        if np.linalg.norm(dr) > 0:
            rot = rot @ axis_angle(dr / np.linalg.norm(dr), float(np.linalg.norm(dr)))
        hand = point - rot[:, 2] * (self.fingertip + self.params.clearance_m) + dp
        approach = _pose(hand, rot)
        above = _pose(hand + [0.0, 0.0, self.params.above_m], rot)
        sizes = {"error_m": float(np.linalg.norm(dp)), "error_rad": float(np.linalg.norm(dr))}
        return Outcome("found", f"{self.params.strategy}: {what}", measurements=sizes,
                       outputs={"approach": approach, "approach_waypoints": [above],
                                "carry_waypoints": [above], "strategy": self.params.strategy,
                                "seed": int(self.draw_seed),
                                "error_m": tuple(dp.tolist()), "error_rad": tuple(dr.tolist())})
