"""Unscrew (Sec. 3.3.6, Fig. 3.11-3.13 of the chapter): pinch, twist and pull until the cap comes off.

The primitive assumes the hand is over the cap (top approach: hand +z along the cap axis, into the
cap) at the height where the grasping fingertips close on the cap's side (measured in the tests: the
Barrett's palm 12.5 cm above the cap's seat, its pads close on the side; the SDH2's 16.7 cm, the
inner edges of its longer fingertips close on it, leaning inward; the middle of the grasping fingers,
:data:`FINGERS_CENTRE`, on the cap's axis); with the common ``approach`` pose it first servoes the
hand there with a Cartesian twist.  That start pose is the *initial pose* it returns to between
twists; should the fingers meet the bottle just short of that pose (a short cap on a wide body), the
initial pose is where they met it, backed off 2 mm.  Each cycle:

* ``pinch``: the preshape chosen from GRASPING_FINGERS (2: ``pinch``, 3: ``spherical``) closes in the
  hand driver's ``force`` mode until every grasping fingertip presses FINGER_GRASPING_FORCE, judged
  from the taxels (``FingerState.force_n``);
* ``twist``: the hand turns by TWIST_ANGLE about the axis through the middle of the grasping
  fingers (when reactive, through the pinch's contact midpoint), parallel to hand z (the twist centre of
  Fig. 3.13), the fingers still in ``force`` mode so
  that they keep closing when the contact is lost; it ends early on UNSCREW_TORQUE_LIMIT (wrist
  torque about hand z) or when the fingers are closer than FINGER_MIN_DISTANCE (closed on nothing);
* ``pull``: the fingers hold their squeeze (the hand driver's ``stop``: a finger in contact keeps its
  reference) and the hand backs off along the cap axis; should a pad let go (a cap still on, the pads
  slipping up it) the fingers squeeze again (``force``); PULL_FORCE_LIMIT (the cap is still screwed on) or
  FINGER_MIN_DISTANCE, or a finger out of contact for PULL_GRACE_S (cap lost) -> ``release`` (open to the
  pre-pinch aperture), ``return`` to the initial pose and pinch again; pulled further than
  CAP_REMOVED_DISTANCE with the cap still between the fingers -> success.

Reactive adaptation (Fig. 3.12): during pinch and twist the midpoint of the grasping fingers'
contact centroids is recorded (base frame) and averaged; before returning, the initial pose is moved
across the cap axis so that the fingers' middle lands on that average -- the misalignment the
twist would otherwise drag the cap with.  ``reactive = false`` switches it off.

The inter-finger distance is that between the grasping fingers' contact centroids (only defined
when all of them touch); fingers that meet each other with nothing between them read a few mm.

Events: ``success`` (cap removed), ``failure``, ``timeout``, ``preempted`` and
``cap_lost`` (nothing between the fingers at the initial pose, or lost ``max_regrasps`` times in a
row with no whole twist between), ``torque_limit`` (the torque limit hit ``max_regrasps`` times in a
row), ``twist_limit`` (``max_twist_moves`` twists without the cap coming off).  Every outcome reports
``twist_moves``, ``elapsed_s``, ``regrasps``, ``corrections`` and ``correction_m`` (total re-centring).

Embodiment-specific: :class:`UnscrewBarrett` (right arm) and :class:`UnscrewSdh2` (left arm) differ
only in where their grasping fingers meet in the hand frame (the twist centre).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from common.geometry import axis_angle, quat_to_rot, rotation_error, rotation_vector
from common.messages import HandCommand, HandState
from services.executor.primitive import (
    STOP,
    BaseEvent,
    Commands,
    Outcome,
    ParamError,
    Primitive,
    Tick,
    param,
)
from services.executor.primitives.basic import clip_norm
from services.hand import hands

#: Position and orientation gains of the Cartesian pose servo, 1/s.
SERVO_GAIN = 5.0
ROTATION_GAIN = 5.0
#: Speed caps of the return move, m/s and rad/s.
RETURN_SPEED_M_S = 0.06
RETURN_ANGULAR_RAD_S = 1.0
#: The initial pose is reached within these (end of ``return`` / ``approach``).
POSE_TOL_M = 1.5e-3
POSE_TOL_RAD = 0.02
#: Fingertip force is "reached" within this fraction of FINGER_GRASPING_FORCE ...
FORCE_TOLERANCE = 0.2
#: ... for this long, s.
PINCH_HOLD_S = 0.08
#: Longest pinch before giving up on reaching the force (the contacts, if any, are then used), s.
PINCH_TIMEOUT_S = 3.0
#: Longest wait for a preshape or an opening to arrive, s.
HAND_WAIT_S = 2.5
#: Opening within this of the commanded aperture counts as arrived.
APERTURE_TOL = 0.04
#: Stillness before the tare that zeroes the grasp's preload on the wrist, s.
TARE_SETTLE_S = 0.05
#: Angular acceleration of the twist profile, rad/s^2: a step to full speed spins the hand's inertia
#: against the wrist sensor (about 1 N m on the Barrett at 1 rad/s in one tick), read as cap torque.
TWIST_ACCEL_RAD_S2 = 6.0
#: Linear acceleration of the pull, m/s^2, for the same reason.
PULL_ACCEL_M_S2 = 0.3
#: Time constant of the low-pass on the wrist torque and force judged against the limits, s.
FILTER_TAU_S = 0.02
#: A pull with a finger out of contact this long (s, from the pull's start or its re-squeeze) lost the cap.
PULL_GRACE_S = 0.2
#: A return to the initial pose pushing this hard (wrist |F|, N) has come down on the cap's rim (the pads
#: slid up off the cap in the pull, and the release aperture is the pinch's, a few mm wider than the cap):
#: it backs off RETURN_LIFT_M along the cap axis, opens the hand fully and returns again, at most
#: MAX_RETURN_BLOCKS times (bottle 4 over the bus: a return pushed F1 onto the rim at 200 N for 27 s)
RETURN_FORCE_LIMIT_N = 20.0
RETURN_LIFT_M = 0.01
MAX_RETURN_BLOCKS = 2
#: Twist done when the measured angle is this close to TWIST_ANGLE, rad ...
TWIST_TOL_RAD = math.radians(1.0)
#: ... or this long after its profile ended (a joint limit or the cap holding the hand back), s.
TWIST_OVERTIME_S = 1.0

PRESHAPE_OF_FINGERS = {2: "pinch", 3: "spherical"}
#: Where the grasping fingers meet, (x, y) in the hand frame (m), per hand kind and preshape: the
#: middle of the fingers, measured by closing them on nothing (their contact centroids' midpoint).
FINGERS_CENTRE = {
    ("barrett", "pinch"): (0.0, 0.0),
    ("barrett", "spherical"): (0.0, 0.0),
    ("sdh2", "pinch"): (0.019, 0.0),
    ("sdh2", "spherical"): (0.0, 0.0),
}


#: The grasping fingers' contact centroids lie within this of each other along hand z for their midpoint to be
#: recorded (m): pinching the cap they touch it at one height (1-4 mm apart); a finger that lost the cap
#: curls on to the palm and reads a contact there (bottle 2 under the noise: 17 mm in front of the palm, the
#: other 127 mm, a midpoint 3 cm off the cap that the re-centring then moved the hand to, Dec. 24), and one on
#: the bottle's shoulder is 10 mm lower.
PAD_LEVEL_TOL_M = 0.006

#: Wrist force (N, tared) that counts as contact on the way to the initial pose.  Free approaches read 4.5 to
#: 4.9 N (the hand's inertia when the servo starts); bottle 4's open fingertips met its jar's shoulder and the
#: wrist read 0.6, 12 and 47 N in three ticks (8 ms, Dec. 23), then 382 N for the primitive's 240 s.
APPROACH_FORCE_LIMIT_N = 10.0
#: Contact this close to the initial pose is the fingers meeting the bottle at the cap: a short cap on a wide
#: body (bottle 4: 13 mm on 76 mm), where the open fingertips reach below the cap.  The hand then backs off
#: CONTACT_BACKOFF_M along its z axis and takes that as the initial pose; contact farther away is a failure.
CONTACT_ZONE_M = 0.015
CONTACT_BACKOFF_M = 0.002
#: The reactive unscrew's answer to fingers that close on nothing at the initial pose: the cap is below them
#: (the approach's +-1.5 cm noise put the hand 14 mm over bottle 2's cap, its pads closing over it), so the
#: initial pose goes DESCEND_STEP_M further along the cap axis and the hand pinches again, MAX_DESCENTS
#: times at most; the return's force guard stops a descent on the bottle.
DESCEND_STEP_M = 0.007
MAX_DESCENTS = 2


class UnscrewEvent:
    """The unscrew primitive's own events (besides success, failure, timeout, preempted)."""
    CAP_LOST = "cap_lost"
    TORQUE_LIMIT = "torque_limit"
    TWIST_LIMIT = "twist_limit"


@dataclasses.dataclass(frozen=True)
class UnscrewParams:
    """Parameters of the unscrew primitive, named after the chapter's (Sec. 3.3.6)."""
    grasping_fingers: int = param(2, lo=2, hi=3,
                                  doc="GRASPING_FINGERS: fingers that pinch the cap; configures the preshape "
                                      "(2: pinch, 3: spherical)")
    finger_grasping_force_n: float = param(5.0, unit="N", lo=0.5, hi=30.0,
                                           doc="FINGER_GRASPING_FORCE: target force on each grasping "
                                               "fingertip, from its taxels")
    twist_angle_deg: float = param(30.0, unit="deg", lo=1.0, hi=120.0,
                                   doc="TWIST_ANGLE: rotation of the hand about the cap axis per twist")
    unscrew_torque_limit_nm: float = param(
        1.0, unit="N m", lo=0.01, hi=20.0,
        doc="UNSCREW_TORQUE_LIMIT: |wrist torque about hand z| that ends a twist (collision assumed). The "
            "chapter's 10 N m suits its PA-10 and real caps; the simulated caps turn at 0.035-0.10 N m "
            "and a twist reads below 0.3 N m, so 1 N m still catches a jammed cap")
    pull_force_limit_n: float = param(7.0, unit="N", lo=0.5, hi=50.0,
                                      doc="PULL_FORCE_LIMIT: |wrist force| while pulling above which the cap "
                                          "is still screwed on (release, return, pinch again)")
    finger_min_distance_m: float = param(0.012, unit="m", lo=0.0, hi=0.1,
                                         doc="FINGER_MIN_DISTANCE: contact centroids closer than this = "
                                             "fingers closed without the cap")
    cap_removed_distance_m: float = param(0.04, unit="m", lo=0.005, hi=0.2,
                                          doc="CAP_REMOVED_DISTANCE: pull distance with the cap held that "
                                              "counts as removed")
    reactive: bool = param(True, doc="re-centre the hand on the averaged contacts before each new pinch "
                                     "(the reactive adaptation of Fig. 3.12), and lower it along the cap "
                                     "axis when the fingers close on nothing")
    thread: str = param("right", choices=("right", "left"),
                        doc="thread hand: right = unscrew counter-clockwise seen from the hand")
    twist_speed_rad_s: float = param(1.0, unit="rad/s", lo=0.05, hi=1.4, doc="angular speed of a twist")
    pull_speed_m_s: float = param(0.03, unit="m/s", lo=0.002, hi=0.2, doc="speed of the pull")
    release_aperture: float = param(0.9, lo=0.05, hi=1.0,
                                    doc="hand opening (0 closed .. 1 open) before each pinch and to release")
    max_correction_m: float = param(0.03, unit="m", lo=0.0, hi=0.1,
                                    doc="largest re-centring of the initial pose at one time")
    max_regrasps: int = param(4, lo=1, hi=100,
                              doc="consecutive torque-limit or cap-lost regrasps before giving up")
    max_twist_moves: int = param(80, lo=1, hi=1000, doc="twists before giving up (twist_limit)")

    def validate(self) -> None:
        if self.grasping_fingers not in PRESHAPE_OF_FINGERS:
            raise ParamError(f"unscrew: grasping_fingers = {self.grasping_fingers}: must be 2 or 3")


def _hand_cmd(mode: str, **kw) -> HandCommand:
    return HandCommand(stamp_ns=0, tick=0, mode=mode, source="unscrew", **kw)


def _profile(goal: float, speed: float, accel: float, t: float) -> tuple[float, float]:
    """Trapezoidal motion to ``goal`` (> 0): (position, velocity) at time ``t`` s from rest."""
    t_acc = speed / accel
    d_acc = 0.5 * accel * t_acc * t_acc
    if 2.0 * d_acc > goal:  # triangular: never reaches full speed
        t_acc = math.sqrt(goal / accel)
        speed, d_acc = accel * t_acc, goal / 2.0
    t_flat = (goal - 2.0 * d_acc) / speed
    if t <= t_acc:
        return 0.5 * accel * t * t, accel * t
    if t <= t_acc + t_flat:
        return d_acc + speed * (t - t_acc), speed
    t_dec = t - t_acc - t_flat
    if t_dec >= t_acc:
        return goal, 0.0
    return d_acc + speed * t_flat + speed * t_dec - 0.5 * accel * t_dec * t_dec, speed - accel * t_dec


def _duration(goal: float, speed: float, accel: float) -> float:
    """Length (s) of the :func:`_profile` to ``goal``."""
    t_acc = speed / accel
    if accel * t_acc * t_acc > goal:
        return 2.0 * math.sqrt(goal / accel)
    return 2.0 * t_acc + (goal - accel * t_acc * t_acc) / speed


def _check_tick(tick: Tick) -> str | None:
    """None, or what is wrong with the tick (no hand state, non-finite values)."""
    if tick.hand is None:
        return "no hand state in the tick"
    values = (*tick.arm.ee_pose, *tick.arm.wrench, *(f.force_n for f in tick.hand.fingers),
              *(c for f in tick.hand.fingers for c in f.centroid))
    if not all(math.isfinite(v) for v in values):
        return "non-finite value in the arm or hand state"
    return None


class _Unscrew(Primitive):
    """The unscrew state machine; subclasses name the hand kind it runs on."""

    name = "unscrew"
    Params = UnscrewParams
    events = (*(e.value for e in BaseEvent), UnscrewEvent.CAP_LOST, UnscrewEvent.TORQUE_LIMIT,
              UnscrewEvent.TWIST_LIMIT)
    requires = ("arm_velocity", "wrist_ft", "tactile", "hand_force")
    hand_kinds: tuple[str, ...] = ()

    def __init__(self, params, common, embodiment):
        super().__init__(params, common, embodiment)
        p = self.params
        self.preshape = PRESHAPE_OF_FINGERS[p.grasping_fingers]
        kind = hands.KINDS[embodiment.hand_kind if embodiment is not None else self.hand_kinds[0]]
        self.fingers = kind.preshapes[self.preshape].active
        self.centre_hand = np.array([*FINGERS_CENTRE[(kind.name, self.preshape)], 0.0])
        self.twist_sign = -1.0 if p.thread == "right" else 1.0  # about hand z, which points into the cap
        self.twist_moves = 0
        self.regrasps = 0
        self.corrections = 0
        self.correction_total = np.zeros(3)
        self.approach_short_m = 0.0  # how far short of the initial pose the approach met the bottle
        self.lost_in_row = 0
        self.torque_in_row = 0
        self._phase_ns = 0
        self._hold_since: int | None = None
        self._contacts: list[np.ndarray] = []
        self._wrench: np.ndarray | None = None
        self._pull_held = False  # the pull holds the squeeze (the hand's stop) until a pad lets go
        self._pull_grace_ns = 0
        self.return_blocks = 0
        self.descents = 0  # the initial pose lowered along the cap axis after an empty pinch
        self._lift_to: np.ndarray | None = None

    # -------------------------------------------------------------- lifecycle

    def initialise(self, tick: Tick) -> Commands:
        self.start_ns = tick.stamp_ns
        pose = np.asarray(tick.arm.ee_pose, dtype=float)
        target = np.asarray(self.common.approach if self.common.approach is not None else pose, dtype=float)
        self.home_pos = target[:3].copy()
        self.home_quat = tuple(float(v) for v in target[3:])
        self.home_rot = quat_to_rot(self.home_quat)
        self._enter("approach" if self.common.approach is not None else "open", tick)
        preshape = _hand_cmd("preshape", preshape=self.preshape, aperture=self.params.release_aperture)
        return Commands(twist=(0.0,) * 6, hand=preshape)

    def update(self, tick: Tick) -> Commands | Outcome:
        problem = _check_tick(tick)
        if problem is not None:
            return self._end(BaseEvent.FAILURE.value, f"unscrew: {problem}", tick)
        if (tick.stamp_ns - self.start_ns) * 1e-9 > self.common.timeout_s:
            return self._end(BaseEvent.TIMEOUT.value, f"no cap off within {self.common.timeout_s} s", tick)
        handler = getattr(self, f"_phase_{self.phase}")
        return handler(tick)

    def terminate(self, tick: Tick | None, outcome: Outcome) -> Commands:
        # a removed cap stays pinched; anything else leaves the fingers where they are
        return STOP

    # -------------------------------------------------------------- helpers

    def _filtered(self, tick: Tick) -> np.ndarray:
        """(6,) the wrist wrench (hand frame) low-passed over :data:`FILTER_TAU_S`."""
        w = np.asarray(tick.arm.wrench, dtype=float)
        if self._wrench is None:
            self._wrench = w
        else:
            a = min(1.0, self.embodiment.period_s / FILTER_TAU_S)
            self._wrench = self._wrench + a * (w - self._wrench)
        return self._wrench

    def _enter(self, phase: str, tick: Tick) -> None:
        self.phase, self._phase_ns, self._hold_since = phase, tick.stamp_ns, None

    def _in_phase_s(self, tick: Tick) -> float:
        return (tick.stamp_ns - self._phase_ns) * 1e-9

    def _grasping(self, hand: HandState):
        return [f for f in hand.fingers if f.name in self.fingers]

    def _finger_distance(self, hand: HandState) -> float | None:
        """Largest distance (m) between the grasping fingers' contact centroids; None unless all touch."""
        fs = self._grasping(hand)
        if not all(f.in_contact for f in fs):
            return None
        pts = [np.asarray(f.centroid) for f in fs]
        return max(float(np.linalg.norm(a - b)) for i, a in enumerate(pts) for b in pts[i + 1:])

    def _closed_empty(self, hand: HandState) -> bool:
        """The grasping fingers closed on nothing: contacts closer than FINGER_MIN_DISTANCE (they touch each
        other), or all of them blocked without a contact (they met edge to edge, off the taxels)."""
        d = self._finger_distance(hand)
        if d is not None:
            return d < self.params.finger_min_distance_m
        return all(f.blocked and not f.in_contact for f in self._grasping(hand))

    def _empty_measure(self, hand: HandState) -> dict[str, float]:
        d = self._finger_distance(hand)
        if d is not None:
            return {"finger_distance_m": d}
        return {"blocked_fingers": float(sum(f.blocked for f in self._grasping(hand)))}

    def _record_contact(self, tick: Tick) -> None:
        """The grasping fingers' contact midpoint in the base frame, for the reactive re-centring: when they
        touch apart (not each other) and at one height (not the palm nor the bottle: PAD_LEVEL_TOL_M)."""
        d = self._finger_distance(tick.hand)
        if d is None or d < self.params.finger_min_distance_m:
            return
        pads = np.array([f.centroid for f in self._grasping(tick.hand)], dtype=float)
        if float(np.ptp(pads[:, 2])) > PAD_LEVEL_TOL_M:
            return
        mid = pads.mean(axis=0)
        pos, rot = np.asarray(tick.arm.ee_pose[:3]), quat_to_rot(tick.arm.ee_pose[3:])
        self._contacts.append(pos + rot @ mid)

    def _servo(self, tick: Tick, pos: np.ndarray, rot: np.ndarray, v_ff=None, w_ff=None,
               v_max: float = RETURN_SPEED_M_S, w_max: float = RETURN_ANGULAR_RAD_S) -> Commands:
        """Base-frame twist toward the pose (``pos`` (3,) m, ``rot`` (3, 3)), plus feed-forward."""
        here = np.asarray(tick.arm.ee_pose[:3])
        v = clip_norm(SERVO_GAIN * (pos - here), v_max)
        w = clip_norm(ROTATION_GAIN * rotation_error(rot, quat_to_rot(tick.arm.ee_pose[3:])), w_max)
        if v_ff is not None:
            v = v + v_ff
        if w_ff is not None:
            w = w + w_ff
        return Commands(twist=(*v.tolist(), *w.tolist()))

    def _pose_error(self, tick: Tick) -> tuple[float, float]:
        e_pos = float(np.linalg.norm(self.home_pos - np.asarray(tick.arm.ee_pose[:3])))
        e_rot = float(np.linalg.norm(rotation_error(self.home_rot, quat_to_rot(tick.arm.ee_pose[3:]))))
        return e_pos, e_rot

    def _measure(self, tick: Tick, **extra: float) -> dict[str, float]:
        m = {"twist_moves": float(self.twist_moves), "regrasps": float(self.regrasps),
             "corrections": float(self.corrections), "elapsed_s": (tick.stamp_ns - self.start_ns) * 1e-9,
             "correction_m": float(np.linalg.norm(self.correction_total)),
             "approach_short_m": self.approach_short_m, "descents": float(self.descents)}
        m.update(extra)
        self.measurements = m
        return m

    def _end(self, event: str, message: str, tick: Tick, **extra: float) -> Outcome:
        m = self._measure(tick, **extra)
        outputs = {"twist_moves": self.twist_moves, "elapsed_s": m["elapsed_s"], "regrasps": self.regrasps,
                   "corrections": self.corrections, "correction_m": m["correction_m"],
                   "cap_removed": event == BaseEvent.SUCCESS.value, "hand_pose": tuple(tick.arm.ee_pose)}
        return Outcome(event=event, message=message, measurements=m, outputs=outputs)

    # -------------------------------------------------------------- phases

    def _phase_approach(self, tick: Tick) -> Commands | Outcome:
        force = float(np.linalg.norm(tick.arm.wrench[:3]))
        e_pos, e_rot = self._pose_error(tick)
        if force > APPROACH_FORCE_LIMIT_N:  # something is in the way: stop rather than press on
            if e_pos < CONTACT_ZONE_M:  # on the bottle, just short of the pose: start from here
                self._stop_short(tick, e_pos)
                self._enter("open", tick)
                return STOP
            return self._end(BaseEvent.FAILURE.value, f"unscrew: {force:.1f} N at the wrist on the way to "
                             f"the initial pose, {e_pos * 1e3:.0f} mm short of it (over "
                             f"{APPROACH_FORCE_LIMIT_N} N, farther than {CONTACT_ZONE_M * 1e3:.0f} mm): the "
                             f"hand met something", tick, approach_force_n=force, approach_short_m=e_pos)
        if e_pos < POSE_TOL_M and e_rot < POSE_TOL_RAD:
            self._enter("open", tick)
            return STOP
        return self._servo(tick, self.home_pos, self.home_rot)

    def _stop_short(self, tick: Tick, short_m: float) -> None:
        """The pose where the approach met the bottle ``short_m`` (m) short of the initial pose, backed off
        along hand z, becomes the initial pose."""
        here, rot = np.asarray(tick.arm.ee_pose[:3], dtype=float), quat_to_rot(tick.arm.ee_pose[3:])
        self.approach_short_m = short_m
        self.home_pos = here - rot[:, 2] * CONTACT_BACKOFF_M

    def _phase_open(self, tick: Tick) -> Commands:
        """Wait for the pinch preshape at the release aperture, holding the initial pose."""
        hand = tick.hand
        arrived = hand.preshape == self.preshape and abs(hand.aperture - self.params.release_aperture) \
            < APERTURE_TOL and not any(f.in_contact for f in self._grasping(hand))
        if (arrived and self._in_phase_s(tick) > 0.1) or self._in_phase_s(tick) > HAND_WAIT_S:
            self._enter("pinch", tick)
            self._contacts = []
            return self._pinch_command()
        return self._servo(tick, self.home_pos, self.home_rot)

    def _pinch_command(self) -> Commands:
        squeeze = _hand_cmd("force", force_n=self.params.finger_grasping_force_n)
        return Commands(twist=(0.0,) * 6, hand=squeeze)

    def _phase_pinch(self, tick: Tick) -> Commands | Outcome:
        p = self.params
        hand = tick.hand
        if self._closed_empty(hand):
            if p.reactive and self.descents < MAX_DESCENTS:
                return self._descend(tick)
            seen = self._empty_measure(hand)
            what = (f"contacts {seen['finger_distance_m'] * 1e3:.1f} mm apart < "
                    f"{p.finger_min_distance_m * 1e3:.1f} mm" if "finger_distance_m" in seen
                    else "fingers blocked without a contact")
            lowered = f", lowered {self.descents} times" if self.descents else ""
            return self._end(UnscrewEvent.CAP_LOST, f"fingers closed on nothing at the initial pose ({what}"
                             f"{lowered})", tick, **seen)
        fs = self._grasping(hand)
        reached = all(f.in_contact and abs(f.force_n - p.finger_grasping_force_n)
                      <= FORCE_TOLERANCE * p.finger_grasping_force_n for f in fs)
        if reached:
            self._record_contact(tick)
            self._hold_since = self._hold_since if self._hold_since is not None else tick.stamp_ns
        else:
            self._hold_since = None
        held = self._hold_since is not None and (tick.stamp_ns - self._hold_since) * 1e-9 >= PINCH_HOLD_S
        late = self._in_phase_s(tick) > PINCH_TIMEOUT_S
        if held or (late and self._finger_distance(hand) is not None):
            self._enter("tare", tick)
        elif late:
            forces = ", ".join(f"{f.name} {f.force_n:.2f} N" for f in fs)
            return self._end(UnscrewEvent.CAP_LOST, f"no pinch within {PINCH_TIMEOUT_S} s ({forces})", tick)
        return self._servo(tick, self.home_pos, self.home_rot)

    def _descend(self, tick: Tick) -> Commands | Outcome:
        """Lower the initial pose DESCEND_STEP_M along the cap axis (hand z points at the cap), then open,
        return and pinch again."""
        self.descents += 1
        self.home_pos = self.home_pos + self.home_rot[:, 2] * DESCEND_STEP_M
        return self._release(tick, "cap_lost")

    def _phase_tare(self, tick: Tick) -> Commands:
        """A short stillness, then zero the wrist: the grasp's preload is not a twist torque or pull."""
        self._record_contact(tick)
        if self._in_phase_s(tick) < TARE_SETTLE_S:
            return self._servo(tick, self.home_pos, self.home_rot)
        pos, rot = np.asarray(tick.arm.ee_pose[:3]), quat_to_rot(tick.arm.ee_pose[3:])
        self.twist_pos0, self.twist_rot0 = pos, rot
        self.twist_axis = self.twist_sign * rot[:, 2]
        self.pivot = self._twist_centre(pos, rot)
        self.twist_moves += 1
        self._wrench = None
        self._enter("twist", tick)
        return Commands(twist=(0.0,) * 6, tare=True)

    def _twist_centre(self, pos: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """A point (3,) m, base frame, of the twist's axis: the middle of the grasping fingers, or, when
        reactive, the pinch's averaged contact midpoint (at most ``max_correction_m`` across from it).

        The fingers close each until it meets the cap, so with the hand off the cap's axis the cap sits
        between the pads, not at the fingers' middle: a twist about that middle swings the cap on its
        thread (the noise's hand 19 mm off bottle 2's axis: up to 59 N, where twists on the axis reach
        10 N)."""
        middle = pos + rot @ self.centre_hand
        if not self.params.reactive or not self._contacts:
            return middle
        return middle + self._correction(np.mean(self._contacts, axis=0) - middle, rot[:, 2])

    def _correction(self, off: np.ndarray, axis: np.ndarray) -> np.ndarray:
        """The part (3,) m of ``off`` across the cap ``axis`` (3,, unit), at most ``max_correction_m``."""
        return clip_norm(off - np.dot(off, axis) * axis, self.params.max_correction_m)

    def _twist_target(self, angle: float) -> tuple[np.ndarray, np.ndarray]:
        rot = axis_angle(self.twist_axis, angle) @ self.twist_rot0
        turn = rot @ self.twist_rot0.T
        return self.pivot + turn @ (self.twist_pos0 - self.pivot), rot

    def _phase_twist(self, tick: Tick) -> Commands | Outcome:
        p = self.params
        self._record_contact(tick)
        torque = abs(float(self._filtered(tick)[5]))
        if torque > p.unscrew_torque_limit_nm:
            self.torque_in_row += 1
            if self.torque_in_row >= p.max_regrasps:
                return self._end(UnscrewEvent.TORQUE_LIMIT, f"|T_z| {torque:.3f} N m over the limit "
                                 f"{p.unscrew_torque_limit_nm} N m on {self.torque_in_row} twists in a row",
                                 tick, torque_nm=torque)
            return self._release(tick, "torque_limit")
        if self._closed_empty(tick.hand):
            return self._lost(tick)
        goal = math.radians(p.twist_angle_deg)
        angle, speed = _profile(goal, p.twist_speed_rad_s, TWIST_ACCEL_RAD_S2, self._in_phase_s(tick))
        rel = quat_to_rot(tick.arm.ee_pose[3:]) @ self.twist_rot0.T
        turned = float(np.dot(rotation_vector(rel), self.twist_axis))
        self._measure(tick, torque_nm=torque, turned_rad=turned)
        end_s = _duration(goal, p.twist_speed_rad_s, TWIST_ACCEL_RAD_S2) + TWIST_OVERTIME_S
        over = self._in_phase_s(tick) > end_s
        turned_fully = angle >= goal and abs(goal - turned) < TWIST_TOL_RAD
        if turned_fully or over:
            self.torque_in_row = 0
            if turned_fully:
                # the pads held the cap through a whole twist: a pull that slides them off it next is the cap
                # still on, not lost (the noise's hand 13 mm high pinched bottle 2's cap by its top edge:
                # 4 twists of 0.65 rad, each pull slipping off at 3-5 N, ended "lost 4 times in a row")
                self.lost_in_row = 0
            self.pull_start = np.asarray(tick.arm.ee_pose[:3]).copy()
            self.pull_rot = quat_to_rot(tick.arm.ee_pose[3:])
            self._wrench = None
            self._enter("pull", tick)
            # the fingers hold their squeeze from here: two force loops on a freed cap pinched at different
            # heights tug it between them until it tips out of the pads (bottle 1, Dec. 23)
            self._pull_held, self._pull_grace_ns = True, tick.stamp_ns
            return Commands(twist=(0.0,) * 6, hand=_hand_cmd("stop"))
        pos, rot = self._twist_target(angle)
        w_ff = self.twist_axis * speed
        v_ff = np.cross(w_ff, np.asarray(tick.arm.ee_pose[:3]) - self.pivot)
        return self._servo(tick, pos, rot, v_ff=v_ff, w_ff=w_ff, v_max=0.1, w_max=1.4)

    def _phase_pull(self, tick: Tick) -> Commands | Outcome:
        p = self.params
        force = float(np.linalg.norm(self._filtered(tick)[:3]))
        back = -self.pull_rot[:, 2]  # out of the cap, along its axis
        travel = float(np.dot(np.asarray(tick.arm.ee_pose[:3]) - self.pull_start, back))
        self._measure(tick, pull_force_n=force, pull_m=travel)
        if force > p.pull_force_limit_n:
            return self._release(tick, "pull_force")
        if self._closed_empty(tick.hand):
            return self._lost(tick)
        squeeze = None
        if self._finger_distance(tick.hand) is None:
            if self._pull_held:
                # a held pad let go: the cap is still on and the pads slip up it (the bottle in the other
                # hand rises with the pull).  Squeeze again, as the twist does, rather than call it lost
                # (held throughout, the two-arm plan lost its cap 4 times in a row, Dec. 24)
                self._pull_held, self._pull_grace_ns = False, tick.stamp_ns
                squeeze = _hand_cmd("force", force_n=p.finger_grasping_force_n)
            elif (tick.stamp_ns - self._pull_grace_ns) * 1e-9 > PULL_GRACE_S:
                return self._lost(tick)
        if travel >= p.cap_removed_distance_m and self._finger_distance(tick.hand) is not None:
            return self._end(BaseEvent.SUCCESS.value, f"cap removed: pulled {travel * 1e3:.1f} mm after "
                             f"{self.twist_moves} twists", tick, pull_m=travel, pull_force_n=force)
        dist, speed = _profile(1.0, p.pull_speed_m_s, PULL_ACCEL_M_S2, self._in_phase_s(tick))
        cmd = self._servo(tick, self.pull_start + back * dist, self.pull_rot, v_ff=back * speed,
                          v_max=p.pull_speed_m_s)
        return cmd if squeeze is None else dataclasses.replace(cmd, hand=squeeze)

    def _lost(self, tick: Tick) -> Commands | Outcome:
        self.lost_in_row += 1
        if self.lost_in_row >= self.params.max_regrasps:
            seen = self._empty_measure(tick.hand)
            what = ", ".join(f"{k} {v:.4g}" for k, v in seen.items())
            return self._end(UnscrewEvent.CAP_LOST, (
                f"cap lost {self.lost_in_row} times in a row (the last in {self.phase}: {what}; after "
                f"{self.twist_moves} twists, the initial pose re-centred by "
                f"{np.linalg.norm(self.correction_total) * 1e3:.1f} mm in {self.corrections} corrections)"),
                tick, **seen)
        return self._release(tick, "cap_lost")

    def _release(self, tick: Tick, why: str) -> Commands | Outcome:
        """Open, then back to the initial pose (re-centred when reactive) and pinch again."""
        if why != "cap_lost":
            self.lost_in_row = 0
        if self.twist_moves >= self.params.max_twist_moves:
            return self._end(UnscrewEvent.TWIST_LIMIT, f"{self.twist_moves} twists and the cap still on",
                             tick)
        self.regrasps += 1
        self.measurements["last_regrasp"] = {"pull_force": 0.0, "torque_limit": 1.0, "cap_lost": 2.0}[why]
        self._enter("release", tick)
        return Commands(twist=(0.0,) * 6, hand=_hand_cmd("aperture", aperture=self.params.release_aperture))

    def _recentre(self) -> None:
        """Move the initial pose across the cap axis onto the averaged contact midpoint."""
        if not self.params.reactive or not self._contacts:
            return
        mean = np.mean(self._contacts, axis=0)
        off = self._correction(mean - (self.home_pos + self.home_rot @ self.centre_hand), self.home_rot[:, 2])
        if float(np.linalg.norm(off)) > 5e-4:
            self.home_pos = self.home_pos + off
            self.correction_total = self.correction_total + off
            self.corrections += 1
        self._contacts = []

    def _phase_release(self, tick: Tick) -> Commands:
        """Hold still until the fingers have let go, then return."""
        hand = tick.hand
        free = not any(f.in_contact for f in self._grasping(hand))
        if (free and abs(hand.aperture - self.params.release_aperture) < APERTURE_TOL) \
                or self._in_phase_s(tick) > HAND_WAIT_S:
            self._recentre()
            self._enter("return", tick)
        return Commands(twist=(0.0,) * 6)

    def _phase_return(self, tick: Tick) -> Commands | Outcome:
        force = float(np.linalg.norm(tick.arm.wrench[:3]))
        if force > RETURN_FORCE_LIMIT_N:
            return self._return_blocked(tick, force)
        e_pos, e_rot = self._pose_error(tick)
        if e_pos < POSE_TOL_M and e_rot < POSE_TOL_RAD:
            self._enter("pinch", tick)
            return self._pinch_command()
        return self._servo(tick, self.home_pos, self.home_rot)


    def _return_blocked(self, tick: Tick, force: float) -> Commands | Outcome:
        """The return met something: back off along the cap axis with the hand fully open (``lift``), then
        return again; the unscrew fails after MAX_RETURN_BLOCKS of these."""
        self.return_blocks += 1
        self.measurements["return_blocked_n"] = force
        if self.return_blocks > MAX_RETURN_BLOCKS:
            return self._end(BaseEvent.FAILURE.value, (
                f"the return to the initial pose met something at |F| {force:.1f} N > "
                f"{RETURN_FORCE_LIMIT_N} N, "
                f"{self.return_blocks} times (after {self.twist_moves} twists)"), tick)
        pos = np.asarray(tick.arm.ee_pose[:3], dtype=float)
        self._lift_to = pos - self.home_rot[:, 2] * RETURN_LIFT_M  # hand z points at the cap
        self._enter("lift", tick)
        return Commands(twist=(0.0,) * 6, hand=_hand_cmd("aperture", aperture=1.0))

    def _phase_lift(self, tick: Tick) -> Commands:
        """Back off to :attr:`_lift_to` (along the cap axis, away) while the hand opens, then return."""
        e = float(np.linalg.norm(self._lift_to - np.asarray(tick.arm.ee_pose[:3])))
        opened = abs(tick.hand.aperture - 1.0) < APERTURE_TOL
        if (e < POSE_TOL_M and opened) or self._in_phase_s(tick) > HAND_WAIT_S:
            self._enter("return", tick)
            return Commands(twist=(0.0,) * 6)
        return self._servo(tick, self._lift_to, self.home_rot)


class UnscrewBarrett(_Unscrew):
    """Unscrew with the Barrett-like hand (right arm): F1 and F2 opposed in the pinch."""
    implementation = "unscrew_barrett"
    hand_kinds = ("barrett",)


class UnscrewSdh2(_Unscrew):
    """Unscrew with the SDH2-like hand (left arm): F1 and F3 opposed in the pinch."""
    implementation = "unscrew_sdh2"
    hand_kinds = ("sdh2",)


PRIMITIVES = (UnscrewBarrett, UnscrewSdh2)
