"""Explore, place, release and slide (Sec. 3.3.3-3.3.5 and Table 3.1 of the chapter).

Each is one embodiment-independent class: the hands differ in fingers and preshapes, which
these primitives read from the tick (fingertip forces by name) and the :class:`Embodiment`,
never from the sim.  All of them optionally start with an *approach phase*: when the common
``approach`` pose is given they first servo the hand there with a Cartesian twist
(:data:`APPROACH_SPEED_M_S`), wait for the arm to settle, then run their own control law.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from common.geometry import quat_to_rot, rotation_error
from common.messages import HandCommand
from services.executor.conditions import Condition, Measure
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

#: Speed of the approach phase, m/s and rad/s: fast enough for tests, slow enough to stay smooth.
APPROACH_SPEED_M_S = 0.1
APPROACH_ANGULAR_RAD_S = 0.5
#: Position gain of the approach servo, 1/s.
APPROACH_GAIN = 4.0
#: The approach pose is reached within these.
APPROACH_TOL_M = 1e-3
APPROACH_TOL_RAD = 0.01
#: Largest change of the commanded linear velocity, m/s^2: a step in velocity jerks the hand, and its
#: inertia reads on the wrist sensor like a contact (0.03 m/s in one tick: 3 N on the SDH2).
#: Stops are not limited: a zero twist goes out at once.
MAX_ACCEL_M_S2 = 0.5
#: Sim seconds of stillness after the approach (and before a tare): the wrist reading settles.
SETTLE_S = 0.1
#: The arm counts as stopped below this joint speed norm, rad/s.
STOPPED_QD_RAD_S = 1e-3
#: Ticks the arm must stay below :data:`STOPPED_QD_RAD_S` to count as stopped.
STOPPED_TICKS = 10

BASE_EVENTS = tuple(e.value for e in BaseEvent)


# ------------------------------------------------------------------ geometry


def unit(v, name: str) -> np.ndarray:
    """``v`` (3,) normalised; raises ParamError naming ``name`` when it is (almost) zero."""
    a = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(a))
    if a.shape != (3,) or n < 1e-6:
        raise ParamError(f"{name} = {list(v)!r}: need a non-zero 3-vector")
    return a / n


def clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v if n <= limit or n == 0.0 else v * (limit / n)


def twist(linear, angular=(0.0, 0.0, 0.0)) -> tuple[float, ...]:
    return tuple(float(x) for x in (*linear, *angular))


def position(tick: Tick) -> np.ndarray:
    return np.array(tick.arm.ee_pose[:3])


def joint_speed(tick: Tick) -> float:
    return float(np.linalg.norm(tick.arm.qd))


# ------------------------------------------------------------------ the shared skeleton


def check_pose(pose, name: str = "approach") -> None:
    """Raise ParamError unless ``pose`` is (x, y, z, qw, qx, qy, qz) with a unit quaternion."""
    if len(pose) != 7:
        raise ParamError(f"{name} = {list(pose)!r}: expected 7 values (x, y, z, qw, qx, qy, qz)")
    norm = float(np.linalg.norm(pose[3:]))
    if abs(norm - 1.0) > 1e-3:
        raise ParamError(f"{name} = {list(pose)!r}: the quaternion's norm is {norm:.4f}, not 1")


def check_vector(v, name: str) -> None:
    """Raise ParamError when a direction or normal is (almost) zero."""
    unit(v, name)


class ServoPrimitive(Primitive):
    """A primitive with an optional approach phase, then a settle (and tare) before its own law.

    Subclasses implement :meth:`start` (the first commands of their law, e.g. a preshape) and
    :meth:`step` (one tick of their law); ``tare_at_start`` says whether the wrist is re-zeroed
    once the hand is still, so that a held object's weight is not taken for a contact.
    """

    tare_at_start = True

    def __init__(self, params, common, embodiment):
        if common.approach is not None:
            check_pose(common.approach)
        super().__init__(params, common, embodiment)

    def initialise(self, tick: Tick) -> Commands:
        self.phase = "approach" if self.common.approach is not None else "settle"
        self._settle_left = int(math.ceil(SETTLE_S / self.embodiment.period_s))
        self._still = 0
        self.start_tick = tick
        return STOP

    def update(self, tick: Tick) -> Commands | Outcome:
        result = self._update(tick)
        if isinstance(result, Commands) and result.twist is not None:
            result = dataclasses.replace(result, twist=self._limit_accel(result.twist, result.twist_frame))
        return result

    def _limit_accel(self, cmd: tuple[float, ...], frame: str) -> tuple[float, ...]:
        v = np.array(cmd[:3])
        last = getattr(self, "_last_v", np.zeros(3))
        if not v.any() or frame != getattr(self, "_last_frame", frame):
            self._last_v, self._last_frame = v, frame
            return cmd
        v = last + clip_norm(v - last, MAX_ACCEL_M_S2 * self.embodiment.period_s)
        self._last_v, self._last_frame = v, frame
        return (*v.tolist(), *cmd[3:])

    def _update(self, tick: Tick) -> Commands | Outcome:
        if self.phase == "approach":
            cmd = self._approach(tick)
            if cmd is not None:
                return cmd
            self.measurements.pop("approach_error_m", None)
            self.phase = "settle"
        if self.phase == "settle":
            self._settle_left -= 1
            if self._settle_left > 0:
                return STOP
            self.phase = "start"
            self.origin = position(tick)
            first = self.start(tick)
            return dataclasses.replace(first, tare=self.tare_at_start and self.params_tare())
        return self.step(tick)

    def params_tare(self) -> bool:
        return bool(getattr(self.params, "tare", True))

    def _approach(self, tick: Tick) -> Commands | None:
        """The twist that servoes to the approach pose, or None once it is reached."""
        target = self.common.approach
        dp = np.array(target[:3]) - position(tick)
        dr = rotation_error(quat_to_rot(target[3:]), quat_to_rot(tick.arm.ee_pose[3:]))
        self.measurements["approach_error_m"] = float(np.linalg.norm(dp))
        if np.linalg.norm(dp) < APPROACH_TOL_M and np.linalg.norm(dr) < APPROACH_TOL_RAD:
            return None
        v = clip_norm(APPROACH_GAIN * dp, APPROACH_SPEED_M_S)
        w = clip_norm(APPROACH_GAIN * dr, APPROACH_ANGULAR_RAD_S)
        return Commands(twist=twist(v, w))

    def stopped(self, tick: Tick) -> bool:
        """True once the arm has been still for :data:`STOPPED_TICKS` ticks in a row."""
        self._still = self._still + 1 if joint_speed(tick) < STOPPED_QD_RAD_S else 0
        return self._still >= STOPPED_TICKS

    def start(self, tick: Tick) -> Commands:
        return STOP

    def step(self, tick: Tick) -> Commands | Outcome:
        raise NotImplementedError


def _hand_cmd(mode: str, **kw) -> HandCommand:
    return HandCommand(stamp_ns=0, tick=0, mode=mode, **kw)


# ------------------------------------------------------------------ explore


@dataclasses.dataclass(frozen=True)
class ExploreParams:
    direction: tuple[float, ...] = param(
        (0.0, 0.0, -1.0), length=3, lo=-1.0, hi=1.0, unit="unit vector",
        doc="DIRECTION: where to move the hand (normalised), in the frame of `frame`")
    frame: str = param("base", choices=("base", "hand"), doc="frame of `direction`")
    force_threshold_n: float = param(
        3.0, unit="N", lo=0.2, hi=50.0,
        doc="CONTACT_THRESHOLD on the wrist force norm; the chapter gives no default: 3 N is three times "
            "the simulated sensor's transients at 10 mm/s, well under what moves a light object")
    tactile_threshold_n: float = param(
        0.5, unit="N", lo=0.01, hi=50.0, doc="a fingertip pad force above this is a tactile contact")
    velocity_m_s: float = param(0.01, unit="m/s", lo=0.0005, hi=0.1, doc="speed along `direction`")
    max_distance_m: float = param(0.3, unit="m", lo=0.001, hi=2.0, doc="MAX_DISTANCE before `no_contact`")
    tare: bool = param(True, doc="re-zero the wrist wrench before moving")
    tactile_from_start: bool = param(
        False, doc="count a pad's force from its reading at the start, as `tare` does the wrist's: a finger "
                   "already pressed when a move away begins is no contact (a back-off out of a failed grasp "
                   "with F2 reading 94 N stopped where it began, Dec. 21)")

    def validate(self) -> None:
        check_vector(self.direction, "direction")


class Explore(ServoPrimitive):
    """Move the hand along DIRECTION until a contact: wrist force or a fingertip (Table 3.1).

    Events: ``contact`` (outputs ``contact_pose``: the hand pose at detection, base frame;
    ``sensor``: ``"wrist"`` or ``"tactile:<finger>"``; ``contact_point``: the pad's contact
    centroid in the base frame for a tactile contact, else the hand position), ``no_contact``
    after MAX_DISTANCE (outputs ``end_pose``).  Both also output ``start_position`` (3,): where the move
    began (a plan's back-off out of a failed grasp: where that grasp was).  Starts from where the hand is,
    or from the common ``approach`` pose, which it moves to itself.  The arm is stopped by ``terminate``.
    """

    name = "explore"
    implementation = "explore_guarded_twist"
    Params = ExploreParams
    events = (*BASE_EVENTS, "contact", "no_contact")
    requires = ("arm_velocity", "wrist_ft", "tactile")

    def start(self, tick: Tick) -> Commands:
        p = self.params
        self.direction = unit(p.direction, "direction")
        self.wrist = Measure.FORCE_NORM >= p.force_threshold_n
        self.touch = {f: Measure.finger_force(f) >= p.tactile_threshold_n + self._pressed(tick, f)
                      for f in self.embodiment.fingers}
        self.phase = "moving"
        return self._move()

    def _pressed(self, tick: Tick, finger: str) -> float:
        """The pad force (N) a tactile contact is counted from: its reading now with
        ``tactile_from_start``, else 0."""
        return Measure.finger_force(finger)(tick) if self.params.tactile_from_start else 0.0

    def _move(self) -> Commands:
        v = self.direction * self.params.velocity_m_s
        return Commands(twist=twist(v), twist_frame=self.params.frame)

    def step(self, tick: Tick) -> Commands | Outcome:
        travelled = float(np.linalg.norm(position(tick) - self.origin))
        self.measurements.update({"force_norm_n": Measure.FORCE_NORM(tick), "distance_m": travelled})
        sensor, cond = self._triggered(tick)
        if cond is not None:
            return self._contact(tick, sensor, cond, travelled)
        if travelled >= self.params.max_distance_m:
            return Outcome("no_contact", f"no contact within {self.params.max_distance_m} m",
                           measurements={"distance_m": travelled, "force_norm_n": Measure.FORCE_NORM(tick)},
                           outputs={"end_pose": tuple(tick.arm.ee_pose), "start_position": self._start()})
        return self._move()

    def _triggered(self, tick: Tick) -> tuple[str, Condition | None]:
        if self.wrist.evaluate(tick):
            return "wrist", self.wrist
        for finger, cond in self.touch.items():
            if cond.evaluate(tick):
                return f"tactile:{finger}", cond
        return "", None

    def _contact(self, tick: Tick, sensor: str, cond: Condition, travelled: float) -> Outcome:
        point = position(tick)
        if sensor.startswith("tactile:") and tick.hand is not None:
            finger = next(f for f in tick.hand.fingers if f.name == sensor.split(":", 1)[1])
            rot = quat_to_rot(tick.arm.ee_pose[3:])
            point = point + rot @ np.array(finger.centroid)
        return Outcome("contact", f"{sensor}: {cond}",
                       measurements={**cond.values(tick), "distance_m": travelled},
                       outputs={"contact_pose": tuple(tick.arm.ee_pose), "sensor": sensor,
                                "contact_point": tuple(point.tolist()), "start_position": self._start()})

    def _start(self) -> tuple[float, ...]:
        return tuple(float(v) for v in self.origin)


# ------------------------------------------------------------------ place


def _normal_doc(what: str) -> str:
    return f"SURFACE_NORMAL of the supporting surface, base frame (normalised): {what}"


@dataclasses.dataclass(frozen=True)
class PlaceParams:
    force_threshold_n: float = param(5.0, unit="N", lo=0.2, hi=50.0,
                                     doc="FORCE_THRESHOLD on the wrist force norm: the surface is reached")
    surface_normal: tuple[float, ...] = param((0.0, 0.0, 1.0), length=3, lo=-1.0, hi=1.0, unit="unit vector",
                                              doc=_normal_doc("the hand moves along its opposite"))
    velocity_m_s: float = param(0.005, unit="m/s", lo=0.0005, hi=0.05, doc="VELOCITY towards the surface")
    max_distance_m: float = param(0.3, unit="m", lo=0.001, hi=2.0,
                                  doc="give up (`failure`) after this travel without a contact")
    tare: bool = param(True, doc="re-zero the wrist before moving, so a held object's weight is no contact")

    def validate(self) -> None:
        check_vector(self.surface_normal, "surface_normal")


class Place(ServoPrimitive):
    """Move (a held object) towards a supporting surface until the contact force (Eq. 3.4).

    v = -n * VELOCITY while ||F|| < FORCE_THRESHOLD, then 0; ``success`` once the arm has stopped
    (outputs ``contact_pose``: the hand pose at detection).  Starts where the hand is, or from
    the ``approach`` pose, which it moves to itself; the wrist is tared there (hold the object first).
    """

    name = "place"
    implementation = "place_force_guarded"
    Params = PlaceParams
    events = BASE_EVENTS
    requires = ("arm_velocity", "wrist_ft")

    def start(self, tick: Tick) -> Commands:
        self.normal = unit(self.params.surface_normal, "surface_normal")
        self.contact = Measure.FORCE_NORM >= self.params.force_threshold_n
        self.phase = "moving"
        self.peak = 0.0
        self.hit: Tick | None = None
        return Commands(twist=twist(-self.normal * self.params.velocity_m_s))

    def step(self, tick: Tick) -> Commands | Outcome:
        force = Measure.FORCE_NORM(tick)
        self.peak = max(self.peak, force)
        travelled = float(np.linalg.norm(position(tick) - self.origin))
        self.measurements.update({"force_norm_n": force, "distance_m": travelled})
        if self.hit is None and self.contact.evaluate(tick):
            self.hit, self.phase = tick, "stopping"
        if self.hit is None:
            if travelled >= self.params.max_distance_m:
                return Outcome(BaseEvent.FAILURE.value, f"no surface within {self.params.max_distance_m} m",
                               measurements={"distance_m": travelled, "force_norm_n": force})
            return Commands(twist=twist(-self.normal * self.params.velocity_m_s))
        if self.stopped(tick):
            return Outcome(BaseEvent.SUCCESS.value, f"placed: {self.contact}",
                           measurements={"force_at_contact_n": Measure.FORCE_NORM(self.hit),
                                         "force_norm_n": force, "peak_force_n": self.peak,
                                         "distance_m": travelled},
                           outputs={"contact_pose": tuple(self.hit.arm.ee_pose)})
        return STOP


# ------------------------------------------------------------------ release


@dataclasses.dataclass(frozen=True)
class ReleaseParams:
    hand_target_position: float = param(1.0, lo=0.0, hi=1.0,
                                        doc="HAND_TARGET_POSITION: aperture that ends the release "
                                            "(0 closed, 1 open)")
    force_threshold_n: float = param(5.0, unit="N", lo=0.2, hi=50.0,
                                     doc="FORCE_THRESHOLD: -Fz (hand frame) above this = the fingers push on "
                                         "the surface")
    surface_normal: tuple[float, ...] = param((0.0, 0.0, 1.0), length=3, lo=-1.0, hi=1.0, unit="unit vector",
                                              doc=_normal_doc("the hand backs off along it"))
    velocity_m_s: float = param(0.001, unit="m/s", lo=0.0001, hi=0.05,
                                doc="VELOCITY of the back-off along the normal")
    opening_rate_per_s: float = param(0.5, unit="1/s", lo=0.01, hi=5.0,
                                      doc="how fast the aperture reference ramps to the target (smoothly)")
    aperture_tol: float = param(0.02, lo=0.001, hi=0.5,
                                doc="the hand counts as open within this of the target aperture")

    def validate(self) -> None:
        check_vector(self.surface_normal, "surface_normal")


class Release(ServoPrimitive):
    """Open the hand smoothly, backing off along the normal only while the fingers push (Eq. 3.5).

    v = -v_z (back along SURFACE_NORMAL at VELOCITY) while Fz < -FORCE_THRESHOLD, else 0;
    ``success`` when the aperture reaches HAND_TARGET_POSITION and the arm is still.  The wrist
    is not re-zeroed: the zero of the grasp that preceded it (e.g. place's tare) stays.
    """

    name = "release"
    implementation = "release_force_backoff"
    Params = ReleaseParams
    events = BASE_EVENTS
    requires = ("arm_velocity", "wrist_ft", "hand_position")
    tare_at_start = False

    def start(self, tick: Tick) -> Commands:
        self.normal = unit(self.params.surface_normal, "surface_normal")
        self.pushing = Measure.FORCE_Z < -self.params.force_threshold_n
        self.reference = tick.hand.aperture if tick.hand is not None else 0.0
        self.backed_off_m = 0.0
        self.phase = "opening"
        return Commands(twist=(0.0,) * 6, hand=self._open_step())

    def _open_step(self) -> HandCommand | None:
        """The next aperture reference of the ramp, or None when it is already at the target."""
        target = self.params.hand_target_position
        if self.reference == target:
            return None
        step = self.params.opening_rate_per_s * self.embodiment.period_s
        self.reference = min(target, self.reference + step) if target > self.reference \
            else max(target, self.reference - step)
        return _hand_cmd("aperture", aperture=self.reference)

    def step(self, tick: Tick) -> Commands | Outcome:
        aperture = tick.hand.aperture if tick.hand is not None else 0.0
        fz = Measure.FORCE_Z(tick)
        self.measurements.update({"aperture": aperture, "fz_n": fz})
        if self.pushing.evaluate(tick):
            self.phase = "backing_off"
            v = self.normal * self.params.velocity_m_s
            self.backed_off_m += self.params.velocity_m_s * self.embodiment.period_s
        else:
            self.phase = "opening"
            v = np.zeros(3)
        hand_cmd = self._open_step()
        if abs(aperture - self.params.hand_target_position) <= self.params.aperture_tol and \
                not v.any() and self.stopped(tick):
            return Outcome(BaseEvent.SUCCESS.value, f"hand open at {aperture:.3f}",
                           measurements={"aperture": aperture, "fz_n": fz,
                                         "backed_off_m": self.backed_off_m})
        return Commands(twist=twist(v), hand=hand_cmd)


# ------------------------------------------------------------------ slide


@dataclasses.dataclass(frozen=True)
class SlideParams:
    target_position: tuple[float, ...] | None = param(
        None, length=3, lo=-5.0, hi=5.0, unit="m",
        doc="target position of the hand, base frame (required); only its part in the surface plane is "
            "servoed, the normal part is left to the force law")
    upper_force_threshold_n: float = param(9.0, unit="N", lo=0.5, hi=50.0,
                                           doc="UPPER_FORCE_THRESHOLD: above it the hand eases off")
    lower_force_threshold_n: float = param(5.0, unit="N", lo=0.1, hi=50.0,
                                           doc="LOWER_FORCE_THRESHOLD: below it the hand presses harder")
    surface_normal: tuple[float, ...] = param((0.0, 0.0, 1.0), length=3, lo=-1.0, hi=1.0, unit="unit vector",
                                              doc=_normal_doc("the object is pushed along its opposite"))
    target_velocity_m_s: float = param(0.005, unit="m/s", lo=0.0005, hi=0.05,
                                       doc="TARGET_VELOCITY: speed towards the target in the surface plane")
    contact_velocity_m_s: float = param(0.005, unit="m/s", lo=0.0005, hi=0.05,
                                        doc="CONTACT_VELOCITY: speed along the normal to press or ease off")
    position_tol_m: float = param(0.002, unit="m", lo=0.0002, hi=0.05,
                                  doc="the target counts as reached within this (in the surface plane)")
    preshape: str = param("hook", choices=("hook", "cylindrical", "spherical", "pinch"),
                          doc="hand preshape held while sliding (the chapter's: hook)")
    aperture: float = param(0.5, lo=0.0, hi=1.0, doc="aperture of the preshape")
    max_press_m: float = param(0.3, unit="m", lo=0.001, hi=2.0,
                               doc="give up (`failure`) when no contact within this travel along -normal")
    tare: bool = param(True, doc="re-zero the wrist before pressing")

    def validate(self) -> None:
        if self.target_position is None:
            raise ParamError("slide: target_position is required (x, y, z in m, base frame)")
        check_vector(self.surface_normal, "surface_normal")
        if self.lower_force_threshold_n >= self.upper_force_threshold_n:
            raise ParamError(f"slide: lower_force_threshold_n = {self.lower_force_threshold_n} N must be "
                             f"below upper_force_threshold_n = {self.upper_force_threshold_n} N")


#: Sim seconds given to the hand to take the preshape before pressing.
PRESHAPE_S = 0.6
#: Where in the force band (0 LOWER .. 1 UPPER) a press or an easing-off of the slide ends.
SLIDE_REENTRY = 0.5


class Slide(ServoPrimitive):
    """Press an object on its supporting surface and slide it to a target (Eq. 3.6), hook preshape.

    With F_n the wrist force along SURFACE_NORMAL: in (LOWER, UPPER) move towards the target in the
    surface plane at TARGET_VELOCITY; at or below LOWER press along -n at CONTACT_VELOCITY; at or
    above UPPER ease off along +n.  A press or an easing-off, once started, goes on to the middle of
    the band (:data:`SLIDE_REENTRY`) before the hand moves on: stopping right at the threshold it
    crossed leaves F_n resting on that threshold, about half of the samples outside the band,
    whenever the press does not overshoot.  Measured on the wood block at CONTACT_VELOCITY 5 mm/s:
    the Barrett's straight finger (29 N/mm) overshoots LOWER to about 8 N and stays in the band by
    luck; the SDH2's thumb (16 N/mm, leaning back 20 deg in the hook preshape) stops within 0.2 N
    of LOWER and its drag while sliding bends it back, unloading it further.  ``success`` when the
    hand is within ``position_tol_m`` of the target in the surface plane (measurements: the share
    of in-band samples while sliding).
    """

    name = "slide"
    implementation = "slide_force_band"
    Params = SlideParams
    #: the parallel gripper has no hook: its slide (same law, pinch closed) is primitives/gripper.py's
    hand_kinds = ("barrett", "sdh2")
    events = BASE_EVENTS
    requires = ("arm_velocity", "wrist_ft", "hand_preshape")

    def start(self, tick: Tick) -> Commands:
        p = self.params
        self.normal = unit(p.surface_normal, "surface_normal")
        self.fn = Measure.normal_force(self.normal)
        self.in_band = (self.fn > p.lower_force_threshold_n) & (self.fn < p.upper_force_threshold_n)
        self.target = np.array(p.target_position)
        self._preshape_left = int(math.ceil(PRESHAPE_S / self.embodiment.period_s))
        self.samples = self.band_samples = 0
        self.touched = False
        self.reentry_n = p.lower_force_threshold_n + SLIDE_REENTRY * (
            p.upper_force_threshold_n - p.lower_force_threshold_n)
        self.correcting = 0.0  # -1 pressing (along -n), +1 easing off, 0 sliding
        self.phase = "preshape"
        return Commands(twist=(0.0,) * 6,
                        hand=_hand_cmd("preshape", preshape=p.preshape, aperture=p.aperture))

    def _planar_error(self, tick: Tick) -> np.ndarray:
        d = self.target - position(tick)
        return d - self.normal * float(d @ self.normal)

    def step(self, tick: Tick) -> Commands | Outcome:
        p = self.params
        if self.phase == "preshape":
            self._preshape_left -= 1
            if self._preshape_left > 0:
                return STOP
            self.phase = "pressing"
        fn = self.fn(tick)
        err = self._planar_error(tick)
        self.measurements.update({"normal_force_n": fn, "distance_to_target_m": float(np.linalg.norm(err))})
        if self.touched:
            self.samples += 1
            self.band_samples += int(self.in_band.evaluate(tick))
            self.measurements["in_band_ratio"] = self.band_samples / self.samples
        if self.touched and np.linalg.norm(err) <= p.position_tol_m:
            return Outcome(BaseEvent.SUCCESS.value, "at the target",
                           measurements={**self.measurements, "samples": float(self.samples)},
                           outputs={"end_pose": tuple(tick.arm.ee_pose)})
        if not self.touched and float(np.linalg.norm(position(tick) - self.origin)) > p.max_press_m:
            return Outcome(BaseEvent.FAILURE.value,
                           f"no contact within {p.max_press_m} m along -surface_normal",
                           measurements=dict(self.measurements))
        return Commands(twist=twist(self._law(tick, fn, err)))

    def _law(self, tick: Tick, fn: float, err: np.ndarray) -> np.ndarray:
        p = self.params
        if fn <= p.lower_force_threshold_n:
            self.correcting = -1.0
        elif fn >= p.upper_force_threshold_n:
            self.correcting = 1.0
        elif (self.correcting < 0 and fn >= self.reentry_n) or (self.correcting > 0 and fn <= self.reentry_n):
            self.correcting = 0.0
        if self.correcting == 0.0 and self.in_band.evaluate(tick):
            self.touched, self.phase = True, "sliding"
            return clip_norm(APPROACH_GAIN * err, p.target_velocity_m_s)
        self.phase = "sliding" if self.touched else "pressing"
        return self.normal * (self.correcting or -1.0) * p.contact_velocity_m_s


PRIMITIVES = (Explore, Place, Release, Slide)
