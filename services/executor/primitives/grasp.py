"""Grasp (Sec. 3.3.1, Fig. 3.2) and the naive baseline grasp (Sec. 3.4.1).

The robust grasp runs three phases after an optional preshape:

* ``approach`` / ``alignment`` (Eq. 3.1): move along GRASP_DIRECTION until a contact; a
  contact off the palm's centre makes a torque about the hand's y axis, and the hand moves
  sideways (x) toward it while backing off (-z) until the torque is within TORQUE_THRESHOLD;
* ``sliding`` (Eq. 3.2): the fingers close (velocity mode) while the arm keeps a light
  contact along the hand's z, until every grasping finger is blocked;
* ``finger_lost``: a finger that closed without meeting the object reopens the hand, the
  hand shifts toward the contacts' centroid, and the sliding grasp runs again;
* ``force``: the grip force is raised; success if the object is still in the hand, judged
  from finger closures and sustained fingertip contacts (never from the sim).

Both primitives read only their :class:`Tick` and work on either hand: the grasping
fingers come from the hand's current preshape (:mod:`services.hand.hands`).

Where the simulated cell needs more than the chapter says (each documented where it is used):
a contact is 3 consecutive ticks past FORCE_THRESHOLD (the arm's own jerks read ~2 N for a
tick); the hand stops at once on a contact and Eq. 3.1 is judged on the firmest wrench of a
60 ms touch, a contact being off-centre when |T_y| > TORQUE_THRESHOLD *and* its lever
|T_y|/|F| is outside ``align_band_m`` (three fingertips on a table are centred); one
alignment correction moves ``align_step_m`` sideways; commanded velocities are rate-limited
(a velocity step reads as a force) and straight moves are closed on the measured hand
position (the arm's velocity servo drifts sideways); the wrist sensor is tared at the start of the
approach, so a grasp that starts pressing on something first backs off out of it (``clear``); a hand
tilted off the vertical whose alignment walks after a contact that moves with it (its lowest fingertip on
the table) goes back to where that contact began and grasps there (``regain``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from common.geometry import pose_parts, quat_to_rot
from common.messages import HandCommand, HandState
from services.executor.primitive import STOP, BaseEvent, Commands, Outcome, ParamError, Primitive, Tick, param
from services.hand import hands

#: ``none`` keeps the hand's current preshape (whatever the last primitive left); ``default`` is the hand
#: kind's own (``default_preshape``), so that a plan's grasp does not depend on what ran before it
PREGRASP_TYPES = ("none", "default", *hands.PRESHAPES)

#: joint-measured closure (0..1) an empty close reaches, per hand kind: a finger at or past
#: ``EMPTY_CLOSE[kind] - finger_lost_margin`` met nothing (the Barrett's tips then rest on the
#: palm rim, which its pads read as contact)
EMPTY_CLOSE = {"barrett": 0.62, "sdh2": 0.99}
#: the same for a preshape whose fingers meet each other before their closed position: the SDH2's pinch
#: (F1 and F3 opposed) closes on nothing until their fingertips press each other at 0.24 (measured), which
#: every pad reads as contact
EMPTY_CLOSE_OF_PRESHAPE = {("sdh2", "pinch"): 0.23}
#: the default FINGER_LOST_MARGIN: a finger this near an empty close met nothing
#: fingers in contact needed to call an object held (the grasps' and the carry's default)
MIN_CONTACTS = 2
FINGER_LOST_MARGIN = 0.06


def empty_close(hand: HandState) -> float:
    """The closure an empty close of ``hand``'s kind and preshape reaches (:data:`EMPTY_CLOSE`)."""
    return EMPTY_CLOSE_OF_PRESHAPE.get((hand.kind, hand.preshape), EMPTY_CLOSE.get(hand.kind, 1.0))


class GraspEvent:
    """The grasp's own events (besides success, failure, timeout, preempted)."""
    NO_CONTACT = "no_contact"  # nothing touched within MAX_DISTANCE, nothing in the hand
    OBJECT_LOST = "object_lost"  # contacts held, then lost (the object slipped out)
    FINGER_LOST = "finger_lost"  # a finger still missed after the last allowed correction


@dataclasses.dataclass(frozen=True)
class GraspParams:
    """Parameters of the robust grasp, named after the chapter's (Sec. 3.3.1)."""
    pregrasp_type: str = param("none", choices=PREGRASP_TYPES,
                               doc="PREGRASP_TYPE: hand preshape before the grasp; none = keep the "
                                   "current one, default = the hand kind's own")
    pregrasp_size: float | None = param(None, lo=0.0, hi=1.0,
                                        doc="PREGRASP_SIZE: hand opening 0 (closed) .. 1 (open) before the "
                                            "grasp; None = keep the current opening")
    force_threshold_n: float = param(2.0, unit="N", lo=0.1, hi=50.0,
                                     doc="FORCE_THRESHOLD: |F| on the wrist (or a pad) that counts as a "
                                         "contact, and the "
                                         "dead band of the sliding grasp (Eq. 3.2)")
    torque_threshold_nm: float = param(
        0.03, unit="N m", lo=0.001, hi=10.0,
        doc="TORQUE_THRESHOLD on T_y (Eq. 3.1). The chapter's 5 N m suits its real sensor; a 2 N touch at a "
            "Barrett fingertip (5 cm off the palm centre) makes only 0.1 N m on the simulated sensor, and an "
            "idle, tared sensor reads below 0.01 N m. 0.03 N m separates the two with margin: a pad's 2 N "
            "touch on a rim reads 1.6 N and 0.05 N m on the wrist (measured), which 0.05 missed now and then")
    grasp_direction: tuple[float, ...] = param((0.0, 0.0, 1.0), length=3, lo=-1.0, hi=1.0,
                                               doc="GRASP_DIRECTION: approach direction in the hand frame")
    max_distance_m: float = param(0.2, unit="m", lo=0.0, hi=1.0,
                                  doc="MAX_DISTANCE: travel along the grasp direction looking for a contact; "
                                      "then the sliding grasp starts anyway")
    correction_velocity_m_s: float = param(0.005, unit="m/s", lo=0.0005, hi=0.05,
                                           doc="CORRECTION_VELOCITY: V_x and V_z of Eq. 3.1 and 3.2")
    approach_velocity_m_s: float = param(0.02, unit="m/s", lo=0.0005, hi=0.1,
                                         doc="speed along the grasp direction while nothing touches "
                                             "(ours: the "
                                             "chapter moves at V_z; the stop on contact makes 2 cm/s safe)")
    close_speed: float = param(0.3, unit="1/s", lo=0.01, hi=2.0,
                               doc="finger closing rate during the sliding grasp (closure per second)")
    grip_force_n: float = param(8.0, unit="N", lo=0.5, hi=40.0,
                                doc="fingertip force of the force adaptation")
    force_time_s: float = param(0.6, unit="s", lo=0.05, hi=10.0,
                                doc="time the force adaptation runs before the grasp is judged")
    hold_check_s: float = param(0.2, unit="s", lo=0.0, hi=5.0,
                                doc="the contacts must be sustained this long at the end for success")
    min_contacts: int = param(MIN_CONTACTS, lo=1, hi=3, doc="fingers in contact that hold the object")
    finger_lost_margin: float = param(FINGER_LOST_MARGIN, lo=0.0, hi=0.5,
                                      doc="a finger closed within this of the empty-close closure met "
                                          "nothing")
    finger_lost_gain: float = param(0.5, lo=0.0, hi=2.0,
                                    doc="shift = gain x the contacts' centroid (hand x, y): the object lies "
                                        "between the touching fingers and the lost one")
    max_finger_lost: int = param(2, lo=0, hi=10, doc="finger-lost corrections allowed")
    shift_force_limit_n: float = param(15.0, unit="N", lo=1.0, hi=200.0,
                                       doc="the finger-lost shift stops where the wrist reads this (the open "
                                           "hand met a wall or another object) and the sliding grasp starts "
                                           "there")
    max_alignments: int = param(10, lo=0, hi=1000, doc="alignment corrections allowed before giving up on it")
    align_band_m: float = param(0.025, unit="m", lo=0.0, hi=0.2,
                                doc="a contact whose lever |T_y| / |F| is within this of the palm centre is "
                                    "centred (ours: the Barrett's fingertips stand 5 cm off it, so a table "
                                    "under all three reads 1.7 cm; a fingertip on the 7 cm cylinder's rim "
                                    "2 cm off its axis reads 3.0 cm, which a 3 cm band missed now and then)")
    align_step_m: float = param(0.01, unit="m", lo=0.001, hi=0.1,
                                doc="sideways travel of one alignment correction (ours: the simulated "
                                    "contact releases within a millimetre of backing off, before Eq. 3.1 "
                                    "has centred it)")
    align_min_step_m: float = param(0.0025, unit="m", lo=0.0, hi=0.1,
                                    doc="a correction reversing the last one halves the step; once it is "
                                        "below this the contact is taken as centred (a mug's rim under "
                                        "the fingertips on either side swung the hand 1 cm back and "
                                        "forth until the 10 corrections ran out)")
    block_time_s: float = param(0.1, unit="s", lo=0.0, hi=5.0,
                                doc="every grasping finger blocked this long ends the sliding grasp")
    slide_timeout_s: float = param(8.0, unit="s", lo=0.5, hi=60.0, doc="longest sliding grasp")
    alignment: bool = param(True, doc="enable the alignment correction (Eq. 3.1)")
    sliding: bool = param(True, doc="enable the sliding correction (Eq. 3.2); off = the arm holds still")
    finger_lost: bool = param(True, doc="enable the finger-lost correction")
    force_adaptation: bool = param(True, doc="enable the force adaptation")

    def validate(self) -> None:
        if float(np.linalg.norm(self.grasp_direction)) < 1e-6:
            raise ParamError(f"grasp: grasp_direction = {list(self.grasp_direction)}: the zero vector")


@dataclasses.dataclass(frozen=True)
class NaiveGraspParams:
    """The naive grasp of Sec. 3.4.1: no corrections, only a distance, a threshold and forces."""
    distance_m: float = param(0.10, unit="m", lo=0.0, hi=1.0, doc="forward travel when nothing is touched")
    velocity_m_s: float = param(0.02, unit="m/s", lo=0.0005, hi=0.1, doc="forward speed")
    force_threshold_n: float = param(2.0, unit="N", lo=0.1, hi=50.0, doc="wrist |F| that counts as contact")
    grasp_direction: tuple[float, ...] = param((0.0, 0.0, 1.0), length=3, lo=-1.0, hi=1.0,
                                               doc="forward direction in the hand frame")
    close_force_n: float = param(1.0, unit="N", lo=0.0, hi=40.0,
                                 doc="fingertip force each finger stops at (HandCommand close)")
    distal_force_n: float = param(3.0, unit="N", lo=0.5, hi=40.0,
                                  doc="the slightly raised force of the final squeeze")
    close_timeout_s: float = param(5.0, unit="s", lo=0.1, hi=60.0, doc="longest close")
    force_time_s: float = param(0.6, unit="s", lo=0.05, hi=10.0, doc="squeeze time before the judgement")
    hold_check_s: float = param(0.2, unit="s", lo=0.0, hi=5.0, doc="contacts sustained this long = held")
    min_contacts: int = param(MIN_CONTACTS, lo=1, hi=3, doc="fingers in contact that hold the object")
    finger_lost_margin: float = param(FINGER_LOST_MARGIN, lo=0.0, hi=0.5,
                                      doc="a finger within this of the empty-close closure holds nothing")

    def validate(self) -> None:
        if float(np.linalg.norm(self.grasp_direction)) < 1e-6:
            raise ParamError(f"naive_grasp: grasp_direction = {list(self.grasp_direction)}: the zero vector")


# ------------------------------------------------------------------ hand reading


def finger_closures(hand: HandState) -> dict[str, float]:
    """Closure 0 (open) .. 1 (closed) per finger, from the joint positions of a HandState.

    The same linear map the hand driver uses (:mod:`services.hand.hands`), read from the static
    hand kind and the state's joint names, never from a model.
    """
    kind = hands.KINDS[hand.kind]
    pos = dict(zip(hand.joint_names, hand.q, strict=True))
    out = {}
    for f in kind.fingers:
        parts = [(pos[f"{hand.side}_hand_{cj.joint}"] - cj.open_rad) / (cj.closed_rad - cj.open_rad)
                 for cj in kind.closing[f]]
        out[f] = float(np.mean(parts))
    return out


#: the preshape's spread (rotation) joint has arrived within this (rad)
SPREAD_TOL_RAD = 0.05


def spread_arrived(hand: HandState) -> bool:
    """Whether ``hand``'s spread (rotation) joint stands at its preshape's (True for a hand without one)."""
    kind = hands.KINDS[hand.kind]
    name = f"{hand.side}_hand_{kind.spread_joint}"
    if kind.spread_joint is None or name not in hand.joint_names or hand.preshape not in kind.preshapes:
        return True
    q = hand.q[hand.joint_names.index(name)]
    return abs(q - kind.preshapes[hand.preshape].spread_rad) < SPREAD_TOL_RAD


def grasping_fingers(hand: HandState) -> tuple[str, ...]:
    """The fingers the hand's current preshape closes."""
    kind = hands.KINDS[hand.kind]
    shape = kind.preshapes.get(hand.preshape, kind.preshapes[kind.default_preshape])
    return shape.active


def lost_fingers(hand: HandState, margin: float) -> list[str]:
    """Grasping fingers that closed (nearly) as far as an empty close: they met nothing."""
    closure = finger_closures(hand)
    limit = empty_close(hand) - margin
    by_name = {f.name: f for f in hand.fingers}
    return [f for f in grasping_fingers(hand) if closure[f] >= limit or not by_name[f].in_contact]


def holding(hand: HandState, margin: float, min_contacts: int) -> bool:
    """The object is in the hand: enough grasping fingers in contact and stopped short of an empty close."""
    closure = finger_closures(hand)
    limit = empty_close(hand) - margin
    on = [f.name for f in hand.fingers
          if f.name in grasping_fingers(hand) and f.in_contact and closure[f.name] < limit]
    return len(on) >= min_contacts


def _hand_cmd(mode: str, **kw) -> HandCommand:
    return HandCommand(stamp_ns=0, tick=0, mode=mode, source="grasp", **kw)


def _twist(v: np.ndarray) -> Commands:
    return Commands(twist=(*(float(x) for x in v), 0.0, 0.0, 0.0), twist_frame="hand")


#: hand acceleration limit, m/s^2: a velocity step shakes the hand's mass on the wrist sensor
#: (0.02 m/s in one 2 ms tick reads ~3 N), which would look like a contact
MAX_ACCEL_M_S2 = 0.1


class _Ramp:
    """Rate-limits a hand-frame linear velocity (3,) m/s to :data:`MAX_ACCEL_M_S2`."""

    def __init__(self, period_s: float):
        self.v = np.zeros(3)
        self.dv = MAX_ACCEL_M_S2 * period_s

    def __call__(self, target: np.ndarray) -> Commands:
        target = np.asarray(target, dtype=float)
        if float(target @ self.v) < float(self.v @ self.v):
            # slowing down or turning: drop at once to the part of the motion that goes on
            n2 = float(self.v @ self.v)
            self.v = self.v * max(0.0, float(target @ self.v) / n2) if n2 > 0 else self.v
        delta = target - self.v
        n = float(np.linalg.norm(delta))
        self.v = self.v + (delta if n <= self.dv else delta * (self.dv / n))
        return _twist(self.v)

    def stop(self) -> Commands:
        self.v = np.zeros(3)
        return STOP


#: the hand must start within this of the approach vector's position when one is given, m
APPROACH_TOL_M = 0.01


def _off_approach(common, tick: Tick) -> str | None:
    """Why the hand is not at ``common.approach`` (the caller must move it there first), else None."""
    if common is None or common.approach is None:
        return None
    target = np.asarray(common.approach[:3], dtype=float)
    gap = float(np.linalg.norm(target - np.asarray(tick.arm.ee_pose[:3])))
    if not math.isfinite(gap):
        return f"approach {tuple(common.approach)} is not finite"
    if gap > APPROACH_TOL_M:
        return (f"the hand is {gap:.3f} m from the approach pose (tolerance {APPROACH_TOL_M} m): "
                "move it there first (e.g. with transport)")
    return None


def _check_tick(tick: Tick) -> str | None:
    """A reason the tick cannot be used (no hand, non-finite wrench), else None."""
    if tick.hand is None:
        return "no hand state"
    if not all(math.isfinite(x) for x in tick.arm.wrench):
        return f"non-finite wrist wrench {tuple(tick.arm.wrench)}"
    return None


#: gain of the line keeping, 1/s: the arm's velocity servo drifts sideways by up to a quarter of
#: the commanded speed (gravity load on a loop without integral action); a primitive that must
#: move *along* a direction closes the loop on the hand position
LINE_GAIN = 8.0


def _across(v: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The part of ``v`` (3,) across the unit direction ``d`` (3,)."""
    return v - d * float(v @ d)


def _keep_line(tick: Tick, origin: np.ndarray, direction: np.ndarray, v_hand: np.ndarray) -> np.ndarray:
    """``v_hand`` (3,) plus the hand-frame velocity that pulls the hand back onto the line
    through ``origin`` (base frame, m) along ``direction`` (hand frame, unit)."""
    pos, rot = pose_parts(tick.arm.ee_pose)
    d = rot @ direction
    e = origin - pos
    e_perp = e - d * float(d @ e)
    return np.asarray(v_hand, dtype=float) + rot.T @ (LINE_GAIN * e_perp)


#: consecutive ticks past FORCE_THRESHOLD that make a contact: the arm's own jerks (a joint
#: reaching its limit margin re-solves the twist) read up to ~2 N for one or two ticks
CONTACT_TICKS = 3
#: time a fresh contact is held still before its wrench is read, s
TOUCH_SETTLE_S = 0.06
#: longest single alignment move, s (then the approach resumes from where it got)
ALIGN_MAX_S = 4.0
#: the finger-lost shift has arrived within this, m
SHIFT_TOL_M = 1e-3
#: a grasp that starts pressing on something backs off along -GRASP_DIRECTION until the wrist and the pads
#: read under half FORCE_THRESHOLD, then this much farther, before the sensor is tared, m
CLEAR_MARGIN_M = 0.005
#: the back-off out of a starting contact ends after this much travel whatever it reads (a stiff contact lets
#: go within millimetres; a sensor bias never does), m
CLEAR_MAX_M = 0.03
#: A hand tilted more than this from the vertical (its grasp direction against base -z, rad) comes down on the
#: support with one fingertip first: that contact moves with the hand, and Eq. 3.1 walks after it
SUPPORT_TILT_RAD = math.radians(5.0)
#: ... which shows as SUPPORT_TOUCHES touches in a row, each after an alignment step, whose lever changed by
#: under SUPPORT_LEVER_FRACTION of the step (a contact fixed in the world shifts by the whole step) at the
#: same height (base z, within SUPPORT_HEIGHT_TOL_M, m) and on the same side
SUPPORT_TOUCHES = 3
SUPPORT_LEVER_FRACTION = 0.3
SUPPORT_HEIGHT_TOL_M = 0.002
#: the way back to where the support was first met goes this far over the table, m
REGAIN_CLEAR_M = 0.01


class _Judge:
    """Shared end of both grasps: squeeze, then judge the hold over a window."""

    def __init__(self, margin: float, min_contacts: int, hold_s: float):
        self.margin, self.min_contacts, self.hold_s = margin, min_contacts, hold_s
        self.since_ns: int | None = None
        self.ever_held = False

    def update(self, hand: HandState) -> bool | None:
        """True once held for the window, False when not held, None while judging."""
        if not holding(hand, self.margin, self.min_contacts):
            return False
        self.ever_held = True
        if self.since_ns is None:
            self.since_ns = hand.stamp_ns
        return True if (hand.stamp_ns - self.since_ns) * 1e-9 >= self.hold_s else None


def _hand_measurements(hand: HandState) -> dict[str, float]:
    out = {f"closure_{f}": c for f, c in finger_closures(hand).items()}
    out.update({f"force_{f.name}_n": f.force_n for f in hand.fingers})
    out["fingers_in_contact"] = float(sum(f.in_contact for f in hand.fingers))
    return out


# ------------------------------------------------------------------ robust grasp


class Grasp(Primitive):
    """Robust grasp (Fig. 3.2) for the Barrett (right) and SDH2 (left) hands.

    Requires the caller to have put the hand at the approach pose: it starts from where the hand
    is and moves only along GRASP_DIRECTION and the corrections; given an approach vector
    (CommonParams.approach) it fails at once, naming the gap, if the hand is not within
    :data:`APPROACH_TOL_M` of it.  Outputs: ``contact_pose``
    (hand pose at the first contact, or None), ``grasp_pose``, ``corrections`` (count per
    correction that fired), ``fingers`` in contact.
    """

    name = "grasp"
    implementation = "robust_grasp"
    Params = GraspParams
    events = (*(e.value for e in BaseEvent), GraspEvent.NO_CONTACT, GraspEvent.OBJECT_LOST,
              GraspEvent.FINGER_LOST)
    requires = ("arm_velocity", "wrist_ft", "tactile", "hand_position")

    def __init__(self, params, common, embodiment):
        super().__init__(params, common, embodiment)
        p = self.params
        d = np.asarray(p.grasp_direction, dtype=float)
        self.direction = d / np.linalg.norm(d)
        self.corrections = {"alignment": 0, "sliding": 0, "finger_lost": 0, "force_adaptation": 0}
        self.start_ns = 0
        self.phase_ns = 0
        self.start_pos: np.ndarray | None = None
        self.start_checked = False
        self.cleared = False  # the back-off out of a starting contact has run (it runs once at most)
        self.clear_free_at: float | None = None  # m backed off when the contact was gone
        self.travel = 0.0
        self.contact_pose = None
        self.any_contact = False
        self.align_sign = 0.0  # +1: the contact is on the hand's +x side (T_y > 0)
        self.align_step = p.align_step_m  # m, halved at each reversal
        self.align_from = np.zeros(3)
        # the off-centre touches: (base-frame hand position (3,) m, lever m)
        self.touches: list[tuple[np.ndarray, float]] = []
        self.on_support = False  # the walk was after a support under one fingertip: no more alignment
        self.regain: list[np.ndarray] = []  # base-frame waypoints back to where the support was met, m
        self.touch_peak: tuple[float, float, float] | None = None  # (|F| N, Fz N, Ty N m)
        self.touch_force = 0.0
        self.contact_ticks = 0  # consecutive ticks above the contact threshold
        self.blocked_since: int | None = None
        self.shift_left = np.zeros(3)  # hand frame, m
        self.shift_target: np.ndarray | None = None  # base frame, m
        self.judge = _Judge(p.finger_lost_margin, p.min_contacts, p.hold_check_s)
        self.last_sign = 0
        self.origin = np.zeros(3)  # base-frame point of the line the hand moves along, m
        self.ramp = _Ramp(tick_period(embodiment))

    # -------------------------------------------------------------- lifecycle

    def initialise(self, tick: Tick) -> Commands:
        self.start_ns = tick.stamp_ns
        self.start_pos = np.array(tick.arm.ee_pose[:3])
        self.origin = self.start_pos.copy()
        p = self.params
        if p.pregrasp_type != "none":
            size = 1.0 if p.pregrasp_size is None else p.pregrasp_size
            shape = self._preshape_name(tick)
            return self._enter(tick, "preshape", Commands(hand=_hand_cmd("preshape", preshape=shape,
                                                                          aperture=size)))
        if p.pregrasp_size is not None:
            cmd = Commands(hand=_hand_cmd("aperture", aperture=p.pregrasp_size))
            return self._enter(tick, "preshape", cmd)
        return self._start_approach(tick, np.asarray(tick.arm.wrench, dtype=float))

    def _preshape_name(self, tick: Tick) -> str:
        """PREGRASP_TYPE as the hand driver's preshape name (``default``: the hand kind's own)."""
        if self.params.pregrasp_type == "default":
            return hands.KINDS[tick.hand.kind].default_preshape
        return self.params.pregrasp_type

    def terminate(self, tick, outcome) -> Commands:
        # keep whatever grip the fingers have: a success hands a held object to the next primitive
        return STOP

    def _enter(self, tick: Tick, phase: str, cmd: Commands) -> Commands:
        self.phase, self.phase_ns = phase, tick.stamp_ns
        if cmd.twist is not None and not any(cmd.twist):
            self.ramp.stop()
        return cmd

    def _in_phase_s(self, tick: Tick) -> float:
        return (tick.stamp_ns - self.phase_ns) * 1e-9

    def update(self, tick: Tick) -> Commands | Outcome:
        # the start's gap to the approach vector, checked on the first tick (before the hand moves)
        bad = _check_tick(tick) or (None if self.start_checked else _off_approach(self.common, tick))
        self.start_checked = True
        if bad is not None:
            return Outcome(BaseEvent.FAILURE.value, message=f"grasp: {bad}", outputs=self._outputs(tick))
        w = np.asarray(tick.arm.wrench, dtype=float)
        self.measurements.update({"fz_n": float(w[2]), "ty_nm": float(w[4]),
                                  "force_n": float(np.linalg.norm(w[:3]))})
        step = getattr(self, f"_{self.phase}")
        return step(tick, w)

    # -------------------------------------------------------------- phases

    def _preshape(self, tick: Tick, w: np.ndarray) -> Commands:
        target = self.params.pregrasp_size
        # a preshape that turns the spread opens the fingers first: the opening alone has not arrived
        arrived = (target is None or abs(tick.hand.aperture - target) < 0.03) and spread_arrived(tick.hand)
        if (arrived and self._in_phase_s(tick) > 0.3) or self._in_phase_s(tick) > 3.0:
            return self._start_approach(tick, w)
        return STOP

    def _start_approach(self, tick: Tick, w: np.ndarray) -> Commands:
        """The approach from here, the wrist sensor tared first -- unless the hand already presses on
        something (the move onto the approach stopped on a contact): a sensor tared under load reads the
        contact as zero, and its release as a pull, so Eq. 3.1 would never see where the contact is (the
        grasp trials: 21 robust grasps of 100 under the error started pressing at 15-17 N, and none held,
        Dec. 2026).  Then the hand backs off out of it first (``clear``)."""
        self.start_pos = np.array(tick.arm.ee_pose[:3])
        self.origin = self.start_pos.copy()
        if not self.cleared and self._contact(tick, w):
            self.cleared = True
            self.measurements["start_force_n"] = float(np.linalg.norm(w[:3]))
            self.clear_free_at = None
            return self._enter(tick, "clear", STOP)
        return self._enter(tick, "approach", Commands(twist=STOP.twist, tare=True))

    def _pressing(self, tick: Tick, w: np.ndarray, fraction: float) -> bool:
        """Whether the wrist |F| or a pad's force reaches ``fraction`` x FORCE_THRESHOLD."""
        th = fraction * self.params.force_threshold_n
        pads = tick.hand.fingers if tick.hand is not None else ()
        return float(np.linalg.norm(w[:3])) >= th or any(f.force_n >= th for f in pads)

    def _clear(self, tick: Tick, w: np.ndarray) -> Commands:
        """Back off along -GRASP_DIRECTION at CORRECTION_VELOCITY out of the contact the grasp started in:
        until the wrist and pads read under half FORCE_THRESHOLD, then :data:`CLEAR_MARGIN_M` farther (at
        most :data:`CLEAR_MAX_M` in all); then the approach starts there, tared."""
        back = float((self.start_pos - np.asarray(tick.arm.ee_pose[:3])) @ self._base_direction(tick))
        self.measurements["cleared_m"] = back
        if self._pressing(tick, w, 0.5):
            self.clear_free_at = None
        elif self.clear_free_at is None:
            self.clear_free_at = back
        free_enough = self.clear_free_at is not None and back >= self.clear_free_at + CLEAR_MARGIN_M
        if free_enough or back >= CLEAR_MAX_M:
            return self._start_approach(tick, w)
        v = -self.params.correction_velocity_m_s * self.direction
        return self.ramp(_keep_line(tick, self.origin, self.direction, v))

    def _contact(self, tick: Tick, w: np.ndarray) -> bool:
        """A contact: the wrist force, or a fingertip pad's, past FORCE_THRESHOLD.

        The pads' own ``in_contact`` (0.3 N) comes before the wrist torque is readable: deciding
        on it would end the alignment before Eq. 3.1 could see where the contact is.
        """
        return self._pressing(tick, w, 1.0)

    def _approach(self, tick: Tick, w: np.ndarray) -> Commands | Outcome:
        p = self.params
        self.travel = float(np.dot(np.asarray(tick.arm.ee_pose[:3]) - self.start_pos,
                                   self._base_direction(tick)))
        self.measurements["travel_m"] = self.travel
        self.contact_ticks = self.contact_ticks + 1 if self._contact(tick, w) else 0
        if self.contact_ticks >= CONTACT_TICKS:
            self.contact_ticks = 0
            if not self.any_contact:
                self.any_contact = True
                self.contact_pose = tuple(tick.arm.ee_pose)
            # stop at once (a stiff object builds tens of N within millimetres), then read the wrench
            return self._enter(tick, "touch", STOP)
        if self.travel >= p.max_distance_m:
            return self._start_sliding(tick)
        v = p.approach_velocity_m_s * self.direction
        return self.ramp(_keep_line(tick, self.origin, self.direction, v))

    def _touch(self, tick: Tick, w: np.ndarray) -> Commands | Outcome:
        """Eq. 3.1's test on the firmest wrench of a fresh contact: off-centre (|T_y| > T_t) or not."""
        p = self.params
        force = float(np.linalg.norm(w[:3]))
        if self.touch_peak is None or force > self.touch_peak[0]:
            self.touch_peak = (force, float(w[2]), float(w[4]))
        if self._in_phase_s(tick) < TOUCH_SETTLE_S:
            return STOP
        self.touch_force, fz, ty = self.touch_peak
        self.touch_peak = None
        self.measurements["contact_fz_n"], self.measurements["contact_ty_nm"] = fz, ty
        force = max(self.touch_force, 1e-6)
        self.measurements["contact_lever_m"] = ty / force
        # the torque per unit force is where the contact is along x: a touch spread over the fingertips
        # (a table under all three) is centred however hard it presses
        off_centre = abs(ty) > p.torque_threshold_nm and abs(ty) / force > p.align_band_m
        aligning = p.alignment and not self.on_support and self.corrections["alignment"] < p.max_alignments
        if aligning and off_centre:
            if self._walking_on_support(tick, ty / force):
                return self._enter(tick, "regain", STOP)
            sign = 1.0 if ty > 0 else -1.0
            if self.align_sign and sign != self.align_sign:  # overshot: the balance lies in between
                self.align_step *= 0.5
                if self.align_step < p.align_min_step_m:
                    self.measurements["align_converged"] = 1.0
                    return self._start_sliding(tick)
            self.corrections["alignment"] += 1
            self.align_sign = sign
            self.align_from = pose_parts(tick.arm.ee_pose)[0]
            return self._enter(tick, "align", STOP)
        return self._start_sliding(tick)

    def _align(self, tick: Tick, w: np.ndarray) -> Commands:
        """Eq. 3.1: sideways toward the contact (the sign of T_y), backing off while it still touches.

        One correction moves ``align_step_m`` sideways (halved at each reversal); the approach then resumes
        from there.
        """
        p = self.params
        pos, rot = pose_parts(tick.arm.ee_pose)
        moved = abs(float((pos - self.align_from) @ rot[:, 0]))
        if moved >= self.align_step or self._in_phase_s(tick) > ALIGN_MAX_S:
            self.origin = pos  # the new line starts here, shifted sideways
            return self._enter(tick, "approach", STOP)
        back = -self.direction if self._pressing(tick, w, 0.5) else np.zeros(3)
        v = p.correction_velocity_m_s * (self.align_sign * np.array([1.0, 0.0, 0.0]) + back)
        return self.ramp(v)

    def _walking_on_support(self, tick: Tick, lever: float) -> bool:
        """Whether the alignment walks after a contact that moves with the hand: a tilted hand's lowest
        fingertip on the support (the table), not the object's edge.  Then the way back to where the
        fingertip first met it is planned (``regain``: an object the walk passed over lies between the
        fingers there) and the alignment is over.

        Under the chapter's rotation error (up to 15 deg) the grasp trials' robust grasps walked 10 steps
        the same way at a constant lever, away from the object, and 33 of 36 that used up their 10
        alignments failed; held vertical, the hand never walked after the support (26 of 26 walks of 3
        to 10 steps held).
        """
        pos = np.array(tick.arm.ee_pose[:3])
        d = self._base_direction(tick)
        self.touches.append((pos, lever))
        tilt = math.acos(float(np.clip(-d[2], -1.0, 1.0)))
        run = self.touches[-SUPPORT_TOUCHES:]
        if tilt < SUPPORT_TILT_RAD or len(run) < SUPPORT_TOUCHES:
            return False
        for (p0, l0), (p1, l1) in zip(run, run[1:], strict=False):
            moved = float(np.linalg.norm(_across(p1 - p0, d)))
            # the support is level: its height is the base frame's z
            same_side, same_height = l0 * l1 > 0.0, abs(p1[2] - p0[2]) <= SUPPORT_HEIGHT_TOL_M
            if moved < 0.5 * self.params.align_min_step_m or not (same_side and same_height) \
                    or abs(l1 - l0) > SUPPORT_LEVER_FRACTION * moved:
                return False
        # where the fingertip first met the support: nearest to what the walk passed over or came from
        up = np.array([0.0, 0.0, REGAIN_CLEAR_M])
        self.regain = [pos + up, run[0][0] + up]
        self.on_support = True
        self.measurements["support_tilt_rad"] = tilt
        self.measurements["support_return_m"] = float(np.linalg.norm((run[0][0] - pos)[:2]))  # level
        return True

    def _regain(self, tick: Tick, w: np.ndarray) -> Commands:
        """Back to where the support was first met along :attr:`regain` (up, then across), closed on the
        measured position like the finger-lost shift; then the approach resumes there, with no more
        alignment."""
        pos = pose_parts(tick.arm.ee_pose)[0]
        if self._blocked_n(w) is not None or self._in_phase_s(tick) > 2 * ALIGN_MAX_S:
            self.measurements["regain_blocked"] = 1.0
            return self._start_sliding(tick)
        if float(np.linalg.norm(self.regain[0] - pos)) < SHIFT_TOL_M:
            self.regain.pop(0)
            if not self.regain:
                self.origin = pos
                return self._enter(tick, "approach", STOP)
        return self._servo_to(tick, self.regain[0])

    def _blocked_n(self, w: np.ndarray) -> float | None:
        """The wrist force, N, when it reaches ``shift_force_limit_n``, else None: a velocity-servoed arm
        pushing on an obstacle builds force without bound, so a move to a target stops there."""
        force = float(np.linalg.norm(w[:3]))
        return force if force >= self.params.shift_force_limit_n else None

    def _servo_to(self, tick: Tick, target: np.ndarray) -> Commands:
        """Hand velocity toward a base-frame ``target`` (3,) m, closed on the measured position:
        LINE_GAIN times the error, capped at 4x the correction velocity, ramped, in the hand frame."""
        pos, rot = pose_parts(tick.arm.ee_pose)
        v = LINE_GAIN * (target - pos)
        v *= min(1.0, 4 * self.params.correction_velocity_m_s / max(float(np.linalg.norm(v)), 1e-9))
        return self.ramp(rot.T @ v)

    def _base_direction(self, tick: Tick) -> np.ndarray:
        rot = quat_to_rot(tick.arm.ee_pose[3:])
        return rot @ self.direction

    def _start_sliding(self, tick: Tick) -> Commands:
        self.blocked_since = None
        self.origin = pose_parts(tick.arm.ee_pose)[0]
        speed = self.params.close_speed
        active = grasping_fingers(tick.hand)
        targets = tuple(speed if f in active else 0.0 for f in hands.KINDS[tick.hand.kind].fingers)
        cmd = Commands(twist=STOP.twist, hand=_hand_cmd("velocity", targets=targets))
        return self._enter(tick, "sliding", cmd)

    def _sliding(self, tick: Tick, w: np.ndarray) -> Commands | Outcome:
        p = self.params
        fz = float(w[2])
        v = np.zeros(3)
        if p.sliding:
            # Eq. 3.2: back off while the surface pushes, come forward when the contact is gone
            sign = -1 if fz <= -p.force_threshold_n else (1 if fz >= p.force_threshold_n else 0)
            if sign != 0 and sign != self.last_sign:
                self.corrections["sliding"] += 1
            self.last_sign = sign
            v = sign * p.correction_velocity_m_s * self.direction
        v = _keep_line(tick, self.origin, self.direction, v)
        by_name = {f.name: f for f in tick.hand.fingers}
        if all(by_name[f].blocked for f in grasping_fingers(tick.hand)):
            self.blocked_since = self.blocked_since if self.blocked_since is not None else tick.stamp_ns
        else:
            self.blocked_since = None
        done = self.blocked_since is not None \
            and (tick.stamp_ns - self.blocked_since) * 1e-9 >= p.block_time_s
        if done or self._in_phase_s(tick) >= p.slide_timeout_s:
            return self._after_close(tick)
        return self.ramp(v)

    def _after_close(self, tick: Tick) -> Commands | Outcome:
        p = self.params
        lost = lost_fingers(tick.hand, p.finger_lost_margin)
        touching = [f for f in tick.hand.fingers
                    if f.in_contact and f.name in grasping_fingers(tick.hand) and f.name not in lost]
        self.measurements["lost_fingers"] = float(len(lost))
        if not touching and not self.any_contact:
            return Outcome(GraspEvent.NO_CONTACT, message=f"grasp: no contact within {p.max_distance_m} m "
                           f"(travel {self.travel:.3f} m) and the hand closed on nothing",
                           measurements={**self.measurements, **_hand_measurements(tick.hand)},
                           outputs=self._outputs(tick))
        if lost and touching and p.finger_lost and self.corrections["finger_lost"] < p.max_finger_lost:
            self.corrections["finger_lost"] += 1
            c = np.mean([f.centroid for f in touching], axis=0)
            self.shift_left = p.finger_lost_gain * np.array([c[0], c[1], 0.0])
            self.measurements["finger_lost_shift_m"] = float(np.linalg.norm(self.shift_left))
            return self._enter(tick, "reopen", Commands(twist=STOP.twist, hand=_hand_cmd("position",
                               targets=tuple(0.0 for _ in tick.hand.fingers))))
        if p.force_adaptation:
            self.corrections["force_adaptation"] += 1
            return self._enter(tick, "force", Commands(twist=STOP.twist,
                                                       hand=_hand_cmd("force", force_n=p.grip_force_n)))
        return self._enter(tick, "judge", Commands(twist=STOP.twist, hand=_hand_cmd("stop")))

    def _reopen(self, tick: Tick, w: np.ndarray) -> Commands:
        closure = finger_closures(tick.hand)
        opened = max(closure[f] for f in grasping_fingers(tick.hand)) < 0.05
        if opened or self._in_phase_s(tick) > 3.0:
            return self._enter(tick, "shift", STOP)
        # back off a little while opening, so the fingers do not drag the object
        return self.ramp(_keep_line(tick, self.origin, self.direction,
                                    -self.params.correction_velocity_m_s * self.direction))

    def _shift(self, tick: Tick, w: np.ndarray) -> Commands:
        """Move the hand (closed on its measured position) to the finger-lost shift's target."""
        pos, rot = pose_parts(tick.arm.ee_pose)
        if self.shift_target is None:
            self.shift_target = pos + rot @ self.shift_left
        force = self._blocked_n(w)
        if force is not None:
            self.measurements["shift_blocked_n"] = force
        arrived = float(np.linalg.norm(self.shift_target - pos)) < SHIFT_TOL_M
        if force is not None or arrived or self._in_phase_s(tick) > ALIGN_MAX_S:
            self.shift_target = None
            return self._start_sliding(tick)
        return self._servo_to(tick, self.shift_target)

    def _force(self, tick: Tick, w: np.ndarray) -> Commands:
        if self._in_phase_s(tick) >= self.params.force_time_s:
            return self._enter(tick, "judge", STOP)
        return STOP

    def _judge(self, tick: Tick, w: np.ndarray) -> Commands | Outcome:
        verdict = self.judge.update(tick.hand)
        meas = {**self.measurements, **_hand_measurements(tick.hand)}
        if verdict is True:
            return Outcome(BaseEvent.SUCCESS.value, message="grasp: object held", measurements=meas,
                           outputs=self._outputs(tick))
        if verdict is False:
            lost = lost_fingers(tick.hand, self.params.finger_lost_margin)
            if self.judge.ever_held:
                return Outcome(GraspEvent.OBJECT_LOST,
                               message="grasp: the contacts were lost during the hold",
                               measurements=meas, outputs=self._outputs(tick))
            event = GraspEvent.FINGER_LOST if lost and len(lost) < len(grasping_fingers(tick.hand)) \
                else BaseEvent.FAILURE.value
            return Outcome(event, message=f"grasp: nothing held; fingers that met nothing: {lost}",
                           measurements=meas, outputs=self._outputs(tick))
        return STOP

    def _outputs(self, tick: Tick) -> dict:
        fingers = [f.name for f in tick.hand.fingers if f.in_contact] if tick.hand is not None else []
        return {"contact_pose": self.contact_pose, "grasp_pose": tuple(tick.arm.ee_pose),
                "corrections": dict(self.corrections), "fingers": fingers}


def tick_period(emb) -> float:
    """Control period of the embodiment (s); 2 ms when unknown."""
    return float(getattr(emb, "period_s", 0.0) or 0.002)


# ------------------------------------------------------------------ naive grasp


class NaiveGrasp(Primitive):
    """The naive grasp of Sec. 3.4.1: forward until contact or DISTANCE, close, squeeze a little.

    No corrections; starts where the hand is (the caller puts it at the approach pose).
    """

    name = "naive_grasp"
    implementation = "naive_grasp"
    Params = NaiveGraspParams
    events = (*(e.value for e in BaseEvent), GraspEvent.NO_CONTACT)
    requires = ("arm_velocity", "wrist_ft", "tactile")

    def __init__(self, params, common, embodiment):
        super().__init__(params, common, embodiment)
        d = np.asarray(params.grasp_direction, dtype=float)
        self.direction = d / np.linalg.norm(d)
        self.start_pos: np.ndarray | None = None
        self.phase_ns = 0
        self.contact_pose = None
        self.judge = _Judge(params.finger_lost_margin, params.min_contacts, params.hold_check_s)
        self.ramp = _Ramp(tick_period(embodiment))

    def initialise(self, tick: Tick) -> Commands:
        self.start_pos = np.array(tick.arm.ee_pose[:3])
        self.phase, self.phase_ns = "forward", tick.stamp_ns
        return Commands(twist=STOP.twist, tare=True)

    def _enter(self, tick: Tick, phase: str, cmd: Commands) -> Commands:
        self.phase, self.phase_ns = phase, tick.stamp_ns
        if cmd.twist is not None and not any(cmd.twist):
            self.ramp.stop()
        return cmd

    def update(self, tick: Tick) -> Commands | Outcome:
        starting = self.phase == "forward" and "travel_m" not in self.measurements
        bad = _check_tick(tick) or (_off_approach(self.common, tick) if starting else None)
        if bad is not None:
            return Outcome(BaseEvent.FAILURE.value, message=f"naive_grasp: {bad}")
        p = self.params
        w = np.asarray(tick.arm.wrench, dtype=float)
        force = float(np.linalg.norm(w[:3]))
        self.measurements["force_n"] = force
        elapsed = (tick.stamp_ns - self.phase_ns) * 1e-9
        if self.phase == "forward":
            travel = float(np.linalg.norm(np.asarray(tick.arm.ee_pose[:3]) - self.start_pos))
            self.measurements["travel_m"] = travel
            contact = force >= p.force_threshold_n or any(f.in_contact for f in tick.hand.fingers)
            if contact:
                self.contact_pose = tuple(tick.arm.ee_pose)
            if contact or travel >= p.distance_m:
                return self._enter(tick, "close", Commands(twist=STOP.twist,
                                   hand=HandCommand(stamp_ns=0, tick=0, mode="close", force_n=p.close_force_n,
                                                    source="naive_grasp")))
            v = p.velocity_m_s * self.direction
            return self.ramp(_keep_line(tick, self.start_pos, self.direction, v))
        if self.phase == "close":
            by_name = {f.name: f for f in tick.hand.fingers}
            stopped = all(by_name[f].blocked for f in grasping_fingers(tick.hand))
            if (stopped and elapsed > 0.2) or elapsed >= p.close_timeout_s:
                return self._enter(tick, "squeeze", Commands(twist=STOP.twist, hand=HandCommand(
                    stamp_ns=0, tick=0, mode="force", force_n=p.distal_force_n, source="naive_grasp")))
            return STOP
        if self.phase == "squeeze":
            if elapsed >= p.force_time_s:
                self.phase = "judge"
            return STOP
        verdict = self.judge.update(tick.hand)
        meas = {**self.measurements, **_hand_measurements(tick.hand)}
        out = {"contact_pose": self.contact_pose, "grasp_pose": tuple(tick.arm.ee_pose)}
        if verdict is True:
            return Outcome(BaseEvent.SUCCESS.value, message="naive_grasp: object held", measurements=meas,
                           outputs=out)
        if verdict is False:
            event = GraspEvent.NO_CONTACT if self.contact_pose is None else BaseEvent.FAILURE.value
            return Outcome(event, message="naive_grasp: nothing held", measurements=meas, outputs=out)
        return STOP


#: what this module offers the vocabulary (services.executor.vocabulary)
PRIMITIVES = (Grasp, NaiveGrasp)
