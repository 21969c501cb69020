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
from services.executor.primitives import approach_error
from services.executor.primitives.basic import BASE_EVENTS
from services.executor.primitives.unscrew import FINGERS_CENTRE

#: Fingertips past the hand frame along its z, open hand, per hand kind (m; models/*.xml).
FINGERTIP_M = {"barrett": 0.144, "sdh2": 0.175, "parallel": 0.054}
#: The hand frame above a cap's centre where the grasping fingertips close on its side, per hand kind (m;
#: measured in tests/test_primitive_unscrew.py), for a cap of CAP_REFERENCE_RADIUS_M ...
CAP_GRASP_HEIGHT_M = {"barrett": 0.125, "sdh2": 0.167}
CAP_REFERENCE_RADIUS_M = 0.015
#: ... and how much higher per m of cap radius more (none for a narrower cap), as the pinch closes less far,
#: per hand kind (m/m).  A Barrett fingertip curls up as it closes: over the 8 bottles (caps 25 to 60 mm)
#: the pinch's contacts lay 123.1 mm under the palm at 15.2 mm off the cap axis and 132.0 mm at 33.6 mm
#: (0.48 mm/mm, Dec. 24); at one height for all, bottle 4's 60 mm cap was pinched 5.5 mm under its centre,
#: below its skirt on the jar's rim, and its twists turned nothing.  The SDH2's pinch pads stay within 2 mm
#: of one height from 17 to 42 mm (its model's pad sites, 142.0 to 143.7 mm).
CAP_GRASP_HEIGHT_PER_RADIUS = {"barrett": 0.48, "sdh2": 0.0}
#: The widest cap the height follows, m (the open pinch's fingertips stand 68 mm off the axis).
CAP_MAX_RADIUS_M = 0.04
#: Default detection region: the table top between the hands at home (y = +-0.35 m, the fingers hanging into
#: view down to z ~ 0.83 m: perception has no self-filter yet), up to 30 cm above it (base frame, m).
TABLE_BOUNDS_MIN = (0.25, -0.28, 0.74)
TABLE_BOUNDS_MAX = (0.75, 0.28, 1.05)
PICKS = ("nearest", "random", "largest", "highest")
#: How often a random pick prefers an object whose approach has room (walls, other objects) to the first one
#: drawn.  Always (1.0) let the one object with room take every look while it stayed in the box: a rubber duck
#: whose top a fingertip met, 21 looks in a row until the plan's bound (seed 7, Dec. 2026); the others drawn
#: now and then may come out, or move.
CLEAR_FIRST = 0.75
#: Hand yaws tried over a half turn for an approach with no room for the fingers along its hand x.
ROOM_YAW_STEPS = 12
#: A footprint this many times longer than wide is elongated: the fingers close across its narrow side
#: (measured in the box: a sponge (9 x 6 x 3 cm) and a toy hammer lying flat are held closing across,
#: never along, where the fingertips land on their top and close over them).
ELONGATED_RATIO = 1.25
#: The approach moves this far at most along its hand y to keep the fingers standing off that axis (the
#: Barrett's f1 and f2) over the floor, not a wall's top (m): they close along the hand x, so the object stays
#: between them (Dec. 2026: grasps 3 cm from a wall met a contact 2 cm down, at the walls' top height, then
#: closed on nothing, 8 times in one run; the wall is our reading of it, not measured).
MAX_SIDE_SHIFT_M = 0.03
#: An elongated object's approach across its narrow side, by a wall, moves along its hand x off the wall so
#: far that the object keeps this gap to the open fingers' inner faces (m), which stand FINGER_FACE_M inside
#: ``finger_room_m`` (the Barrett's pads 5 cm off its centre, 1 cm thick, and a margin); it is taken if its
#: room then falls short of ``finger_room_m`` by no more than CLOSE_ROOM_SLACK_M (the region stands 1.5 cm
#: inside the walls: the open fingers' outer faces still clear the wall by 5 mm, and close away from it).
CLOSE_SHIFT_GAP_M = 0.005
FINGER_FACE_M = 0.015
CLOSE_ROOM_SLACK_M = 0.015
#: The variants of an elongated object's approach across it, drawn by a random pick's retries: moved this far
#: along the object (m), or turned this much about the vertical (rad).
ACROSS_SLIDE_M = 0.02
ACROSS_TURN_RAD = math.radians(15.0)
#: An approach point this near the cluster's footprint centre is one object's (perception approaches merged
#: objects over the top of the highest, off the centre), m.
ONE_OBJECT_TOL_M = 1e-3
#: The open fingers seen from above, per hand kind: each finger's footprint as (x_min, x_max, y_min, y_max)
#: in the hand frame, m (models/barrett_bh8.xml, its default cylindrical preshape open: F1 and F2 at
#: (0.05, +-0.025), F3 at (-0.05, 0), each 1.8 x 2 cm).  The room along the hand x alone misses F1 and F2
#: standing 2.5 cm off it: turned 30 deg in a corner, F2 met the wall's top (7 grasps in a run, Dec. 2026).
FINGER_FOOTPRINT_M = {"barrett": ((0.041, 0.059, 0.015, 0.035), (0.041, 0.059, -0.035, -0.015),
                                  (-0.059, -0.041, -0.01, 0.01))}
#: The same for the pinch (F1 and F2 opposed across the hand y, F3 open on the hand's -x side;
#: models/barrett_bh8.xml at spread 90 deg: F1's and F2's proximal joints at (0, +-0.075)), and the span
#: between F1's and F2's inner faces there, m.  The pinch opens 13.2 cm where the default preshape opens
#: 8.2 cm (F3 to F1/F2): a flat object by a wall, whose narrow side has no room for a finger, fits it along
#: its length (a sponge 5 mm from a wall: three grasps along its 9 cm landed the fingertips on its top,
#: Dec. 2026).
PINCH_FOOTPRINT_M = {"barrett": ((-0.01, 0.01, 0.066, 0.084), (-0.01, 0.01, -0.084, -0.066),
                                 (-0.059, -0.041, -0.01, 0.01))}
PINCH_SPAN_M = {"barrett": 0.132}
#: A pinch is taken along an object no longer than its span less this at each end, m.
PINCH_MARGIN_M = 0.01
#: Where no approach has the room, the fingers may reach this far past the region's edge (m): the region
#: stands 1.5 cm inside the walls (services/tools/box_inputs.py), so 5 mm stay to the wall.
FOOTPRINT_SLACK_M = 0.01
#: Of the turns tried where none has the room, a random pick draws among those whose fingers clear the
#: region's edge within this of the clearest (m): a retry differs, as the world may not.
FOOTPRINT_DRAW_M = 0.005
#: Hand yaws tried, over a whole turn (the Barrett's F3 stands alone on one side), where none has the room.
FOOTPRINT_YAW_STEPS = 24
#: The open fingers come down this far at least from the other objects' footprints, where some approach
#: allows it, m (a finger landing on a tennis ball beside a sponge stopped the hand 3 cm over the sponge,
#: which the fingers then closed over, 4 times in a run, Dec. 2026).
OTHERS_GAP_M = 0.005
#: The hook preshape's pressing finger, per hand kind: where its tip is in the hand frame, (hand x, depth
#: below the hand frame), m (the Barrett's F3, straight down; the SDH2's thumb, open, leaning back 20 deg;
#: tests/test_primitive_basic.py's slide).  A push out of a corner presses it on the object's top.
HOOK_FINGER_M = {"barrett": (-0.043, 0.144), "sdh2": (-0.083, 0.169)}
#: The pressing fingertip starts this far over the object's top before the slide presses down, m.
PUSH_CLEARANCE_M = 0.008
#: The hook preshape's other fingers seen from above, per hand kind, (x_min, x_max, y_min, y_max) in the hand
#: frame, m, and how far their lowest point stands over the object's top while the pressing finger presses
#: on it, m (models/barrett_bh8.xml: F1 and F2 0.3 closed span x -0.049..0.057, y +-0.035, their lowest
#: point 3.8 cm over F3's tip, which presses up to 1.5 cm into the top).  A push's path is checked against
#: the other objects with them (:meth:`DetectObjects._push_clear`).
HOOK_FOOTPRINT_M = {"barrett": (-0.049, 0.057, -0.035, 0.035)}
HOOK_OVER_TOP_M = {"barrett": 0.023}
#: A push may carry one other object ahead of the pushed one, when that one is flat beside it: its top this
#: far under the pushed one's top at least (m; a tennis ball's middle stands 3.35 cm under its top, a
#: sponge's top 3.7 cm under the ball's), and its own footprint, swept ``push_m`` the same way, keeps
#: :data:`OTHERS_GAP_M` from the rest and :data:`FOOTPRINT_SLACK_M` within the region.  A ball in a corner
#: and a sponge 7 mm from it jammed a run over the bus: every grasp of either had no room and no push was
#: clear (3 of 5 out in 24 looks, Dec. 2026); the fingertip presses the ball with ~7 N, the sponge (20 g)
#: slides at 0.2 N.
CARRY_BELOW_TOP_M = 0.025
#: A push whose path is not clear at its full length is tried this long, m (``push_min_m``'s default): the
#: ball of that jam, its push carrying the sponge 8 cm, would have shoved it into a third object by the
#: other wall; 4 cm, the ball rolls 2 cm off the corner (over the bus, 20 grasps closed on nothing in the
#: same jam with a third object left, Dec. 22).
PUSH_MIN_M = 0.04

#: How near (x, y, m) to ``avoid_position`` an object is taken last: a grasp's alignment moves the hand up
#: to 3 cm (three 1 cm corrections in the box plan) from the approach.
AVOID_RADIUS_M = 0.04
#: Places of failed grasps a look remembers (its ``avoided`` output, the next look's ``avoid_earlier``): with
#: the last one only, two objects that both fail took turns (in process, seed 925757154, Dec. 2026).
AVOID_MEMORY = 3


def avoided_places(earlier, position, radius_m: float, bounds=None) -> list[tuple[float, ...]]:
    """The places a look takes last: ``earlier`` (the last look's ``avoided``) then ``position`` (where the
    last grasp failed; None: none), the :data:`AVOID_MEMORY` latest, a place within half ``radius_m`` (x, y)
    of a later one dropped; each (3,) m, base frame, oldest first.

    ``bounds`` ((3,), (3,)) m: where the look looks; a place farther than ``radius_m`` (x, y) outside them is
    dropped first, so that it does not take the memory's room.  (The plan's back-off out of a failed carry
    begins over the place pose, outside the box; over the bus such a place pushed out one of the three
    objects a sweep kept failing on, Dec. 24.)
    """
    places = list(earlier)  # tuples of floats, made so by make_params
    if position is not None:
        places.append(position)
    if bounds is not None:
        lo, hi = np.asarray(bounds[0][:2], dtype=float), np.asarray(bounds[1][:2], dtype=float)
        places = [q for q in places if math.dist(q[:2], np.clip(q[:2], lo, hi)) <= radius_m]
    kept: list[tuple[float, ...]] = []
    for q in reversed(places):
        if all(math.dist(q[:2], k[:2]) >= radius_m / 2 for k in kept):
            kept.append(q)
    return kept[:AVOID_MEMORY][::-1]


#: A footprint's corner points sampled per side, to test it against another's (m-scale shapes; 3: the
#: corners and the middle of each side).
RECT_SAMPLES = 3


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
        return self.embodiment.queries

    def fingertip_m(self, override: float | None) -> float:
        return kind_default(FINGERTIP_M, self.embodiment, override, f"{self.name}: fingertip_m")


def since_reset_ns(stamp_ns: int, tick: Tick) -> int:
    """A snapshot's sim time since the cell's last reset, ns (>= 0): what a draw is seeded with, so that a
    trial repeats whatever the cell did before its reset (an absolute stamp changes with that)."""
    return max(int(stamp_ns) - int(tick.reset_stamp_ns), 0)


def kind_default(table, embodiment, override, where: str):
    """``override``, or ``table``'s value for the embodiment's hand kind.

    Raises:
        ParamError: naming ``where`` (the primitive and parameter), when the kind has no default.
    """
    if override is not None:
        return override
    try:
        return table[embodiment.hand_kind]
    except KeyError:
        raise ParamError(f"{where}: no default for hand kind {embodiment.hand_kind!r}; give it") from None


def footprint_sides(cluster: ObjectCluster) -> tuple[float, float]:
    """(long, short) sides of the cluster's horizontal footprint, m: the extents along its two most
    horizontal principal axes."""
    axes = np.asarray(cluster.axes, dtype=float).reshape(3, 3)  # columns: the eigenvectors
    horizontal = np.argsort(-np.linalg.norm(axes[:2, :], axis=0))[:2]
    long_side, short_side = sorted((float(cluster.extent[j]) for j in horizontal), reverse=True)
    return long_side, short_side


def footprint_elongation(cluster: ObjectCluster) -> float:
    """Length over width of the cluster's horizontal footprint (1 for a round footprint)."""
    long_side, short_side = footprint_sides(cluster)
    return long_side / short_side if short_side > 1e-6 else math.inf


def footprint_rect(cluster: ObjectCluster) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cluster's horizontal footprint as a rectangle: (centre (2,), axes (2, 2) its columns the unit
    sides, half sizes (2,)), m; its two most horizontal principal axes flattened."""
    axes = np.asarray(cluster.axes, dtype=float).reshape(3, 3)
    horizontal = np.argsort(-np.linalg.norm(axes[:2, :], axis=0))[:2]
    sides = axes[:2, horizontal]
    sides = sides / np.maximum(np.linalg.norm(sides, axis=0), 1e-9)
    half = np.array([float(cluster.extent[j]) / 2 for j in horizontal])
    return np.asarray(cluster.centroid[:2], dtype=float), sides, half


def rect_distance(points: np.ndarray, rect) -> np.ndarray:
    """Signed distance (N,) m of points (N, 2) to a :func:`footprint_rect` (negative inside)."""
    centre, sides, half = rect
    local = np.abs((points - centre) @ sides) - half
    outside = np.linalg.norm(np.maximum(local, 0.0), axis=1)
    return outside + np.minimum(local.max(axis=1), 0.0)


def rect_gap(a, b) -> float:
    """The gap (m) between two :func:`footprint_rect` rectangles along the axis that separates them most (of
    their four sides' directions); negative: they overlap.  It is never more than their distance."""
    best = -math.inf
    for rect in (a, b):
        for n in np.asarray(rect[1]).T:
            reach = float(np.abs(a[1].T @ n) @ a[2] + np.abs(b[1].T @ n) @ b[2])
            best = max(best, abs(float((np.asarray(b[0]) - a[0]) @ n)) - reach)
    return best


def swept_rect(rect: tuple[np.ndarray, np.ndarray, np.ndarray], d: np.ndarray,
               along: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A :func:`footprint_rect` ``rect`` swept ``along`` (m) in the unit direction ``d`` (2,): a rectangle
    with sides along and across ``d`` that bounds the footprint from its start to its end."""
    frame = np.column_stack([d, [-d[1], d[0]]])
    centre, sides, half = rect
    reach = np.abs(frame.T @ sides) @ half
    return centre + d * along / 2, frame, np.array([reach[0] + along / 2, reach[1]])


def open_span_m(kind: str) -> float:
    """Between the open fingers' inner faces along the hand x, m (:data:`FINGER_FOOTPRINT_M`; the Barrett's
    F3 to F1/F2: 8.2 cm): an object longer than this along the closing does not go between them."""
    feet = FINGER_FOOTPRINT_M[kind]
    return min(r[0] for r in feet if r[0] > 0) - max(r[1] for r in feet if r[1] < 0)


def _alone(cluster: ObjectCluster) -> bool:
    """Whether ``cluster`` looks like one object: its first approach over its footprint's centre (over the top
    of one of several merged objects it is off it)."""
    return math.dist(cluster.approaches[0][:2], cluster.centroid[:2]) < ONE_OBJECT_TOL_M


def _pose(pos: np.ndarray, rot: np.ndarray) -> tuple[float, ...]:
    return (*(float(v) for v in pos), *(float(v) for v in rot_to_quat(rot)))


def push_frame(top: np.ndarray, middle: np.ndarray, hook: tuple[float, float]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A push out of a corner (vision's of a cluster, exploration's of a point felt), base frame.

    Args:
        top: (3,) m, where the hook's pressing finger goes, :data:`PUSH_CLEARANCE_M` under it.
        middle: (2,) m, the region's middle, where the push goes.
        hook: the pressing finger's hand x and depth below the hand frame, m (:data:`HOOK_FINGER_M`).

    Returns:
        (the direction (2,), unit, toward ``middle``; the hand's rotation (3, 3), its x that way; the hand's
        position (3,)).
    """
    d = middle - top[:2]
    norm = float(np.linalg.norm(d))
    d = d / norm if norm > 1e-9 else np.array([1.0, 0.0])
    rot = down_rotation(math.atan2(d[1], d[0]))
    x_off, depth = hook
    hand = top - rot @ np.array([x_off, 0.0, 0.0]) + [0.0, 0.0, depth + PUSH_CLEARANCE_M]
    return d, rot, hand


def push_outputs(d: np.ndarray, rot: np.ndarray, hand: np.ndarray, along: float, above_m: float) -> dict:
    """A :func:`push_frame`'s outputs: ``push_approach`` (7,), ``push_above`` (it ``above_m`` higher) and
    ``push_target`` (3,), the hand ``along`` (m) further along ``d``."""
    target = hand + along * np.array([d[0], d[1], 0.0])
    return {"push_approach": _pose(hand, rot), "push_above": _pose(hand + [0.0, 0.0, above_m], rot),
            "push_target": tuple(float(v) for v in target)}


# ------------------------------------------------------------------ detect_objects


def check_bounds(bounds_min, bounds_max) -> None:
    """ParamError naming both corners when ``bounds_min`` is above ``bounds_max`` on some axis."""
    low = [f"{a} > {b}" for a, b in zip(bounds_min, bounds_max, strict=True) if a > b]
    if low:
        raise ParamError(f"bounds_min {bounds_min} is above bounds_max {bounds_max} ({low})")


def _bounds_doc(which: str) -> str:
    return f"{which} corner (3,) of the region to look in, base frame (the known box's inside, or the table)"


@dataclasses.dataclass(frozen=True)
class DetectObjectsParams:
    bounds_min: tuple[float, ...] = param(TABLE_BOUNDS_MIN, unit="m", length=3, lo=-5.0, hi=5.0,
                                          doc=_bounds_doc("lower"))
    bounds_max: tuple[float, ...] = param(TABLE_BOUNDS_MAX, unit="m", length=3, lo=-5.0, hi=5.0,
                                          doc=_bounds_doc("upper"))
    pick: str = param("nearest", choices=PICKS,
                      doc="which object: nearest the hand, random (seeded; its approach drawn too), largest "
                          "(most points), highest (these take the approach that turns the wrist least)")
    seed: int = param(0, lo=0, hi=2**31 - 1,
                      doc="seed of a random pick (drawn with the snapshot stamp: retries differ)")
    min_points: int = param(30, lo=1, hi=100_000, doc="clusters with fewer points are not objects")
    clear_first: float = param(CLEAR_FIRST, lo=0.0, hi=1.0,
                               doc="a random pick takes the first drawn object whose approach has room with "
                                   "this probability, else the first drawn (see CLEAR_FIRST)")
    clearance_m: float = param(0.015, unit="m", lo=0.0, hi=0.3, doc="fingertips this far above the object")
    above_m: float = param(0.08, unit="m", lo=0.0, hi=0.5,
                           doc="the waypoint above the approach: down onto it, up from it with the object")
    over_z_m: float = param(0.0, unit="m", lo=0.0, hi=5.0,
                            doc="the approach's fingertips no lower than this base z (a box's walls' top "
                                "and a margin: the arm's planner keeps the hand clear of them, the grasp "
                                "comes down the rest); 0: no floor")
    finger_room_m: float = param(0.06, unit="m", lo=0.0, hi=0.5,
                                 doc="room inside the region wanted along the hand x, both ways, at the "
                                     "approach (the open Barrett's fingers stand 5 cm off its centre on x)")
    finger_room_y_m: float = param(0.04, unit="m", lo=0.0, hi=0.5,
                                   doc="room wanted along the hand y, both ways (the Barrett's f1 and f2 "
                                       "stand 2.5 cm off its centre on y, 1 cm wide); the approach moves "
                                       "along y for it, up to MAX_SIDE_SHIFT_M")
    fingertip_m: float | None = param(None, unit="m", lo=0.0, hi=0.5,
                                      doc="fingertips past the hand frame; None: the hand kind's")
    query_timeout_s: float = param(10.0, unit="s", lo=0.1, hi=120.0, doc="wall seconds for the answer")
    push_cornered: bool = param(False, doc="say `cornered` (a push toward the region's middle, for the "
                                           "slide primitive) for an object alone that no approach takes by "
                                           "a wall or in a corner (see DetectObjects)")
    push_m: float = param(0.08, unit="m", lo=0.01, hi=0.3,
                          doc="how far the push's hand travels toward the region's middle (a ball rolled by "
                              "a fingertip on its top moves half as far)")
    push_min_m: float = param(PUSH_MIN_M, unit="m", lo=0.01, hi=0.3,
                              doc="a push whose path is not clear at push_m is tried this long (when "
                                  "shorter), to get the object off the wall before the others meet it")
    avoid_position: tuple[float, ...] | None = param(
        None, unit="m", length=3, lo=-5.0, hi=5.0,
        doc="a random pick takes an object this near (`avoid_radius_m`, in x, y) last: where the last grasp "
            "failed (a plan's back-off's start_position); None: none")
    avoid_earlier: tuple[tuple[float, ...], ...] = param(
        (), unit="m", lo=-5.0, hi=5.0, item_length=3,
        doc="more places (3,) taken last, as avoid_position: the last look's `avoided` output")
    avoid_radius_m: float = param(AVOID_RADIUS_M, unit="m", lo=0.0, hi=0.5,
                                  doc="see avoid_position (the grasp's alignment moves the hand up to 3 cm)")

    def validate(self) -> None:
        check_bounds(self.bounds_min, self.bounds_max)


class DetectObjects(_Asking):
    """Detect the objects in a region and choose one to grasp (Sec. 3.4.1, 3.4.3 'vision').

    Events: ``found`` (outputs ``approach``: hand pose (7,) over the chosen object, fingertips
    ``clearance_m`` above its top, or at ``over_z_m`` if that is higher; ``approach_waypoints`` and
    ``carry_waypoints``: ``[above]``, the approach raised by ``above_m``; ``centroid`` (3,), ``extent``
    (3,) m; ``count``: objects seen; ``preshape``: the grasp's PREGRASP_TYPE for this approach, ``default``
    or ``pinch`` (a flat object by a wall, along its length: :meth:`_pinch`)),
    ``none_left`` (no cluster in the region), ``failure`` (no answer, or an object with no approach),
    and with ``push_cornered`` ``cornered``: the chosen object's approach puts an open finger past the
    region's edge (a tennis ball in a corner of the box: 16 grasps of 16 came down on the wall's top, Dec.
    2026) or closes along a length the open hand cannot span (:meth:`_cornered`), and the push's path is
    clear of the other objects (:meth:`_push_clear`); a look where no object has room takes such a push
    before a grasp with no room -- ``found``'s outputs, and ``push_approach`` (hand pose (7,), hand x
    toward the region's middle, the hook's pressing finger :data:`PUSH_CLEARANCE_M` over the object's top
    centre), ``push_above`` (it raised by ``above_m``) and ``push_target`` (3,) (the hand ``push_m``
    further toward the middle, ``push_min_m`` where only that is clear): a slide from there rolls or slides
    the object out.
    """

    name = "detect_objects"
    implementation = "detect_objects_pointcloud"
    Params = DetectObjectsParams
    events = (*BASE_EVENTS, "found", "none_left", "cornered")

    def __init__(self, params, common, embodiment):
        super().__init__(params, common, embodiment)
        self.fingertip = self.fingertip_m(params.fingertip_m)
        self.others: list[ObjectCluster] = []  # the objects not chosen, whose tops the fingers keep off
        self.preshape = "default"  # the grasp's preshape for the approach chosen (set by _best_approach)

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
        # a random pick draws from (seed, the snapshot's time since the reset): a retry, on a later snapshot,
        # may take another object or approach (the one it failed on may be out of the arm's reach); a run
        # repeats with its seed
        since = since_reset_ns(answer.stamp_ns, tick)
        rng = np.random.default_rng([self.params.seed, since])
        # (a stream of its own: the pick's and the approach's draws stay those of the same seed and stamp)
        prefer = np.random.default_rng([self.params.seed, since, 1]).random()
        chosen, grasp = self._choose_graspable(objects, tick, rng, prefer < self.params.clear_first)
        if grasp is None:
            return Outcome(BaseEvent.FAILURE.value, "detect_objects: the object has no approach vector")
        rot = quat_to_rot(grasp[3:])
        hand = np.array(grasp[:3]) - rot[:, 2] * (self.fingertip + self.params.clearance_m)
        tips_z = float(hand[2] + rot[2, 2] * self.fingertip)
        if tips_z < self.params.over_z_m:
            hand[2] += self.params.over_z_m - tips_z
        approach = _pose(hand, rot)
        above = _pose(hand + [0.0, 0.0, self.params.above_m], rot)
        outputs = {"approach": approach, "approach_waypoints": [above], "carry_waypoints": [above],
                   "centroid": tuple(chosen.centroid), "extent": tuple(chosen.extent),
                   "top_z": float(chosen.top_z), "count": len(objects), "preshape": self.preshape,
                   "avoided": self.avoided()}
        where = f"the {self.params.pick} at {np.round(chosen.centroid, 3).tolist()}"
        measurements = {"count": float(len(objects)), "n_points": float(chosen.n_points)}
        if (along := self._pushable(chosen, grasp)) is not None:
            return Outcome("cornered", f"{len(objects)} object(s); {where}: no approach takes it by the "
                                       f"walls: push it {along:.2f} m toward the middle",
                           measurements=measurements, outputs={**outputs, **self._push(chosen, along)})
        return Outcome("found", f"{len(objects)} object(s); {where}", measurements=measurements,
                       outputs=outputs)

    def _pushable(self, cluster: ObjectCluster, grasp: tuple[float, ...] | None) -> float | None:
        """How far (m) the hand pushes ``cluster`` when ``push_cornered`` says ``cornered`` for it and its
        ``grasp``: it is :meth:`_cornered` and the push's path is clear (:meth:`_push_clear`) at ``push_m``,
        else at ``push_min_m``; None: no push."""
        p = self.params
        if not (p.push_cornered and grasp is not None and self._cornered(cluster, grasp)):
            return None
        lengths = [p.push_m] + ([p.push_min_m] if p.push_min_m < p.push_m else [])
        return next((along for along in lengths if self._push_clear(cluster, along)), None)

    def _cornered(self, cluster: ObjectCluster, grasp: tuple[float, ...]) -> bool:
        """Whether a push should come before the grasp: the hand kind has a hook finger, ``cluster`` is one
        object, and ``grasp`` (the default preshape) either puts an open finger past the region's edge by
        more than :data:`FOOTPRINT_SLACK_M`, or is :meth:`_too_long`."""
        kind = self.embodiment.hand_kind
        if kind not in HOOK_FINGER_M or kind not in FINGER_FOOTPRINT_M or self.preshape != "default":
            return False
        if not _alone(cluster):
            return False
        return self._wall_clearance(grasp) + FOOTPRINT_SLACK_M < -1e-12 or self._too_long(cluster, grasp)

    def _too_long(self, cluster: ObjectCluster, grasp: tuple[float, ...]) -> bool:
        """Whether ``grasp`` (the default preshape, over one object) closes along an object longer than the
        open hand's span (:func:`open_span_m`): a toy hammer by a wall, no room across it and too long for
        the pinch, was approached along its length 16 times, each closing on nothing (Dec. 2026)."""
        kind = self.embodiment.hand_kind
        if kind not in FINGER_FOOTPRINT_M or self.preshape != "default" or not _alone(cluster):
            return False
        _, sides, half = footprint_rect(cluster)
        along = sides[:, int(np.argmax(half))]
        closing = quat_to_rot(grasp[3:])[:2, 0]
        too_long = 2.0 * float(np.max(half)) > open_span_m(kind)
        return too_long and abs(float(closing @ along)) > math.cos(math.pi / 4)

    def _push_frame(self, cluster: ObjectCluster) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The push of ``cluster`` (:func:`push_frame`), the hook's finger over its top centre."""
        middle = (np.asarray(self.params.bounds_min[:2]) + np.asarray(self.params.bounds_max[:2])) / 2
        top = np.array([*cluster.approaches[0][:2], cluster.top_z])
        return push_frame(top, middle, HOOK_FINGER_M[self.embodiment.hand_kind])

    def _push(self, cluster: ObjectCluster, along: float) -> dict:
        """The push's outputs (see the class): :meth:`_push_frame`, the target ``along`` (m) further."""
        return push_outputs(*self._push_frame(cluster), along, self.params.above_m)

    def _push_paths(self, cluster: ObjectCluster, along: float) -> list[tuple[tuple, float]]:
        """What the push sweeps, as :func:`footprint_rect` rectangles with the height (base z, m) under which
        an object does not meet it: the object's footprint moved ``along`` (m) toward the middle (every
        other object meets it), and the hook's other fingers (:data:`HOOK_FOOTPRINT_M`) moved as far (an
        object lower than the pushed one's top plus :data:`HOOK_OVER_TOP_M` passes under them)."""
        kind = self.embodiment.hand_kind
        d, rot, hand = self._push_frame(cluster)
        own = swept_rect(footprint_rect(cluster), d, along)
        paths = [(own, -math.inf)]
        if kind in HOOK_FOOTPRINT_M:
            x0, x1, y0, y1 = HOOK_FOOTPRINT_M[kind]
            frame = own[1]  # the hooks sweep along the same direction
            mid = hand[:2] + rot[:2, :2] @ [(x0 + x1) / 2, (y0 + y1) / 2] + d * along / 2
            hook = (mid, frame, np.array([(x1 - x0) / 2 + along / 2, (y1 - y0) / 2]))
            paths.append((hook, float(cluster.top_z) + HOOK_OVER_TOP_M[kind]))
        return paths

    def _push_clear(self, cluster: ObjectCluster, along: float) -> bool:
        """Whether the push of ``cluster``, the hand ``along`` (m), keeps :data:`OTHERS_GAP_M` from the
        other objects' footprints along its paths (:meth:`_push_paths`).  In a box of five, a push with no
        such check shoved the object into the others, three times in a run, the hand stuck at 124 N after
        the third (over the bus, Dec. 2026); pushing only the last object left others by a wall to fail 12
        grasps running.  One flat object the pushed one meets may be carried ahead of it
        (:data:`CARRY_BELOW_TOP_M`, :meth:`_carry_clear`)."""
        carried = []
        paths = self._push_paths(cluster, along)
        for other in self.others:
            rect = footprint_rect(other)
            for i, (path, under) in enumerate(paths):
                if float(other.top_z) > under and rect_gap(path, rect) < OTHERS_GAP_M - 1e-12:
                    if i == 0 and self._carriable(cluster, other):  # met by the pushed object, not the hand
                        carried.append(other)
                        continue
                    return False
        return len(carried) <= 1 and all(self._carry_clear(cluster, c, along) for c in carried)

    def _carriable(self, cluster: ObjectCluster, other: ObjectCluster) -> bool:
        """Whether the push of ``cluster`` may carry ``other`` ahead of it: one object, flat beside it
        (:data:`CARRY_BELOW_TOP_M`)."""
        return _alone(other) and float(other.top_z) <= float(cluster.top_z) - CARRY_BELOW_TOP_M

    def _carry_clear(self, cluster: ObjectCluster, carried: ObjectCluster, along: float) -> bool:
        """Whether ``carried``'s footprint swept ``along`` (m) with the push of ``cluster`` keeps
        :data:`OTHERS_GAP_M` from every object but those two and stays within the region but for
        :data:`FOOTPRINT_SLACK_M` (pushed into a wall or a third object, the two would jam the hand)."""
        d = self._push_frame(cluster)[0]
        rect = footprint_rect(carried)
        swept = swept_rect(rect, d, along)
        for other in self.others:
            if other is not carried and rect_gap(swept, footprint_rect(other)) < OTHERS_GAP_M - 1e-12:
                return False
        # the region is convex: the footprint's corners where the push starts and ends bound the sweep
        centre, sides, half = rect
        signs = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=float)
        start = centre + (signs * half) @ sides.T  # (4, 2)
        corners = np.vstack([start, start + d * along])
        return self._region_clearance(corners) + FOOTPRINT_SLACK_M >= -1e-12

    def _choose_graspable(self, objects: list[ObjectCluster], tick: Tick, rng: np.random.Generator,
                          prefer_room: bool = True) -> tuple[ObjectCluster, tuple[float, ...] | None]:
        """The object of the ``pick`` strategy and its approach (:meth:`_best_approach`; None: it has no
        approach).  A random pick draws the objects in a random order and takes the first whose approach
        keeps the open fingers within the region (:data:`FOOTPRINT_SLACK_M`) and off the other objects
        (:data:`OTHERS_GAP_M`), the first drawn when none does: an object whose every approach lands a finger
        on its neighbour mostly waits until that one is out (a sponge beside a tennis ball, Dec. 2026); an
        approach closing along a length the open hand cannot span (:meth:`_too_long`) has no room.  When none
        has room, the first drawn that :meth:`_pushable` says can be pushed is taken.
        Without ``prefer_room`` (drawn with probability 1 - ``clear_first``) the look takes the first drawn
        whatever its room."""
        if self.params.pick != "random" or self.embodiment.hand_kind not in FINGER_FOOTPRINT_M:
            chosen = self._choose(objects, rng)
            self.others = [c for c in objects if c is not chosen]
            return chosen, (self._best_approach(chosen, tick, rng) if chosen.approaches else None)
        tried = []
        order = self._avoided_last(objects, rng.permutation(len(objects)))
        if not prefer_room:
            order = order[:1]  # this look takes the first drawn, room or not
        for i in order:
            chosen = objects[int(i)]
            self.others = [c for c in objects if c is not chosen]
            grasp = self._best_approach(chosen, tick, rng) if chosen.approaches else None
            tried.append((chosen, grasp, self.others, self.preshape))
            if grasp is not None and self._clearance_score(grasp, self._footprint(self.preshape)) >= -1e-12 \
                    and not self._too_long(chosen, grasp):
                return chosen, grasp
        # none has room: a push out of a corner or off a wall, where its path is clear, before a blind grasp
        # (over the bus, Dec. 2026: a toy hammer by a wall waited there while 12 grasps failed around it)
        for chosen, grasp, self.others, self.preshape in tried:
            if self._pushable(chosen, grasp) is not None:
                return chosen, grasp
        chosen, grasp, self.others, self.preshape = tried[0]
        return chosen, grasp

    def avoided(self) -> list[tuple[float, ...]]:
        """The places taken last (the ``avoided`` output): see :func:`avoided_places`."""
        p = self.params
        return avoided_places(p.avoid_earlier, p.avoid_position, p.avoid_radius_m,
                              (p.bounds_min, p.bounds_max))

    def _avoided_last(self, objects: list[ObjectCluster], order: np.ndarray) -> list[int]:
        """``order`` (indices into ``objects``) with those near a place of :meth:`avoided` (any of their
        approach points or their centroid within ``avoid_radius_m`` in x, y) moved to its end: a still world
        fails the same grasp the same way (over the bus, Dec. 2026: one object approached and missed 16 looks
        running, while three others stayed in the box)."""
        spots = [np.asarray(q[:2], dtype=float) for q in self.avoided()]
        if not spots:
            return [int(i) for i in order]

        def near(c: ObjectCluster) -> bool:
            points = [np.asarray(q[:2], dtype=float) for q in (c.centroid, *c.approaches)]
            gap = min(float(np.linalg.norm(q - s)) for q in points for s in spots)
            return gap < self.params.avoid_radius_m

        flags = [near(objects[int(i)]) for i in order]
        return [int(i) for i, f in zip(order, flags, strict=True) if not f] + \
            [int(i) for i, f in zip(order, flags, strict=True) if f]

    def _choose(self, objects: list[ObjectCluster], rng: np.random.Generator) -> ObjectCluster:
        """The object of the ``pick`` strategy (``rng`` draws a random pick)."""
        pick = self.params.pick
        if pick == "random":
            return objects[int(rng.integers(len(objects)))]
        if pick == "largest":
            return max(objects, key=lambda c: c.n_points)
        if pick == "highest":
            return max(objects, key=lambda c: c.top_z)
        return min(objects, key=lambda c: float(np.linalg.norm(np.array(c.centroid) - self.origin)))

    def _room(self, approach: tuple[float, ...], one_way: np.ndarray | None = None, axis: int = 0) -> float:
        """Room (m) along the approach's hand x (``axis`` 1: its hand y), both ways (or only along ``one_way``
        (3,)), from its point to the edge of the region's xy."""
        x = quat_to_rot(approach[3:])[:2, axis]
        p = np.asarray(approach[:2], dtype=float)
        lo, hi = np.asarray(self.params.bounds_min[:2]), np.asarray(self.params.bounds_max[:2])
        room = math.inf
        for d in ((x, -x) if one_way is None else (np.asarray(one_way)[:2],)):
            for i in range(2):
                if abs(d[i]) > 1e-9:
                    edge = hi[i] if d[i] > 0 else lo[i]
                    room = min(room, max(float((edge - p[i]) / d[i]), 0.0))
        return room

    def _clear_sides(self, approach: tuple[float, ...]) -> tuple[float, ...]:
        """``approach`` moved along its hand y, away from the nearer edge of the region, by what its fingers
        lack of ``finger_room_y_m`` there; as it is when that is more than :data:`MAX_SIDE_SHIFT_M` or the
        other side then lacks the room.  (Along the hand x it is never moved: the fingers close along it, and
        moved, they closed off the object's middle -- a sponge 3.6 cm from a wall, Dec. 2026.)"""
        y = quat_to_rot(approach[3:])[:, 1]
        y = np.array([y[0], y[1], 0.0])
        want = self.params.finger_room_y_m
        for d in (y, -y):
            ahead = self._room(approach, one_way=d, axis=1)
            if ahead >= want:
                continue
            shift = want - ahead
            moved = (*(np.asarray(approach[:3]) - shift * d).tolist(), *approach[3:])
            if shift <= MAX_SIDE_SHIFT_M + 1e-9 and self._room(moved, axis=1) >= want - 1e-9:
                return moved
            return approach
        return approach

    def _clear_closing(self, approach: tuple[float, ...], width_m: float) -> tuple[float, ...] | None:
        """``approach`` moved along its hand x, away from the nearer edge of the region, toward the room its
        fingers want (``finger_room_m``), as far as the object (``width_m`` across, m, centred under it) stays
        between the open fingers (their inner faces :data:`FINGER_FACE_M` inside the room, with
        :data:`CLOSE_SHIFT_GAP_M` to spare); None when the room is still short of ``finger_room_m`` less
        :data:`CLOSE_ROOM_SLACK_M`, or the other side then lacks it."""
        x = quat_to_rot(approach[3:])[:, 0]
        x = np.array([x[0], x[1], 0.0])
        want = self.params.finger_room_m
        allowed = max(want - FINGER_FACE_M - width_m / 2 - CLOSE_SHIFT_GAP_M, 0.0)
        for d in (x, -x):
            lack = want - self._room(approach, one_way=d)
            if lack <= 0:
                continue
            moved = (*(np.asarray(approach[:3]) - min(lack, allowed) * d).tolist(), *approach[3:])
            return moved if self._room(moved) >= want - CLOSE_ROOM_SLACK_M - 1e-9 else None
        return approach

    def _across_variants(self, approach: tuple[float, ...]) -> list[tuple[float, ...]]:
        """``approach`` moved :data:`ACROSS_SLIDE_M` either way along its hand y (along the elongated object:
        the fingers close across another part of it) and turned :data:`ACROSS_TURN_RAD` either way about the
        vertical, those that keep ``finger_room_m`` less :data:`CLOSE_ROOM_SLACK_M` along the hand x and
        ``finger_room_y_m`` along the hand y."""
        rot = quat_to_rot(approach[3:])
        y = np.array([rot[0, 1], rot[1, 1], 0.0])
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        point = np.asarray(approach[:3], dtype=float)
        out = [(*(point + s * ACROSS_SLIDE_M * y).tolist(), *approach[3:]) for s in (-1, 1)]
        out += [(*approach[:3], *rot_to_quat(down_rotation(yaw + s * ACROSS_TURN_RAD)).tolist())
                for s in (-1, 1)]
        want_x, want_y = self.params.finger_room_m - CLOSE_ROOM_SLACK_M, self.params.finger_room_y_m
        return [a for a in out if self._room(a) >= want_x - 1e-9 and self._room(a, axis=1) >= want_y - 1e-9]

    @staticmethod
    def _turns(approach: tuple[float, ...]) -> list[tuple[float, ...]]:
        """The top approaches at ``approach``'s point turned about the vertical in ``ROOM_YAW_STEPS`` steps
        over a half turn."""
        return [(*approach[:3], *rot_to_quat(down_rotation(math.pi * k / ROOM_YAW_STEPS)).tolist())
                for k in range(ROOM_YAW_STEPS)]

    def _roomy_turns(self, approach: tuple[float, ...]) -> list[tuple[float, ...]]:
        """:meth:`_turns` of ``approach``, each moved by :meth:`_clear_sides`, with ``finger_room_m`` along
        the hand x."""
        turns = [self._clear_sides(a) for a in self._turns(approach)]
        return [a for a in turns if self._room(a) >= self.params.finger_room_m]

    def _footprint(self, preshape: str = "default"):
        """The open fingers' footprints of the hand kind in ``preshape`` (:data:`FINGER_FOOTPRINT_M`,
        :data:`PINCH_FOOTPRINT_M`); None for a kind with none."""
        table = PINCH_FOOTPRINT_M if preshape == "pinch" else FINGER_FOOTPRINT_M
        return table.get(self.embodiment.hand_kind)

    def _finger_points(self, approach: tuple[float, ...], feet=None) -> np.ndarray:
        """(N, 2) m: points of the open fingers' footprints (``feet``, default :data:`FINGER_FOOTPRINT_M`'s)
        at ``approach``, in the base xy: each one's corners and the middles of its sides."""
        rot = quat_to_rot(approach[3:])[:2, :2]
        t = np.linspace(0.0, 1.0, RECT_SAMPLES)
        local = np.array([(x0 + (x1 - x0) * u, y0 + (y1 - y0) * v)
                          for x0, x1, y0, y1 in (feet or self._footprint())
                          for u in t for v in t if u in (0.0, 1.0) or v in (0.0, 1.0)])
        return np.asarray(approach[:2], dtype=float) + local @ rot.T

    def _wall_clearance(self, approach: tuple[float, ...], feet=None) -> float:
        """How far (m) the open fingers (``feet``: see :meth:`_finger_points`) stay inside the region's xy at
        ``approach``; negative when one is outside."""
        return self._region_clearance(self._finger_points(approach, feet))

    def _region_clearance(self, xy: np.ndarray) -> float:
        """How far (m) the points ``xy`` (N, 2) all stay inside the region's xy; negative when one is
        outside."""
        lo, hi = np.asarray(self.params.bounds_min[:2]), np.asarray(self.params.bounds_max[:2])
        return float(min((xy - lo).min(), (hi - xy).min()))

    def _others_clearance(self, approach: tuple[float, ...], feet=None,
                          objects: list[ObjectCluster] | None = None) -> float:
        """How far (m) the open fingers (``feet``) at ``approach`` come down from the other objects'
        footprints (:func:`footprint_rect`; or from those of ``objects``); negative: a finger over one; inf
        with none (or no footprint)."""
        objects = self.others if objects is None else objects
        if self.embodiment.hand_kind not in FINGER_FOOTPRINT_M or not objects:
            return math.inf
        xy = self._finger_points(approach, feet)
        return float(min(rect_distance(xy, footprint_rect(c)).min() for c in objects))

    def _pinch(self, cluster: ObjectCluster) -> tuple[float, ...] | None:
        """A pinch along an elongated object's length (hand y along it, over its footprint centre), F3 on
        the side whose fingers clear the region's edge and the other objects most; None when the hand kind
        has no pinch, the object is longer than :data:`PINCH_SPAN_M` less :data:`PINCH_MARGIN_M` at each end,
        or no side keeps the open fingers off the object itself and the others by :data:`OTHERS_GAP_M` and
        within :data:`FOOTPRINT_SLACK_M` of the region."""
        kind = self.embodiment.hand_kind
        if kind not in PINCH_FOOTPRINT_M:
            return None
        _, sides, half = footprint_rect(cluster)
        if 2.0 * float(np.max(half)) > PINCH_SPAN_M[kind] - 2.0 * PINCH_MARGIN_M:
            return None
        along = sides[:, int(np.argmax(half))]
        feet = PINCH_FOOTPRINT_M[kind]
        best, best_score = None, -math.inf
        for turn in (0.0, math.pi):  # F3 on either side of the object
            yaw = math.atan2(along[1], along[0]) - math.pi / 2 + turn  # hand y = z x x along the object
            a = (*cluster.approaches[0][:3], *rot_to_quat(down_rotation(yaw)).tolist())
            score = min(self._clearance_score(a, feet),
                        self._others_clearance(a, feet, [cluster]) - OTHERS_GAP_M)
            if score >= -1e-12 and score > best_score:
                best, best_score = a, score
        return best

    def _clear_of_others(self, approaches: list[tuple[float, ...]]) -> list[tuple[float, ...]]:
        """Those of ``approaches``, and of the same turned half a turn (the fingers close along the same
        line, F3 and the F1/F2 pair swapped), whose open fingers keep :data:`OTHERS_GAP_M` from the other
        objects' footprints; ``approaches`` as they are when none does."""
        if not self.others or self.embodiment.hand_kind not in FINGER_FOOTPRINT_M:
            return approaches
        turned = [(*a[:3], *rot_to_quat(quat_to_rot(a[3:]) @ np.diag([-1.0, -1.0, 1.0])).tolist())
                  for a in approaches]
        clear = [a for a in approaches + turned if self._others_clearance(a) >= OTHERS_GAP_M - 1e-12]
        return clear or approaches

    def _clearance_score(self, approach: tuple[float, ...], feet=None) -> float:
        """How far (m) the open fingers (``feet``: see :meth:`_finger_points`) at ``approach`` clear both the
        region's edge less :data:`FOOTPRINT_SLACK_M` and the other objects by :data:`OTHERS_GAP_M`
        (negative: one not)."""
        return min(self._wall_clearance(approach, feet) + FOOTPRINT_SLACK_M,
                   self._others_clearance(approach, feet) - OTHERS_GAP_M)

    def _clearest(self, approach: tuple[float, ...], rng: np.random.Generator,
                  cluster: ObjectCluster | None = None) -> tuple[float, ...]:
        """Where no approach has the fingers' room: of :data:`FOOTPRINT_YAW_STEPS` yaws over a whole turn at
        ``approach``'s point, each as it is and moved along its hand y (:meth:`_clear_sides`), one whose
        open fingers clear most the region's edge (short of it by no more than :data:`FOOTPRINT_SLACK_M`)
        and the other objects (by :data:`OTHERS_GAP_M`): a random pick draws among those within
        :data:`FOOTPRINT_DRAW_M` of the clearest, and, for an elongated ``cluster``, the same slid
        :data:`ACROSS_SLIDE_M` either way along its length that clear as much; the other picks take the
        clearest.  A hand kind with no footprint takes :meth:`_roomiest_turn`."""
        if self.embodiment.hand_kind not in FINGER_FOOTPRINT_M:
            return self._clear_sides(self._roomiest_turn(approach))
        tried = [(*approach[:3], *rot_to_quat(down_rotation(2 * math.pi * k / FOOTPRINT_YAW_STEPS)).tolist())
                 for k in range(FOOTPRINT_YAW_STEPS)]
        tried += [self._clear_sides(a) for a in tried]
        scores = np.array([self._clearance_score(a) for a in tried])
        best = int(np.argmax(scores))
        if self.params.pick != "random":
            return tried[best]
        floor = max(scores[best] - FOOTPRINT_DRAW_M, min(scores[best], 0.0)) - 1e-12
        near = [tried[i] for i, s in enumerate(scores) if s >= floor]
        if cluster is not None and footprint_elongation(cluster) >= ELONGATED_RATIO:
            # the clearest turn of a toy hammer whose head lay 1 cm from a wall was one approach, the fingers
            # across the head, a fingertip landing on it 6 times running (Dec. 2026): slid along the object
            # (toward its other end, the handle) a retry closes across another part of it
            _, sides, half = footprint_rect(cluster)
            along = np.array([*sides[:, int(np.argmax(half))], 0.0])
            slid = [(*(np.asarray(a[:3]) + s * ACROSS_SLIDE_M * along).tolist(), *a[3:])
                    for a in near for s in (-1, 1)]
            near += [a for a in slid if self._clearance_score(a) >= floor]
        return near[int(rng.integers(len(near)))]

    def _roomiest_turn(self, approach: tuple[float, ...]) -> tuple[float, ...]:
        """Of :meth:`_turns` of ``approach``, the one whose hand x has the most room (the approach itself
        when none has more)."""
        best, best_room = approach, self._room(approach)
        for turned in self._turns(approach):
            room = self._room(turned)
            if room > best_room + 1e-9:
                best, best_room = turned, room
        return best

    def _best_approach(self, cluster: ObjectCluster, tick: Tick,
                       rng: np.random.Generator) -> tuple[float, ...]:
        """The approach vector to take of the cluster's.

        Each approach first moves along its hand y, if need be, to leave ``finger_room_y_m`` to the region's
        edge (:meth:`_clear_sides`).  The fingers open widest along the hand x: of the approaches that leave
        ``finger_room_m`` inside the region along it (all of them on an open table; near a box's wall, those
        along the wall), or else the roomiest turned to the hand x with the most room (near a corner): an
        elongated footprint (:data:`ELONGATED_RATIO`) of one object takes perception's first, across its
        narrow side, when it fits or fits once moved off a wall along its hand x (:meth:`_clear_closing`);
        otherwise a random pick draws one (over merged objects, from the turns with room too:
        :meth:`_roomy_turns`), the others take the one whose hand x is nearest the current (least wrist
        turn; x and -x close the same fingers, so the sign does not count).
        """
        self.preshape = "default"
        approaches = [self._clear_sides(a) for a in cluster.approaches]
        rooms = [self._room(a) for a in approaches]
        fits = self._clear_of_others(
            [a for a, r in zip(approaches, rooms, strict=True) if r >= self.params.finger_room_m])
        # over the top of one of several merged objects (off the footprint centre), the footprint is not that
        # object's and its elongation says nothing of it: the draw decides, and varies a retry (a rubber duck
        # merged with the toy hammer was approached the same way 4 times running, Dec. 2026)
        alone = _alone(cluster)
        elongated = alone and footprint_elongation(cluster) >= ELONGATED_RATIO
        # no room (a corner): the turn whose open fingers clear the walls most, drawn among the nearly
        # clearest (one fixed turn, F2 on a wall's top, was repeated 7 times in a run, Dec. 2026)
        candidates = fits or [self._clearest(cluster.approaches[0], rng, cluster)]
        if elongated:
            # perception's first approach closes the fingers across the narrow side; along the long side the
            # fingertips land on a flat object's top and close over it (a sponge 4 cm from a wall, 8 times in
            # a run, Dec. 2026): by a wall, the hand moves off it along its x while the object fits between
            across = fits[0] if fits and fits[0] == approaches[0] else \
                self._clear_closing(approaches[0], footprint_sides(cluster)[1])
            if across is not None:
                if self.params.pick != "random":
                    return across
                # a retry (a later snapshot) draws one of its variants, still across: the same grasp of a
                # still world fails the same way (a toy hammer by a wall, 10 times in a run, Dec. 2026)
                variants = self._clear_of_others([across, *self._across_variants(across)])
                return variants[int(rng.integers(len(variants)))]
            # no room across it (a wall at its long side): pinched along its length, where it fits
            pinch = self._pinch(cluster)
            if pinch is not None:
                self.preshape = "pinch"
                return pinch
        if self.params.pick == "random":
            if not alone:
                # nor do its axes say how to turn the hand: every turn with the room is drawn from, so a retry
                # turns the fingers elsewhere around the top (a duck leaning on the toy hammer: the same
                # approach, a fingertip on the head, 9 times in a run, Dec. 2026)
                candidates = self._clear_of_others(candidates + self._roomy_turns(cluster.approaches[0]))
            return candidates[int(rng.integers(len(candidates)))]
        x_now = quat_to_rot(tick.arm.ee_pose[3:])[:, 0]
        return max(candidates, key=lambda a: abs(float(quat_to_rot(a[3:])[:, 0] @ x_now)))


# ------------------------------------------------------------------ detect_cap


@dataclasses.dataclass(frozen=True)
class DetectCapParams:
    near: tuple[float, ...] = param((0.5, 0.0, 1.1), unit="m", length=3, lo=-5.0, hi=5.0,
                                    doc="where the bottle's top is expected (base frame): the search centre")
    radius_m: float = param(0.12, unit="m", lo=0.01, hi=1.0, doc="search radius around `near`")
    yaw_rad: float = param(math.radians(120.0), unit="rad", lo=-math.pi, hi=math.pi,
                           doc="yaw of the hand x axis at the cap grasp (the twists turn it further)")
    grasp_height_m: float | None = param(None, unit="m", lo=0.0, hi=0.5,
                                         doc="hand frame above the cap's centre; None: the hand kind's, "
                                             "for the cap's measured diameter")
    above_m: float = param(0.06, unit="m", lo=0.0, hi=0.5, doc="the waypoint above the approach")
    query_timeout_s: float = param(10.0, unit="s", lo=0.1, hi=120.0, doc="wall seconds for the answer")
    error: str = param("none", choices=tuple(approach_error.ERRORS),
                       doc="the chapter's noise added to the approach (sec_3_4_2: +-1.5 cm on each axis, "
                           "Table 3.5; see services.executor.primitives.approach_error)")
    seed: int = param(0, lo=0, hi=2**31 - 1, doc="seed of the error's draw (with the answer's stamp)")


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
        # the middle of the pinching fingers, as unscrew centres them on the cap
        self.centre_hand = np.array([*FINGERS_CENTRE.get((kind, "pinch"), (0.0, 0.0)), 0.0])

    def grasp_height(self, diameter_m: float) -> float:
        """The hand frame's height (m) above the cap's centre for a cap ``diameter_m`` (m) across (0: not
        measured, the hand kind's reference cap): the given ``grasp_height_m``, else the hand kind's."""
        if self.params.grasp_height_m is not None or not (math.isfinite(diameter_m) and diameter_m > 0):
            return self.height
        slope = CAP_GRASP_HEIGHT_PER_RADIUS.get(self.embodiment.hand_kind, 0.0)
        # never lower than the reference cap's: 1.2 mm lower, bottle 3's 25 mm cap slid out of the pads in
        # its first pull (1.5 N) and a finger then missed it (placed in 30 twists at the reference height)
        radius = min(max(diameter_m / 2, CAP_REFERENCE_RADIUS_M), CAP_MAX_RADIUS_M)
        return self.height + slope * (radius - CAP_REFERENCE_RADIUS_M)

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
        hand = c + [0.0, 0.0, self.grasp_height(answer.diameter_m)] - rot @ self.centre_hand
        # the error draws from (seed, the snapshot's stamp), as approach_vector's: a lockstep run repeats
        rng = np.random.default_rng([self.params.seed, since_reset_ns(answer.stamp_ns, tick)])
        dp, dr = approach_error.draw(rng, self.params.error)
        hand, rot = approach_error.apply(hand, rot, dp, dr)
        return Outcome("found", f"cap at {np.round(c, 3).tolist()}, {answer.diameter_m * 1e3:.0f} mm across",
                       measurements={"error_m": float(np.linalg.norm(dp)),
                                     "cap_diameter_m": float(answer.diameter_m)},
                       outputs={"cap_centre": tuple(float(v) for v in c), "approach": _pose(hand, rot),
                                "approach_waypoints": [_pose(hand + [0.0, 0.0, self.params.above_m], rot)],
                                "error_m": tuple(dp.tolist()), "error_rad": tuple(dr.tolist())})
