"""Perceptual primitives (Sec. 3.2): they get information and emit events, the arm held still meanwhile.

Each asks the perception service (``services.perception``; queryables in ``common.keys``) through the
embodiment's query port (``services.executor.queries``) and turns its object-centred answer into what
this embodiment needs: a *hand* pose to approach from, its fingertips ``clearance_m`` above the
object (the hand frame put back along the approach by the hand kind's finger length).

* ``detect_objects``: the objects inside a region (the known box, or the table) -> ``found`` with the
  chosen object's ``approach`` (and ``approach_waypoints`` / ``carry_waypoints``: the pose
  ``above_m`` above it, to come down onto it and to lift it straight up), or ``none_left``.
* ``detect_cap``: the cap of a held bottle near a point -> ``found`` with the hand pose that puts the
  grasping fingers around the cap for ``unscrew``, or ``not_found``.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import math

import numpy as np

from common import keys
from common.geometry import down_rotation, quat_to_rot, rot_to_quat
from common.messages import CapReply, CapRequest, DetectReply, DetectRequest, ObjectCluster
from services.executor.primitive import STOP, BaseEvent, Commands, Outcome, ParamError, Primitive, Tick, param
from services.executor.primitives.basic import BASE_EVENTS
from services.executor.queries import NoQueries

#: Fingertips past the hand frame along its z, open hand, per hand kind (m; models/*.xml).
FINGERTIP_M = {"barrett": 0.144, "sdh2": 0.175, "parallel": 0.054}
#: The hand frame above a cap's centre where the grasping fingertips close on its side, per hand kind (m;
#: measured in tests/test_primitive_unscrew.py).
CAP_GRASP_HEIGHT_M = {"barrett": 0.125, "sdh2": 0.167}
#: The middle of the grasping (pinch) fingers, (x, y) in the hand frame, m (unscrew.FINGERS_CENTRE).
CAP_FINGERS_CENTRE_M = {"barrett": (0.0, 0.0), "sdh2": (0.019, 0.0)}
#: Default detection region: the table top between the hands at home (y = +-0.35 m, the fingers hanging into
#: view down to z ~ 0.83 m: perception has no self-filter yet), up to 30 cm above it (base frame, m).
TABLE_BOUNDS_MIN = (0.25, -0.28, 0.74)
TABLE_BOUNDS_MAX = (0.75, 0.28, 1.05)
PICKS = ("nearest", "random", "largest", "highest")


class _Asking(Primitive):
    """Ask once at the first tick, hold the arm still until the answer, then :meth:`decide`."""

    perceptual = True
    requires = ("perception",)

    def ask(self) -> concurrent.futures.Future:
        raise NotImplementedError

    def decide(self, tick: Tick, answer) -> Outcome:
        raise NotImplementedError

    def initialise(self, tick: Tick) -> Commands:
        self.phase = "asking"
        self.origin = np.array(tick.arm.ee_pose[:3])
        self.future = self.ask()
        return STOP

    def update(self, tick: Tick) -> Commands | Outcome:
        if not self.future.done():
            return STOP
        try:
            answer = self.future.result()
        except Exception as e:  # noqa: BLE001 -- no answer is an outcome, with the reason
            return Outcome(BaseEvent.FAILURE.value, f"{self.name}: perception did not answer: {e}")
        return self.decide(tick, answer)

    def terminate(self, tick: Tick | None, outcome: Outcome) -> Commands:
        if not self.future.done():
            self.future.cancel()
        return STOP

    @property
    def port(self):
        return self.embodiment.queries or NoQueries()

    def fingertip_m(self, override: float | None) -> float:
        if override is not None:
            return override
        try:
            return FINGERTIP_M[self.embodiment.hand_kind]
        except KeyError:
            raise ParamError(f"{self.name}: fingertip_m: no default for hand kind "
                             f"{self.embodiment.hand_kind!r}; give it") from None


def _pose(pos: np.ndarray, rot: np.ndarray) -> tuple[float, ...]:
    return (*(float(v) for v in pos), *(float(v) for v in rot_to_quat(rot)))


# ------------------------------------------------------------------ detect_objects


def _bounds_doc(which: str) -> str:
    return f"{which} corner (3,) of the region to look in, base frame (the known box's inside, or the table)"


@dataclasses.dataclass(frozen=True)
class DetectObjectsParams:
    bounds_min: tuple[float, ...] = param(TABLE_BOUNDS_MIN, unit="m", length=3, lo=-5.0, hi=5.0,
                                          doc=_bounds_doc("lower"))
    bounds_max: tuple[float, ...] = param(TABLE_BOUNDS_MAX, unit="m", length=3, lo=-5.0, hi=5.0,
                                          doc=_bounds_doc("upper"))
    pick: str = param("nearest", choices=PICKS,
                      doc="which object: nearest the hand, random (seeded), largest (most points), highest")
    seed: int = param(0, lo=0, hi=2**31 - 1, doc="seed of a random pick")
    min_points: int = param(30, lo=1, hi=100_000, doc="clusters with fewer points are not objects")
    clearance_m: float = param(0.015, unit="m", lo=0.0, hi=0.3, doc="fingertips this far above the object")
    above_m: float = param(0.08, unit="m", lo=0.0, hi=0.5,
                           doc="the waypoint above the approach: down onto it, up from it with the object")
    fingertip_m: float | None = param(None, unit="m", lo=0.0, hi=0.5,
                                      doc="fingertips past the hand frame; None: the hand kind's")
    query_timeout_s: float = param(10.0, unit="s", lo=0.1, hi=120.0, doc="wall seconds for the answer")

    def validate(self) -> None:
        low = [f"{a} > {b}" for a, b in zip(self.bounds_min, self.bounds_max, strict=True) if a > b]
        if low:
            raise ParamError(f"bounds_min {self.bounds_min} is above bounds_max {self.bounds_max} ({low})")


class DetectObjects(_Asking):
    """Detect the objects in a region and choose one to grasp (Sec. 3.4.1, 3.4.3 'vision').

    Events: ``found`` (outputs ``approach``: hand pose (7,) over the chosen object, fingertips
    ``clearance_m`` above its top; ``approach_waypoints`` and ``carry_waypoints``: ``[above]``, the
    approach raised by ``above_m``; ``centroid`` (3,), ``extent`` (3,) m; ``count``: objects seen),
    ``none_left`` (no cluster in the region), ``failure`` (no answer, or an object with no approach).
    """

    name = "detect_objects"
    implementation = "detect_objects_pointcloud"
    Params = DetectObjectsParams
    events = (*BASE_EVENTS, "found", "none_left")

    def __init__(self, params, common, embodiment):
        super().__init__(params, common, embodiment)
        self.fingertip = self.fingertip_m(params.fingertip_m)

    def ask(self) -> concurrent.futures.Future:
        p = self.params
        request = DetectRequest(bounds_min=tuple(p.bounds_min), bounds_max=tuple(p.bounds_max), seed=p.seed)
        return self.port.ask(keys.perception_detect(self.embodiment.cell), request, DetectReply,
                             p.query_timeout_s)

    def decide(self, tick: Tick, answer: DetectReply) -> Outcome:
        if answer.error:
            return Outcome(BaseEvent.FAILURE.value, f"detect_objects: perception: {answer.error}")
        objects = [c for c in answer.clusters if c.n_points >= self.params.min_points]
        self.measurements["count"] = float(len(objects))
        if not objects:
            return Outcome("none_left", f"no object in the region ({len(answer.clusters)} clusters, "
                                        f"{answer.n_points} points)", measurements={"count": 0.0})
        chosen = self._choose(objects)
        if not chosen.approaches:
            return Outcome(BaseEvent.FAILURE.value, "detect_objects: the object has no approach vector")
        grasp = self._best_approach(chosen, tick)
        rot = quat_to_rot(grasp[3:])
        hand = np.array(grasp[:3]) - rot[:, 2] * (self.fingertip + self.params.clearance_m)
        approach = _pose(hand, rot)
        above = _pose(hand + [0.0, 0.0, self.params.above_m], rot)
        return Outcome("found", f"{len(objects)} object(s); the {self.params.pick} at "
                                f"{np.round(chosen.centroid, 3).tolist()}",
                       measurements={"count": float(len(objects)), "n_points": float(chosen.n_points)},
                       outputs={"approach": approach, "approach_waypoints": [above],
                                "carry_waypoints": [above], "centroid": tuple(chosen.centroid),
                                "extent": tuple(chosen.extent), "count": len(objects)})

    def _choose(self, objects: list[ObjectCluster]) -> ObjectCluster:
        pick = self.params.pick
        if pick == "random":
            return objects[int(np.random.default_rng(self.params.seed).integers(len(objects)))]
        if pick == "largest":
            return max(objects, key=lambda c: c.n_points)
        if pick == "highest":
            return max(objects, key=lambda c: c.top_z)
        return min(objects, key=lambda c: float(np.linalg.norm(np.array(c.centroid) - self.origin)))

    def _best_approach(self, cluster: ObjectCluster, tick: Tick) -> tuple[float, ...]:
        """Of the cluster's approach vectors, the one whose hand x is nearest the current (least wrist turn);
        x and -x close the same fingers, so the sign does not count."""
        x_now = quat_to_rot(tick.arm.ee_pose[3:])[:, 0]
        return max(cluster.approaches, key=lambda a: abs(float(quat_to_rot(a[3:])[:, 0] @ x_now)))


# ------------------------------------------------------------------ detect_cap


@dataclasses.dataclass(frozen=True)
class DetectCapParams:
    near: tuple[float, ...] = param((0.5, 0.0, 1.1), unit="m", length=3, lo=-5.0, hi=5.0,
                                    doc="where the bottle's top is expected (base frame): the search centre")
    radius_m: float = param(0.12, unit="m", lo=0.01, hi=1.0, doc="search radius around `near`")
    yaw_rad: float = param(math.radians(120.0), unit="rad", lo=-math.pi, hi=math.pi,
                           doc="yaw of the hand x axis at the cap grasp (the twists turn it further)")
    grasp_height_m: float | None = param(None, unit="m", lo=0.0, hi=0.5,
                                         doc="hand frame above the cap's centre; None: the hand kind's")
    above_m: float = param(0.06, unit="m", lo=0.0, hi=0.5, doc="the waypoint above the approach")
    query_timeout_s: float = param(10.0, unit="s", lo=0.1, hi=120.0, doc="wall seconds for the answer")


class DetectCap(_Asking):
    """Find the cap of a held bottle (Sec. 3.4.2) and the hand pose to unscrew it from.

    Events: ``found`` (outputs ``cap_centre`` (3,) m; ``approach``: hand pose (7,) pointing down, the
    middle of the pinching fingers on the cap's axis at ``grasp_height_m``; ``approach_waypoints``:
    ``[above]``), ``not_found``, ``failure`` (no answer).
    """

    name = "detect_cap"
    implementation = "detect_cap_pointcloud"
    Params = DetectCapParams
    events = (*BASE_EVENTS, "found", "not_found")

    def __init__(self, params, common, embodiment):
        super().__init__(params, common, embodiment)
        kind = embodiment.hand_kind
        if params.grasp_height_m is None and kind not in CAP_GRASP_HEIGHT_M:
            raise ParamError(f"detect_cap: grasp_height_m: no default for hand kind {kind!r}; give it")
        self.height = params.grasp_height_m if params.grasp_height_m is not None else CAP_GRASP_HEIGHT_M[kind]
        self.centre_hand = np.array([*CAP_FINGERS_CENTRE_M.get(kind, (0.0, 0.0)), 0.0])

    def ask(self) -> concurrent.futures.Future:
        p = self.params
        return self.port.ask(keys.perception_cap(self.embodiment.cell),
                             CapRequest(near=tuple(p.near), radius_m=p.radius_m), CapReply, p.query_timeout_s)

    def decide(self, tick: Tick, answer: CapReply) -> Outcome:
        if answer.error:
            return Outcome(BaseEvent.FAILURE.value, f"detect_cap: perception: {answer.error}")
        if not answer.found:
            return Outcome("not_found", f"no cap within {self.params.radius_m} m of {self.params.near}")
        c, yaw = np.array(answer.centre), self.params.yaw_rad
        rot = down_rotation(yaw)
        hand = c + [0.0, 0.0, self.height] - rot @ self.centre_hand
        return Outcome("found", f"cap at {np.round(c, 3).tolist()}",
                       outputs={"cap_centre": tuple(float(v) for v in c), "approach": _pose(hand, rot),
                                "approach_waypoints": [_pose(hand + [0.0, 0.0, self.params.above_m], rot)]})
