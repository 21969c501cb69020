"""Approach-vector generation (Sec. 3.4.3): where to try the next grasp when emptying a box.

``approach_vector`` is a perceptual primitive with a ``strategy``:

* ``random``: a top approach over a uniformly random point of the known region (the box's inside) among
  those where the open hand fits at some yaw, at a random yaw at which it fits there (``sweep_margin_m``
  from the region's sides: a fingertip that came down on a wall's top hooked the wall and the run ended,
  Dec. 2026); it never runs out (a supervisor outside the plan decides the box is empty);
* ``vision``: the top approach of a randomly chosen cluster perception finds in the region: the
  ``detect_objects`` primitive with a random ``pick`` (its approach leaves the open fingers room inside the
  region, its fingertips no lower than ``top_m``); ``none_left`` when there is none;
* ``exploration`` (Fig. 3.26a): blind, by touch.  Guarded moves of the :class:`Explore` primitive, one
  leg at a time: down into the box at a corner until a contact; proprioception (the fingertips' height
  against the known floor, ``floor_z_m``) tells an object from the floor; on the floor, the hand rises to
  ``sweep_height_m`` and sweeps the box in rows along base x, ``row_spacing_m`` apart, until the wrist or
  a fingertip feels a contact: an object, approached from the top over the contact point (a little past
  it, ``lead_m``: the touching fingertip is at the object's near side; no nearer the region's sides than the
  sweep).  The hand then rises back over the box.  An object felt (or approached: by a wall, the clipped
  point) within ``avoid_radius_m`` of where the last grasps failed (``avoid_position``, ``avoid_earlier``,
  as vision's) is passed by -- the hand backs off, hops over it and goes on with the row -- and taken only
  when the sweep feels no other, the hand then turned a quarter turn half the time (drawn), so that a
  retry closes the fingers the other way.  With ``push_cornered``, an object felt more than :data:`CORNERED_M`
  beyond where the open hand fits (in a corner, by a wall) is ``cornered``: vision's push outputs, the hook's
  finger over where it was felt, toward the middle.  The look after a push (``pushed_to``: the slide's end
  pose) goes straight over where the pressing finger left the object, once: a sweep's guarded rows push a
  light object along until the wrist feels it, which is against a wall again.
  ``none_left`` after the whole trajectory without a contact.

``error`` adds the chapter's perturbation to the approach (seeded, recorded in the outputs):
``sec_3_4_1``: U(0, 5) cm on each axis and U(0, 15) deg about each axis; ``sec_3_4_2``: U(0, 1.5) cm on
each axis (the chapter gives the ranges of the magnitudes; each axis gets a random sign here).
The random draws are seeded by ``seed`` and the tick's stamp, so repeated attempts differ while a
lockstep run repeats exactly; the seed used is an output.

The sweep stays inside the region shrunk by the open hand's half extent (``sweep_margin_m``, per hand kind),
so that the fingers' sides do not touch the walls (a wall contact would read as an object).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from common.geometry import down_rotation, quat_to_rot, yaw_of
from services.executor.primitive import (
    STOP,
    BaseEvent,
    Commands,
    CommonParams,
    Outcome,
    ParamError,
    Primitive,
    Tick,
    make_params,
    param,
)
from services.executor.primitives import approach_error
from services.executor.primitives.basic import BASE_EVENTS, Explore, ExploreParams
from services.executor.primitives.perception import (
    AVOID_RADIUS_M,
    CLEAR_FIRST,
    FINGERTIP_M,
    HOOK_FINGER_M,
    PICKS,
    PUSH_MIN_M,
    TABLE_BOUNDS_MAX,
    TABLE_BOUNDS_MIN,
    DetectObjects,
    DetectObjectsParams,
    _bounds_doc,
    _pose,
    avoided_places,
    check_bounds,
    kind_default,
    push_frame,
    push_outputs,
)

STRATEGIES = ("random", "vision", "exploration")
ERRORS = approach_error.ERRORS


@dataclasses.dataclass(frozen=True)
class ApproachVectorParams:
    strategy: str = param("vision", choices=STRATEGIES, doc="random | vision | exploration (Sec. 3.4.3)")
    bounds_min: tuple[float, ...] = param(TABLE_BOUNDS_MIN, unit="m", length=3, lo=-5.0, hi=5.0,
                                          doc=_bounds_doc("lower"))
    bounds_max: tuple[float, ...] = param(TABLE_BOUNDS_MAX, unit="m", length=3, lo=-5.0, hi=5.0,
                                          doc=_bounds_doc("upper"))
    top_m: float | None = param(None, unit="m", lo=-5.0, hi=5.0,
                                doc="random, exploration: the height (base z) of the approach's fingertips, "
                                    "over the walls (None: bounds_max z); vision: the lowest it may be "
                                    "(None: no floor)")
    error: str = param("none", choices=tuple(ERRORS), doc="the chapter's approach error added (see module)")
    error_offset: tuple[float, ...] | None = param(
        None, length=6, lo=-1.0, hi=1.0,
        doc="an error given instead of drawn: (dx, dy, dz) m in the base frame, then a rotation vector "
            "(3,) rad about the hand's axes, as ``error``'s draws are; an experiment's trial draws it from "
            "its own seed, so that it runs again alone with the same error")
    error_about: str = param("hand", choices=approach_error.PIVOTS,
                             doc="the point the error's rotation turns the hand about: hand (its origin, the "
                                 "palm) or object (the point on its axis nearest the object: vision's "
                                 "centroid, else the fingertips' point clearance_m ahead); see the module")
    seed: int = param(0, lo=0, hi=2**31 - 1, doc="seed of the draws (with the tick's stamp)")
    pick: str = param("random", choices=PICKS,
                      doc="vision: which cluster (the chapter's: random; see detect_objects' pick)")
    min_points: int = param(30, lo=1, hi=100_000, doc="vision: clusters with fewer points are not objects")
    clear_first: float = param(CLEAR_FIRST, lo=0.0, hi=1.0,
                               doc="vision: how often a random pick prefers an object with room "
                                   "(detect_objects')")
    finger_room_m: float = param(0.06, unit="m", lo=0.0, hi=0.5,
                                 doc="vision: room wanted along the hand x at the approach (detect_objects')")
    finger_room_y_m: float = param(0.04, unit="m", lo=0.0, hi=0.5,
                                   doc="vision: room wanted along the hand y (detect_objects')")
    clearance_m: float = param(0.015, unit="m", lo=0.0, hi=0.3, doc="fingertips this far above the object")
    above_m: float = param(0.08, unit="m", lo=0.0, hi=0.5, doc="the waypoint above the approach")
    fingertip_m: float | None = param(None, unit="m", lo=0.0, hi=0.5,
                                      doc="fingertips past the hand frame; None: the hand kind's")
    query_timeout_s: float = param(10.0, unit="s", lo=0.1, hi=120.0, doc="wall seconds for the answer")
    floor_z_m: float | None = param(None, unit="m", lo=-5.0, hi=5.0,
                                    doc="exploration: the box floor's height (base z), known (Sec. 3.4.3)")
    object_height_m: float = param(0.01, unit="m", lo=0.001, hi=0.2,
                                   doc="exploration: fingertips stopped this far over the floor touch an "
                                       "object")
    sweep_height_m: float = param(0.02, unit="m", lo=0.005, hi=0.3,
                                  doc="exploration: the fingertips' height over the floor while sweeping")
    row_spacing_m: float = param(0.03, unit="m", lo=0.005, hi=0.5, doc="exploration: distance between rows")
    sweep_margin_m: tuple[float, ...] | None = param(
        None, unit="m", length=2, lo=0.0, hi=0.5,
        doc="random, exploration: the hand's half extent (hand x, y) kept from the region's sides; None: the "
            "open fingertips' reach and 1 cm")
    explore_speed_m_s: float = param(0.02, unit="m/s", lo=0.001, hi=0.1,
                                     doc="exploration: guarded-move speed")
    transit_speed_m_s: float = param(0.05, unit="m/s", lo=0.001, hi=0.1,
                                     doc="exploration: the speed of unguarded legs (lift, back, hop_up, "
                                         "hop_over, retreat), which meet nothing (a collision stops them at "
                                         "50 N); looks that hopped took up to 204 s of sim at the guarded "
                                         "speed")
    explore_force_n: float = param(3.0, unit="N", lo=0.2, hi=50.0,
                                   doc="exploration: wrist |F| that is a contact (explore's "
                                       "CONTACT_THRESHOLD)")
    explore_tactile_n: float = param(0.5, unit="N", lo=0.01, hi=50.0,
                                     doc="exploration: a fingertip pad force above this is a contact")
    lead_m: float = param(0.02, unit="m", lo=0.0, hi=0.2,
                          doc="exploration: the approach this far past a sweep's contact, along the sweep")
    push_cornered: bool = param(False, doc="vision: say `cornered` for an object no approach reaches in a "
                                           "corner (detect_objects'); exploration: for an object felt "
                                           "more than CORNERED_M beyond where the open hand fits")
    push_m: float = param(0.08, unit="m", lo=0.01, hi=0.3,
                          doc="vision, exploration: the push's hand travel (vision: detect_objects')")
    push_min_m: float = param(PUSH_MIN_M, unit="m", lo=0.01, hi=0.3,
                              doc="vision: a push not clear at push_m, tried this long (detect_objects')")
    avoid_position: tuple[float, ...] | None = param(
        None, unit="m", length=3, lo=-5.0, hi=5.0,
        doc="vision, exploration: an object this near (avoid_radius_m) is taken last: where the last grasp "
            "failed (detect_objects')")
    avoid_earlier: tuple[tuple[float, ...], ...] = param(
        (), unit="m", lo=-5.0, hi=5.0, item_length=3,
        doc="vision, exploration: more places (3,) taken last: the last look's `avoided`")
    avoid_radius_m: float = param(AVOID_RADIUS_M, unit="m", lo=0.0, hi=0.5,
                                  doc="vision, exploration: see avoid_position")
    pushed_to: tuple[float, ...] | None = param(
        None, length=7, lo=-5.0, hi=5.0,
        doc="exploration: the hand pose (x y z m, quaternion w x y z) a push (the slide) ended at: the "
            "look goes over where its pressing finger left the object, without the sweep (see module); "
            "taken once, unless it is pushed_seen")
    pushed_seen: tuple[float, ...] | None = param(
        None, length=7, lo=-5.0, hi=5.0, doc="exploration: the last look's `pushed_seen` (its pushed_to)")

    def validate(self) -> None:
        check_bounds(self.bounds_min, self.bounds_max)
        if self.strategy != "vision" and self.top_m is not None and self.top_m < self.bounds_min[2]:
            raise ParamError(f"approach_vector: top_m = {self.top_m} m: below the region's bottom "
                             f"(bounds_min z {self.bounds_min[2]} m), where the {self.strategy} approaches "
                             "start")
        if self.strategy == "exploration" and self.floor_z_m is None:
            raise ParamError("approach_vector: floor_z_m = None: strategy 'exploration' needs the box "
                             "floor's height (base z, m)")


class ApproachVector(Primitive):
    """One approach vector by a strategy of Sec. 3.4.3, with the chapter's error if asked.

    Events: ``found`` (outputs ``approach``, ``approach_waypoints`` / ``carry_waypoints`` (``[above]``),
    ``above`` (the pose ``above_m`` over the approach: a plan's way out of the box after a failed pick),
    ``over_centre`` (``above``'s height and orientation over the region's centre: the way out of a hand
    caught on a wall, inward and up),
    ``strategy``, ``seed`` (the one drawn with), ``error_m`` (3,), ``error_rad`` (3,), ``preshape`` (the
    grasp's PREGRASP_TYPE for the approach: ``default``, or vision's ``pinch``); vision adds
    detect_objects' ``centroid``, ``extent``, ``count``; exploration ``contact_point``, ``explored_m`` and
    ``avoided``),
    ``none_left`` (vision: no cluster; exploration: a whole trajectory without a contact), ``failure``
    (perception did not answer, or said why not; exploration found no floor), and vision's ``cornered``
    with ``push_cornered`` (``found``'s outputs and detect_objects' ``push_approach``, ``push_above``,
    ``push_target``: slide the object out of the corner first).
    """

    name = "approach_vector"
    implementation = "approach_vector_strategies"
    Params = ApproachVectorParams
    events = (*BASE_EVENTS, "found", "none_left", "cornered")
    perceptual = True
    # vision asks perception; exploration moves the arm and feels with the wrist and the fingertips
    requires = ("perception", "arm_velocity", "wrist_ft", "tactile")

    def __init__(self, params, common, embodiment):
        super().__init__(params, common, embodiment)
        self.fingertip = self._fingertip(params.fingertip_m)
        self.exploration: _Exploration | None = None
        self.vision: DetectObjects | None = None
        self.outcome: Outcome | None = None
        if params.strategy in ("random", "exploration"):
            self.margin = self._margin(params.sweep_margin_m)
        if params.strategy == "vision":
            self.vision = DetectObjects(make_params(DetectObjectsParams, self._vision_values()),
                                        common, embodiment)

    def _fingertip(self, override: float | None) -> float:
        return kind_default(FINGERTIP_M, self.embodiment, override, "approach_vector: fingertip_m")

    def _margin(self, override) -> tuple[float, float]:
        if override is not None:
            return float(override[0]), float(override[1])
        rx, ry = kind_default(FINGER_REACH_M, self.embodiment, None, "approach_vector: sweep_margin_m")
        return rx + SWEEP_CLEARANCE_M, ry + SWEEP_CLEARANCE_M

    def _vision_values(self) -> dict:
        """detect_objects' parameters for the vision strategy (the chapter's: a random pick, seeded)."""
        p = self.params
        return {"bounds_min": p.bounds_min, "bounds_max": p.bounds_max, "pick": p.pick, "seed": p.seed,
                "min_points": p.min_points, "clear_first": p.clear_first, "clearance_m": p.clearance_m,
                "above_m": p.above_m,
                "over_z_m": 0.0 if p.top_m is None else max(p.top_m, 0.0), "finger_room_m": p.finger_room_m,
                "finger_room_y_m": p.finger_room_y_m, "push_cornered": p.push_cornered, "push_m": p.push_m,
                "push_min_m": p.push_min_m,
                "avoid_position": p.avoid_position, "avoid_earlier": p.avoid_earlier,
                "avoid_radius_m": p.avoid_radius_m,
                "fingertip_m": self.fingertip, "query_timeout_s": p.query_timeout_s}

    # ------------------------------------------------------------ lifecycle

    def initialise(self, tick: Tick) -> Commands:
        self.draw_seed = (self.params.seed * 1_000_003 + tick.stamp_ns) % 2**31
        self.rng = np.random.default_rng(self.draw_seed)
        if self.params.strategy == "exploration":
            if self._pushed_new():
                self.outcome = self._over_pushed(tick)
            else:
                self.exploration = _Exploration(self, tick)
        elif self.vision is not None:
            return self.vision.initialise(tick)
        else:
            self.outcome = self._random()
        return STOP

    def update(self, tick: Tick) -> Commands | Outcome:
        if self.outcome is not None:
            return self._seen_push(self.outcome)
        if self.exploration is not None:
            return self._seen_push(self.exploration.update(tick))
        result = self.vision.update(tick)
        if isinstance(result, Outcome):
            self.outcome = self._seen(result)
            return self.outcome
        return result

    def terminate(self, tick: Tick | None, outcome: Outcome) -> Commands:
        if self.vision is not None:
            self.vision.terminate(tick, outcome)
        return STOP

    # ------------------------------------------------------------ strategies

    def top_z(self) -> float:
        """The approach's fingertip height (base z, m) for the blind strategies."""
        return float(self.params.bounds_max[2] if self.params.top_m is None else self.params.top_m)

    def _random(self) -> Outcome:
        """A uniformly random point first, then a yaw at which the open hand fits there.  (A yaw first and
        then a point where the hand fits at it kept the draws near the middle: an object by a wall lay
        under the open fingers in 1 draw of 110, against 1 of 22 so, for the 27 x 19 cm box.)"""
        bmin, bmax = self.params.bounds_min, self.params.bounds_max
        lo, hi = _shrunk(bmin, bmax, np.eye(3), (min(self.margin),) * 2)
        for _ in range(POINT_DRAWS):  # the region's corners fit at no yaw
            xy = self.rng.uniform(lo, hi) if (lo <= hi).all() else None
            rots = [] if xy is None else [r for r in YAW_GRID if hand_fits_at(bmin, bmax, r, self.margin, xy)]
            if rots:
                rot = rots[int(self.rng.integers(len(rots)))]
                return self._found(self._hand_over(np.array([*xy, self.top_z()]), rot), rot,
                                   "random point in the region")
        # the hand fits nowhere: the region's middle on the axis that is too narrow
        rot = down_rotation(float(self.rng.uniform(-math.pi / 2, math.pi / 2)))
        lo, hi = hand_region(bmin, bmax, rot, self.margin)
        point = np.array([*self.rng.uniform(lo, hi), self.top_z()])
        return self._found(self._hand_over(point, rot), rot, "random point in the region")

    def _pushed_new(self) -> bool:
        """Whether ``pushed_to`` is a push the last look has not seen (exploration goes over it)."""
        p = self.params
        return p.pushed_to is not None and (p.pushed_seen is None or
                                            not np.allclose(p.pushed_to, p.pushed_seen, atol=1e-9))

    def _seen_push(self, result: Commands | Outcome) -> Commands | Outcome:
        """An exploration outcome with ``pushed_seen`` (``pushed_to`` or the last look's), so that the next
        look goes over a push once only."""
        seen = self.params.pushed_to if self.params.pushed_to is not None else self.params.pushed_seen
        if not isinstance(result, Outcome) or seen is None:
            return result
        return dataclasses.replace(result, outputs={**result.outputs, "pushed_seen": tuple(seen)})

    def _over_pushed(self, tick: Tick) -> Outcome:
        """``found`` over where the push in ``pushed_to`` left the object: under the hook's pressing finger at
        the slide's end (the slide kept it pressed on the object's top), at the hand's yaw, where the open
        hand fits.  A sweep would push a light object along its row until the wrist felt it: over the bus a
        sponge pushed 6.5 cm off the +x wall was swept back against it and said cornered again, push after
        push (Dec. 25)."""
        end = np.asarray(self.params.pushed_to, dtype=float)
        kind = self.embodiment.hand_kind
        finger = end[:3] + quat_to_rot(end[3:]) @ np.array([HOOK_FINGER_M.get(kind, (0.0, 0.0))[0], 0.0, 0.0])
        rot = down_rotation(yaw_of(tick.arm.ee_pose[3:]))
        lo, hi = hand_region(self.params.bounds_min, self.params.bounds_max, rot, self.margin)
        xy = np.clip(finger[:2], lo, hi)
        point = np.array([xy[0], xy[1], self.top_z()])
        return self._found(self._hand_over(point, rot), rot, "over where the push left the object",
                           contact_point=tuple(float(v) for v in finger), explored_m=0.0,
                           avoided=avoided_places(self.params.avoid_earlier, self.params.avoid_position,
                                                  self.params.avoid_radius_m,
                                                  (self.params.bounds_min, self.params.bounds_max)))

    def _seen(self, result: Outcome) -> Outcome:
        """The vision strategy's outcome from detect_objects': ``found`` (or ``cornered``) with the error
        added to the approach (not to the push)."""
        if result.event not in ("found", "cornered"):
            message = result.message if result.message.startswith("detect_objects") else \
                f"detect_objects: {result.message}"
            return Outcome(result.event, f"approach_vector: vision: {message}",
                           measurements=dict(result.measurements), outputs=dict(result.outputs))
        self.measurements.update(result.measurements)
        approach = result.outputs["approach"]
        seen = ("centroid", "extent", "top_z", "count", "preshape", "avoided",
                "push_approach", "push_above", "push_target")
        extra = {k: result.outputs[k] for k in seen if k in result.outputs}
        found = self._found(np.array(approach[:3]), quat_to_rot(approach[3:]), result.message, **extra)
        return dataclasses.replace(found, event=result.event)

    def _hand_over(self, point: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """The hand position (3,) whose fingertips are ``clearance_m`` above ``point`` (3,)."""
        return point - rot[:, 2] * (self.fingertip + self.params.clearance_m)

    def _pivot(self, hand: np.ndarray, rot: np.ndarray, centroid) -> np.ndarray | None:
        """The point (3,) the error turns the hand about (``error_about``); None: the hand's origin."""
        if self.params.error_about == "hand":
            return None
        if centroid is not None:
            return approach_error.axis_point(hand, rot, np.asarray(centroid, dtype=float))
        return hand + rot[:, 2] * (self.fingertip + self.params.clearance_m)

    def _found(self, hand: np.ndarray, rot: np.ndarray, what: str, **extra) -> Outcome:
        """``found`` with the hand pose (``hand`` (3,) m, ``rot`` (3, 3)), the chapter's error added."""
        given = self.params.error_offset
        if given is None:
            dp, dr = approach_error.draw(self.rng, self.params.error)
        else:
            dp, dr = np.array(given[:3], dtype=float), np.array(given[3:], dtype=float)
        hand, rot = approach_error.apply(hand, rot, dp, dr, self._pivot(hand, rot, extra.get("centroid")))
        approach = _pose(hand, rot)
        above = _pose(hand + [0.0, 0.0, self.params.above_m], rot)
        centre = (np.array(self.params.bounds_min[:2]) + np.array(self.params.bounds_max[:2])) / 2
        over_centre = _pose(np.array([*centre, above[2]]), rot)
        sizes = {"error_m": float(np.linalg.norm(dp)), "error_rad": float(np.linalg.norm(dr))}
        return Outcome("found", f"{self.params.strategy}: {what}",
                       measurements={**self.measurements, **sizes},
                       outputs={"approach": approach, "approach_waypoints": [above],
                                "carry_waypoints": [above], "above": above, "over_centre": over_centre,
                                "strategy": self.params.strategy, "preshape": "default",
                                "seed": int(self.draw_seed),
                                "error_m": tuple(dp.tolist()), "error_rad": tuple(dr.tolist()), **extra})


#: How far the open hand's fingertips reach from its axis (hand x, hand y; m), per hand kind: the pad sites of
#: the fully open hand plus the finger's half thickness (the panda's gripper: its jaws' width and opening).
FINGER_REACH_M = {"barrett": (0.055, 0.037), "sdh2": (0.042, 0.045), "parallel": (0.012, 0.05)}
#: Where the open hand's distal links are (hand x, y; m, hand frame, the preshape ``default``), per hand
#: kind: a move straight down meets an object with one of them (checked against the models in the tests).
OPEN_FINGERTIPS_M = {"barrett": ((0.05, 0.025), (0.05, -0.025), (-0.05, 0.0)),
                     "sdh2": ((0.019, 0.033), (-0.038, 0.0), (0.019, -0.033))}
#: The sweep keeps the fingertips this far inside the region (m): the region already stays off the walls.
SWEEP_CLEARANCE_M = 0.01
#: An object felt further than this (m) beyond where the open hand's axis may be is pushed first, with
#: ``push_cornered``: a grasp from the nearest point where the hand fits closes beside it.  Over the bus,
#: a sponge in a corner felt 3.6 cm beyond it and a ball by a wall 3.1 cm beyond it were taken 12 looks
#: running and never held, while every object held was felt within 3 mm of it (Dec. 24 and 25).
CORNERED_M = 0.015


class _Exploration:
    """The exploration trajectory of Fig. 3.26a, one :class:`Explore` leg at a time.

    Legs: ``descend`` (from over the region's first corner down until a contact), then, on the floor,
    ``lift`` to the sweep height and ``sweep`` rows along base x joined by ``step`` moves along base y; a
    contact above the floor ends the search, and ``retreat`` takes the hand straight up to the approach
    height before the outcome.  A sweep that touches the floor (the velocity servo sinks a little over a
    row) lifts and goes on.  An object passed by (:meth:`_pass_by`) is hopped over: ``back`` off it,
    ``hop_up`` to the approach height, ``hop_over`` :data:`HOP_M` on along the row (or onto the row a
    step was going to), ``land`` at the sweep height, and on with the row; landing on an object passed by
    hops again, on another one finds it.  The legs that feel (``descend``, ``sweep``, ``step``, ``land``)
    go at ``explore_speed_m_s``, the others at ``transit_speed_m_s``.
    """

    def __init__(self, owner: ApproachVector, tick: Tick):
        p = owner.params
        self.owner, self.p = owner, p
        self.yaw = yaw_of(tick.arm.ee_pose[3:])
        self.rot = down_rotation(self.yaw)
        self.lo, self.hi = hand_region(p.bounds_min, p.bounds_max, self.rot, owner.margin)
        n_rows = int(math.ceil((self.hi[1] - self.lo[1]) / p.row_spacing_m - 1e-9)) + 1
        self.rows = np.linspace(self.lo[1], self.hi[1], n_rows) if n_rows > 1 else np.array([self.lo[1]])
        self.floor = float(p.floor_z_m)
        self.tip = owner.fingertip
        self.top_hand_z = owner.top_z() + self.tip
        self.row = 0
        self.sweep_dir = 1.0
        self.explored = 0.0
        self.found: tuple[np.ndarray, str] | None = None
        self.resume: str | None = None  # the leg a floor contact interrupted, to go on with after the lift
        self.hop_from = "sweep"  # the leg an object passed by interrupted, to go on with past it
        self.hop_to: np.ndarray | None = None  # (2,) base x, y, m: where the hop lands
        # where the last grasps failed: an object felt there is taken only if the sweep finds no other
        self.avoided = avoided_places(p.avoid_earlier, p.avoid_position, p.avoid_radius_m,
                                      (p.bounds_min, p.bounds_max))
        # the contacts passed by near an avoided place, as felt: (index in ``avoided`` of the latest failure
        # there, point, what)
        self.passed_by: list[tuple[int, np.ndarray, str]] = []
        start = np.array([self.lo[0], self.rows[0], self.top_hand_z])
        descent = self.top_hand_z - (self.floor + self.tip) + 2 * p.object_height_m
        self._begin("descend", tick, (0.0, 0.0, -1.0), descent, approach=_pose(start, self.rot))

    # ------------------------------------------------------------ legs

    def _begin(self, leg: str, tick: Tick, direction, distance: float, approach=None,
               guarded: bool = True) -> None:
        p = self.p
        force, tactile = (p.explore_force_n, p.explore_tactile_n) if guarded else (50.0, 50.0)
        params = make_params(ExploreParams, {
            "direction": tuple(float(v) for v in direction), "frame": "base", "force_threshold_n": force,
            "tactile_threshold_n": tactile,
            "velocity_m_s": p.explore_speed_m_s if guarded else p.transit_speed_m_s,
            "max_distance_m": float(min(max(distance, 0.001), 2.0))})
        common = CommonParams(approach=approach, timeout_s=self.owner.common.timeout_s)
        self.leg, self.child = leg, Explore(params, common, self.owner.embodiment)
        self.child_started = False
        self.owner.measurements.update({"leg": float(LEGS.index(leg)), "row": float(self.row)})

    def update(self, tick: Tick) -> Commands | Outcome:
        if not self.child_started:
            self.child_started = True
            return self.child.initialise(tick)
        result = self.child.update(tick)
        if isinstance(result, Commands):
            return result
        self.child.terminate(tick, result)
        self.explored += float(result.measurements.get("distance_m", 0.0))
        self.owner.measurements["explored_m"] = self.explored
        return self._next(tick, result)

    def _fingertips_z(self, tick: Tick) -> float:
        return float(tick.arm.ee_pose[2]) - self.tip

    def _next(self, tick: Tick, result: Outcome) -> Commands | Outcome:
        """Start the leg after ``result`` (a contact or none), or end."""
        p = self.p
        here = np.array(tick.arm.ee_pose[:3])
        contact = result.event == "contact"
        if result.event not in ("contact", "no_contact"):
            return Outcome(result.event, f"approach_vector: exploration, {self.leg}: {result.message}")
        if self.leg == "retreat":
            return self._result(tick)
        over_floor = self._fingertips_z(tick) - self.floor
        if self.leg == "descend":
            if not contact:
                return Outcome(BaseEvent.FAILURE.value, (
                    f"approach_vector: exploration: no contact down to {over_floor * 1e3:.0f} mm over the "
                    f"floor at z {self.floor} m: is floor_z_m right?"))
            if over_floor > p.object_height_m:
                point = self._object_point(tick, here, result)
                if self._pass_by(point, result, "descending"):
                    return self._hop(tick, "sweep")
                return self._object(tick, point, result,
                                    f"descending, {over_floor * 1e3:.0f} mm over the floor")
            return self._lift(tick, p.sweep_height_m - over_floor, resume=None)
        if self.leg in ("hop_up", "hop_over", "land"):
            return self._hopping(tick, result, over_floor)
        if contact and self.leg in ("sweep", "step"):
            if over_floor > p.object_height_m:
                point, where = self._object_point(tick, here, result), f"{self.leg} of row {self.row}"
                if self._pass_by(point, result, where):
                    self.hop_from = self.leg
                    self._begin("back", tick, -np.asarray(self.child.direction), BACK_OFF_M, guarded=False)
                    return STOP
                return self._object(tick, point, result, where)
            return self._lift(tick, p.sweep_height_m - over_floor, resume=self.leg)
        if self.leg == "back":  # off an object passed by: over it, on with the row
            return self._hop(tick, self.hop_from)
        if self.leg == "lift" and self.resume is not None:
            return self._continue(tick, self.resume)
        return self._advance(tick)

    def _hop(self, tick: Tick, leg: str) -> Commands:
        """Over an object passed by, from ``leg`` (``sweep``: on along the row, :data:`HOP_M` or to its end,
        then the next row; ``step``: onto the row the step was going to): up to the approach height, where
        no object reaches.  (A row ended at the first object passed by: over the bus a soup can and a toy
        hammer in the box's middle, passed by in rows 0 and 1, hid a sponge and a tennis ball by the +x
        wall from every sweep, 25 grasps running, Dec. 25.)"""
        here = np.array(tick.arm.ee_pose[:3])
        self.hop_from = leg
        left = (self._target_x() - here[0]) * self.sweep_dir
        if leg == "sweep" and left > 0.005:
            self.hop_to = np.array([here[0] + self.sweep_dir * min(HOP_M, left), here[1]])
        elif leg == "sweep" and self.row + 1 < len(self.rows):
            self.row += 1
            self.hop_from, self.hop_to = "step", np.array([here[0], self.rows[self.row]])
        elif leg == "sweep":
            return self._retreat(tick)
        else:
            self.hop_to = np.array([here[0], self.rows[self.row]])
        self.owner.measurements["hops"] = self.owner.measurements.get("hops", 0.0) + 1.0
        self._begin("hop_up", tick, (0.0, 0.0, 1.0), self.top_hand_z - here[2], guarded=False)
        return STOP

    def _hopping(self, tick: Tick, result: Outcome, over_floor: float) -> Commands:
        """The leg after ``hop_up`` and ``hop_over``; after ``land``, on with the leg the hop was from."""
        here = np.array(tick.arm.ee_pose[:3])
        if self.leg == "hop_up":
            move = self.hop_to - here[:2]
            length = float(np.linalg.norm(move))
            if length > 1e-3:
                d = move / length
                self._begin("hop_over", tick, (d[0], d[1], 0.0), length, guarded=False)
                return STOP
        if self.leg in ("hop_up", "hop_over"):
            down = here[2] - (self.floor + self.tip + self.p.sweep_height_m)
            self._begin("land", tick, (0.0, 0.0, -1.0), down)
            return STOP
        if result.event != "contact":
            return self._continue(tick, self.hop_from)
        if over_floor <= self.p.object_height_m:
            return self._lift(tick, self.p.sweep_height_m - over_floor, resume=self.hop_from)
        # on an object: another one, or the one passed by again (the open fingers span 10 cm: a standing
        # soup can in the box's middle was met by 12 landings of one look, a duck's head by 7, and when every
        # landing hopped, the look hopped 19 times over the whole box and took the can last, Dec. 25)
        point = self._object_point(tick, here, result)
        if self.hop_from == "step":  # on the row now, over the object: along it, as the row will sweep
            self.sweep_dir = -self.sweep_dir
        where = f"landing on row {self.row}"
        if not self._pass_by(point, result, where):
            return self._object(tick, point, result, where)
        return self._hop(tick, "sweep")

    def _lift(self, tick: Tick, up_m: float, resume) -> Commands:
        self.resume = resume
        self._begin("lift", tick, (0.0, 0.0, 1.0), up_m, guarded=False)
        return STOP

    def _target_x(self) -> float:
        return float(self.hi[0] if self.sweep_dir > 0 else self.lo[0])

    def _continue(self, tick: Tick, leg: str) -> Commands:
        """Go on with the sweep (or step) a floor contact interrupted."""
        here = np.array(tick.arm.ee_pose[:3])
        if leg == "sweep":
            left = (self._target_x() - here[0]) * self.sweep_dir
            if left > 0.005:
                self._begin("sweep", tick, (self.sweep_dir, 0.0, 0.0), left)
                return STOP
        return self._advance(tick, after=leg)

    def _advance(self, tick: Tick, after: str | None = None) -> Commands | Outcome:
        """The leg after the last one of the trajectory: lift -> sweep -> step -> sweep ... -> retreat."""
        leg = after or self.leg
        here = np.array(tick.arm.ee_pose[:3])
        if leg == "lift":
            self._sweep(tick, here)
        elif leg == "sweep":
            if self.row + 1 >= len(self.rows):
                return self._retreat(tick)
            self.row += 1
            self._begin("step", tick, (0.0, 1.0, 0.0), self.rows[self.row] - here[1])
        elif leg == "step":
            self.sweep_dir = -self.sweep_dir
            self._sweep(tick, here)
        return STOP

    def _sweep(self, tick: Tick, here: np.ndarray) -> None:
        self._begin("sweep", tick, (self.sweep_dir, 0.0, 0.0), (self._target_x() - here[0]) * self.sweep_dir)

    def _object_point(self, tick: Tick, here: np.ndarray, result: Outcome) -> np.ndarray:
        """(3,) m, base frame: where the object felt is -- a pad's centroid, or for the wrist (the outside of
        a finger, which has no taxels) the contact's line of action from the tared wrench at the fingers'
        height (:func:`_felt_on_fingers`), across the move, and along a sweep the fingertips' reach ahead of
        the hand; never beyond the region (the box's inside)."""
        point = np.array(result.outputs.get("contact_point", here), dtype=float)
        tactile = str(result.outputs.get("sensor", "")).startswith("tactile")
        d = self.child.direction
        if not tactile:
            point = point + _across(_felt_on_fingers(tick, self.tip - FELT_ABOVE_TIP_M), d)
        if not tactile and self.leg in ("descend", "land"):
            point = self._fingertip_toward(tick, here, point)
        if self.leg in ("sweep", "step"):
            if not tactile:
                reach = np.abs(self.rot.T @ d)[:2] @ np.array(self.owner.margin) - SWEEP_CLEARANCE_M
                point = point + d * reach
            point = point + d * self.p.lead_m
        # nothing lies beyond the box's inside: a point past a wall (reach and lead added to a finger that met
        # the wall, or an object against it) was pushed from over the wall's top (the slide met 50 N and the
        # run ended, Dec. 25)
        point[:2] = np.clip(point[:2], self.p.bounds_min[:2], self.p.bounds_max[:2])
        return point

    def _fingertip_toward(self, tick: Tick, here: np.ndarray, point: np.ndarray) -> np.ndarray:
        """Moving straight down, an object is met by a finger's distal link: the open hand's fingertip
        (:data:`OPEN_FINGERTIPS_M`) in the direction of the felt ``point`` (3,) from the hand axis at ``here``
        (3,), the point's height kept; the point itself for a hand kind without a table or a wrench too small
        to place.  (Of 18 landings' wrist contacts on a standing soup can and a duck's head, the line of
        action placed them a median 2.5 cm, at most 7.4 cm, from the true contact, though always toward
        the finger that made it, Dec. 25.)"""
        tips = OPEN_FINGERTIPS_M.get(self.owner.embodiment.hand_kind)
        toward = point[:2] - here[:2]
        if tips is None or float(np.linalg.norm(toward)) < 1e-6:
            return point
        rot = quat_to_rot(tick.arm.ee_pose[3:])
        at = [(rot[:2, :2] @ np.asarray(t)) for t in tips]
        best = max(at, key=lambda a: float(a @ toward) / float(np.linalg.norm(a)))
        return np.array([here[0] + best[0], here[1] + best[1], point[2]])

    def _pass_by(self, point: np.ndarray, result: Outcome, where: str) -> bool:
        """An object felt at ``point`` (3,) within ``avoid_radius_m`` (x, y) of where a last grasp failed:
        kept for the end of the sweep (a still world fails the same grasp the same way: over the bus, one
        sponge was felt and missed 30 looks running, Dec. 24) and passed by; True then."""
        near = self._near_avoided(point)
        if not near:
            return False
        what = f"{result.outputs.get('sensor', '?')} contact {where}, taken last (a grasp failed there)"
        self.passed_by.append((max(near), point, what))
        self.owner.measurements["passed"] = float(len(self.passed_by))
        return True

    def _near_avoided(self, point: np.ndarray) -> list[int]:
        """The indices in ``avoided`` of the places within ``avoid_radius_m`` (x, y) of the object felt at
        ``point`` (3,) or of where the open hand goes over it (the point clipped into the hand's region): a
        place is where a grasp began, over the clipped point by a wall.  (A tennis ball a sweep rolled
        against the +x wall was felt 3.6 cm beyond its failed approach, farther than the radius, and taken
        again over the same clipped point, Dec. 25.)"""
        fits = np.clip(point[:2], self.lo, self.hi)
        return [i for i, q in enumerate(self.avoided)
                if min(math.dist(point[:2], q[:2]), math.dist(fits, q[:2])) < self.p.avoid_radius_m]

    def _fallback(self) -> tuple[np.ndarray, str] | None:
        """With every object felt passed by, the one whose latest failure is the oldest (the first felt of
        those): the first felt would be taken every time, and a still world fails it the same way (over the
        bus, a sponge by a wall was taken 8 looks running, two other objects passed by, Dec. 24)."""
        if not self.passed_by:
            return None
        _, point, what = min(self.passed_by, key=lambda c: c[0])  # min keeps the first of equals
        return point, what

    def _object(self, tick: Tick, point: np.ndarray, result: Outcome, where: str) -> Commands:
        """Retreat, then ``found`` over the object felt at ``point`` (:meth:`_object_point`)."""
        self.found = (point, f"{result.outputs.get('sensor', '?')} contact {where}")
        return self._retreat(tick)

    def _retreat(self, tick: Tick) -> Commands:
        up = self.top_hand_z - float(tick.arm.ee_pose[2])
        self._begin("retreat", tick, (0.0, 0.0, 1.0), up, guarded=False)
        return STOP

    def _result(self, tick: Tick) -> Outcome:
        self.owner.measurements["explored_m"] = self.explored
        found = self.found if self.found is not None else self._fallback()
        if found is None:
            return Outcome("none_left", f"exploration: {len(self.rows)} rows swept "
                           f"({self.explored:.2f} m), no contact over the floor",
                           measurements={**self.owner.measurements, "count": 0.0},
                           outputs={"strategy": "exploration", "explored_m": self.explored, "count": 0})
        point, what = found
        # over an object by a wall the point past the contact can be where the open fingers land on the wall
        fits = np.clip(point[:2], self.lo, self.hi)
        rot = self._turn(point)
        xy = fits if rot is self.rot else \
            np.clip(point[:2], *hand_region(self.p.bounds_min, self.p.bounds_max, rot, self.owner.margin))
        top = np.array([xy[0], xy[1], self.owner.top_z()])
        out = self.owner._found(self.owner._hand_over(top, rot), rot, what,
                                contact_point=tuple(point.tolist()), explored_m=self.explored,
                                avoided=self.avoided)
        beyond = float(np.linalg.norm(point[:2] - fits))
        kind = self.owner.embodiment.hand_kind
        if not (self.p.push_cornered and beyond > CORNERED_M and kind in HOOK_FINGER_M):
            return out
        return dataclasses.replace(
            out, event="cornered", outputs={**out.outputs, **self._push(point, HOOK_FINGER_M[kind])},
            message=f"{out.message}: {beyond * 100:.1f} cm beyond where the open hand fits, push it "
                    f"{self.p.push_m:.2f} m toward the middle")

    def _turn(self, point: np.ndarray) -> np.ndarray:
        """The hand's orientation (3, 3) over an object felt at ``point`` (3,): the sweep's; where a grasp
        failed (a remembered place within ``avoid_radius_m``), a quarter turn about the hand's axis, drawn
        half the time, so that a retry closes the fingers the other way across it.  (Over the bus a soup can
        lying along the fingers' closing line, 10 cm long, was felt and approached within 1.5 cm of its
        middle three times running, and each time the fingertips landed on its ends, Dec. 25.)"""
        if not self._near_avoided(point) or int(self.owner.rng.integers(2)) == 0:
            return self.rot
        return down_rotation(self.yaw + math.pi / 2)

    def _push(self, point: np.ndarray, hook: tuple[float, float]) -> dict:
        """The push out of a corner of the object felt at ``point`` (3,) (perception's :func:`push_frame`):
        the hook's pressing finger over the point, as high as the approach's fingertips (the top is not
        known: the slide presses down until it meets it), toward the region's middle, ``push_m`` long."""
        tip = np.array([point[0], point[1], self.owner.top_z()])
        return push_outputs(*push_frame(tip, (self.lo + self.hi) / 2, hook), self.p.push_m, self.p.above_m)


#: Points a random approach draws at most, looking for one where the open hand fits at some yaw (if none
#: does, a random yaw's point is the region's middle on the axis that is too narrow).
POINT_DRAWS = 64
#: The yaws a random approach chooses among (rad, about base z, pointing down): 1 degree apart.
YAW_GRID = tuple(down_rotation(float(y)) for y in np.linspace(-math.pi / 2, math.pi / 2, 180, endpoint=False))


def _shrunk(bounds_min, bounds_max, rot: np.ndarray, margin) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi), each (2,) base x, y, m: the region's x, y shrunk by the open hand's half extent in the base
    frame at orientation ``rot`` (3, 3), from its half extent ``margin`` (2,) along hand x and y; lo > hi on
    an axis where the hand does not fit."""
    m = np.abs(rot[:2, :2]) @ np.asarray(margin, dtype=float)
    return np.asarray(bounds_min[:2], dtype=float) + m, np.asarray(bounds_max[:2], dtype=float) - m


def hand_fits_at(bounds_min, bounds_max, rot: np.ndarray, margin, xy) -> bool:
    """Whether the open hand (half extent ``margin`` (2,) along hand x, y, m) at orientation ``rot`` (3, 3)
    with its axis at base ``xy`` (2,) m lies in the region's x, y."""
    lo, hi = _shrunk(bounds_min, bounds_max, rot, margin)
    return bool((lo - 1e-12 <= xy).all() and (xy <= hi + 1e-12).all())


def hand_region(bounds_min, bounds_max, rot: np.ndarray, margin) -> tuple[np.ndarray, np.ndarray]:
    """Where the hand's axis may be for the open hand to fit in the region at orientation ``rot``.

    Args:
        bounds_min, bounds_max: (3,) the region's corners, base frame, m (only x and y are used).
        rot: (3, 3) the hand's orientation (pointing down).
        margin: (2,) the open hand's half extent along hand x and y, m.

    Returns:
        (lo, hi), each (2,) base x, y, m: the region shrunk by the hand's half extent in the base frame; an
        axis on which the hand does not fit collapses to the region's middle.
    """
    lo, hi = _shrunk(bounds_min, bounds_max, rot, margin)
    mid = (np.asarray(bounds_min[:2], dtype=float) + np.asarray(bounds_max[:2], dtype=float)) / 2
    return np.where(lo <= hi, lo, mid), np.where(lo <= hi, hi, mid)


LEGS = ("descend", "lift", "sweep", "step", "back", "retreat", "hop_up", "hop_over", "land")
#: How far the hand backs off an object the sweep passes by (m), before it hops over it.
BACK_OFF_M = 0.02
#: How far along the row a hop over an object passed by goes (m): about the objects' size across a row
#: (a soup can lying across it, 6.6 cm); a longer one is landed on and hopped again.
HOP_M = 0.06
#: A lever longer than this (m) is not a fingertip contact (a wrench too small to place): not used.
MAX_LEVER_M = 0.15


def _lever(tick: Tick) -> np.ndarray:
    """(3,) base frame: from the wrist's axis to the line of action of the (tared) wrist force, m.

    ``T = r x F``, so the part of ``r`` across ``F`` is ``F x T / |F|^2``.
    """
    w = np.asarray(tick.arm.wrench, dtype=float)
    f, t = w[:3], w[3:]
    ff = float(f @ f)
    if ff < 1e-6:
        return np.zeros(3)
    r = np.cross(f, t) / ff
    if float(np.linalg.norm(r)) > MAX_LEVER_M:
        return np.zeros(3)
    return quat_to_rot(tick.arm.ee_pose[3:]) @ r


#: Where along the force's line a wrist contact is: at this height over the fingertips (m), the distal
#: links' lower part, which meets the objects on a sweep at ``sweep_height_m``.  Over the bus (90 sweep and
#: step contacts of two runs, rebuilt from their traces, Dec. 25), the point across the move read there was
#: 0.7 cm from the true contact on average (3 % over 2 cm); the line's point nearest the wrist, 1.5 and
#: 2.8 cm (28 and 63 % over 2 cm): a finger's tip pushed up and sideways as well as back.
FELT_ABOVE_TIP_M = 0.02
#: A line of action flatter than this (|F_z| / |F|) meets that height too far away to say: its point
#: nearest the wrist is taken.
MIN_LINE_SLOPE = 0.2


def _felt_on_fingers(tick: Tick, below_m: float) -> np.ndarray:
    """(3,) base frame, from the hand: where the (tared) wrist force's line of action is ``below_m`` under
    the hand frame (the fingers' height), or the line's point nearest the wrist (:func:`_lever`) when the
    line is too flat to meet it; zeros for a wrench too small to place."""
    r = _lever(tick)
    if not r.any():
        return r
    f = quat_to_rot(tick.arm.ee_pose[3:]) @ np.asarray(tick.arm.wrench[:3], dtype=float)
    f = f / float(np.linalg.norm(f))
    if abs(f[2]) < MIN_LINE_SLOPE:
        return r
    return r + f * ((-below_m - r[2]) / f[2])


def _across(r: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The horizontal part of ``r`` (3,) across the move ``d`` (3,, unit): where along ``d`` the contact is,
    the force's line does not say."""
    r = r - float(r @ d) * d
    return np.array([r[0], r[1], 0.0])
