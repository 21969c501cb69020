"""The transport primitive (Sec. 3.3.2): move the hand to a target 6D pose, guarded by the wrist force.

On-line control is Eq. 3.3, ``v = n (x_target - x_current)`` while ``||F|| < FORCE_THRESHOLD``, else
0 and the event ``collision``.  The 6D error is the position error (m) and the rotation vector (rad)
from the current to the target orientation, both in the base frame; ``n`` is a gain (1/s) whose
result is scaled down, as a whole, into the VELOCITY_LIMITS (so the hand keeps its straight line),
then rate-limited by Ruckig (velocity interface, one step per tick) to the ACCELERATION_LIMITS (or,
where none is given, to a ceiling that keeps the hand's inertia under the force threshold), with a
braking bound so that it stops on the target.  OBSTACLES add a Khatib repulsion to the linear part
(never to the angular one: the hand keeps its orientation while avoiding).  WAYPOINTS are passed
through in order (within ``waypoint_tolerance_m``, without stopping), then the target.

Each leg (to the next waypoint or to the target) farther than PLANNING_DISTANCE_LIMIT (but the first
``online_legs``), or an on-line leg that stops making progress (a local minimum of the field), is handed
to the joint-space planner
(:mod:`services.executor.planning`: OMPL BKPIECE1 or RRT-Connect, collision-checked against the cell
model plus the declared obstacles) in a worker thread (``update`` never blocks: the arm is held with
zero twists meanwhile); the path is executed as a joint trajectory by the arm driver with the force
threshold still watched, and the on-line controller then finishes the leg within the tolerances.

Velocity and acceleration limits are Cartesian; a joint trajectory cannot be held to them, so with
limits set the distance rule is not applied (the constrained on-line controller runs, as in
Fig. 3.7a) and a local minimum then ends in ``failure``.  Nonzero limits with zeros on some axes fix
those axes (the chapter's mug: no rotation about the table plane axes): a target that needs motion
along a fixed axis ends in ``failure`` before moving.

Target: the ``target`` parameter when given, else the common approach vector (``approach``): the
primitive moves there itself, from wherever the hand is.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import math
import threading
from typing import Any

import numpy as np
import ruckig

from common.geometry import pose_parts, rotation_error
from services.arm.kinematics import ArmKinematics
from services.executor.planning import (
    JointPlanner,
    Plan,
    PlanningError,
    UnreachableError,
    joint_bounds_for_cartesian_limits,
    parse_obstacles,
)
from services.executor.primitive import (
    STOP,
    BaseEvent,
    Commands,
    Outcome,
    ParamError,
    Primitive,
    Tick,
    cell_model,
    param,
)
from services.executor.primitives.grasp import FINGER_LOST_MARGIN, MIN_CONTACTS, holding

COLLISION = "collision"
#: a carry (HOLDING) whose hand no longer holds the object
OBJECT_LOST = "object_lost"
#: Weight of the rotation error (rad) against the position error (m) in the progress measure (m/rad):
#: a hand-sized lever.
ROTATION_WEIGHT_M = 0.1
#: Jerk limit of the Ruckig filter = this x the acceleration limit (1/s).
JERK_PER_ACCEL = 10.0
#: Sim seconds the driver may take to show it took the trajectory before the primitive calls it refused
#: (its state in mode ``trajectory``).  The command reaches the driver over the bus while the lockstep
#: clock runs on: 25 ticks (0.1 s) were too few on a loaded machine (an `mp experiment` trial's transport
#: failed so, with no refusal from the driver, Dec. 2026).
TRAJECTORY_START_S = 1.0
#: Least distance (m) used in the repulsion, so that it stays finite inside an obstacle's clearance.
MIN_REPULSION_DISTANCE_M = 0.005
#: The twist aims at this share of a VELOCITY_LIMIT: the arm servo tracks a speed step with a few per
#: cent of overshoot (5.1 % measured on the left arm at 0.05 m/s), which the limit does not allow.
LIMIT_AIM = 0.97
#: Speeds kept under the arm driver's refusal levels (0.5 m/s, 1.5 rad/s) whatever the limits say.
DRIVER_LINEAR_M_S = 0.45
DRIVER_ANGULAR_RAD_S = 1.4


def _check_pose(name: str, value: tuple[float, ...] | None) -> None:
    """ParamError for a zero quaternion (make_params has checked the 7 values are finite numbers)."""
    if value is None:
        return
    if math.sqrt(sum(v * v for v in value[3:])) < 1e-6:
        raise ParamError(f"transport: {name} = {list(value)!r}: a zero quaternion")


@dataclasses.dataclass(frozen=True)
class TransportParams:
    """Parameters of transport (the chapter's names in lower case, with units)."""
    target: tuple[float, ...] | None = param(
        None, unit="m, quaternion wxyz", length=7,
        doc="target 6D pose of the hand frame in the base frame; None = the approach vector")
    force_threshold_n: float = param(15.0, unit="N", lo=0.1, hi=200.0,
                                     doc="FORCE_THRESHOLD: ||F|| at the wrist that ends it with 'collision'")
    velocity_limits: tuple[float, ...] = param(
        (0.0,) * 6, unit="m/s, rad/s", lo=0.0, hi=10.0, length=6,
        doc="VELOCITY_LIMITS per base axis (vx vy vz wx wy wz); all zero = none, else a zero fixes that axis")
    acceleration_limits: tuple[float, ...] = param(
        (0.0,) * 6, unit="m/s^2, rad/s^2", lo=0.0, hi=100.0, length=6,
        doc="ACCELERATION_LIMITS per base axis; all zero = none, else a zero fixes that axis")
    waypoints: tuple[tuple[float, ...], ...] = param(
        (), unit="m, quaternion wxyz", item_length=7,
        doc="WAYPOINTS: hand poses (x y z qw qx qy qz) passed through in order before the target")
    obstacles: tuple[Any, ...] = param(
        (), doc="OBSTACLES: {type: sphere, center, radius} | {type: box, center, half_size, quat?} | "
                "{type: points, points: [[x, y, z], ...], radius?}, base frame, m")
    planning_distance_limit_m: float = param(
        0.03, unit="m", lo=0.0, hi=10.0,
        doc="PLANNING_DISTANCE_LIMIT: a leg longer than this is planned in joint space")
    use_planner: bool = param(True, doc="False: on-line control only (a local minimum ends in failure)")
    online_legs: int = param(
        0, lo=0, hi=100,
        doc="the first this many legs run by the on-line controller whatever their length (a straight lift "
            "out of a box to a waypoint over the grasp: a planned joint path need not stay straight, nor "
            "does the planner model a held object); one caught in a local minimum is still planned")
    position_tolerance_m: float = param(0.005, unit="m", lo=1e-4, hi=0.1, doc="success: position error below")
    orientation_tolerance_rad: float = param(0.03, unit="rad", lo=1e-3, hi=1.0,
                                             doc="success: orientation error below")
    waypoint_tolerance_m: float = param(0.01, unit="m", lo=1e-3, hi=0.2,
                                        doc="a waypoint counts as passed within this position error")
    gain_1_s: float = param(2.0, unit="1/s", lo=0.05, hi=20.0, doc="n of Eq. 3.3, before the limits")
    max_linear_m_s: float = param(0.2, unit="m/s", lo=0.001, hi=0.45,
                                  doc="speed ceiling when no velocity limits are given (the driver refuses "
                                      "more than 0.5 m/s)")
    max_angular_rad_s: float = param(0.8, unit="rad/s", lo=0.001, hi=1.4,
                                     doc="angular speed ceiling when no velocity limits are given")
    max_linear_acc_m_s2: float = param(
        0.5, unit="m/s^2", lo=0.01, hi=20.0,
        doc="acceleration ceiling per linear axis where no acceleration limit is given: a step in the twist "
            "would make the wrist sensor feel the hand's inertia above FORCE_THRESHOLD and the arm's servo "
            "overshoot the velocity limits")
    max_angular_acc_rad_s2: float = param(2.0, unit="rad/s^2", lo=0.01, hi=100.0,
                                          doc="the same per angular axis")
    stall_time_s: float = param(2.0, unit="s", lo=0.1, hi=30.0,
                                doc="local minimum: the error fell less than stall_progress_m in this long")
    stall_progress_m: float = param(0.005, unit="m", lo=1e-4, hi=0.1,
                                    doc="progress needed per stall_time_s (a third of the error if less)")
    hand_radius_m: float = param(0.12, unit="m", lo=0.0, hi=0.5,
                                 doc="the hand (and a held object) as a sphere of this radius, for the field")
    hand_center_offset_m: float = param(0.05, unit="m", lo=-0.3, hi=0.3,
                                        doc="that sphere's centre along the hand's +z from the hand frame")
    influence_distance_m: float = param(0.04, unit="m", lo=0.005, hi=1.0,
                                        doc="Khatib's rho_0: obstacles farther than this do not repel")
    repulsion_gain: float = param(1e-5, unit="m^3/s", lo=0.0, hi=1.0,
                                  doc="Khatib's eta: v_rep = eta (1/rho - 1/rho_0) / rho^2 along the normal")
    planner_clearance_m: float = param(0.01, unit="m", lo=0.0, hi=0.2,
                                       doc="planned paths keep arm and hand this far from obstacles, table")
    planning_time_s: float = param(2.0, unit="s", lo=0.05, hi=60.0, doc="planner budget (wall clock)")
    max_plans: int = param(3, lo=1, hi=20, doc="plans per leg before failure")
    seed: int = param(0, lo=0, hi=2**31 - 1, doc="seed of the planner's sampling")
    holding: bool = param(False, doc="HOLDING: the hand carries an object: OBJECT_LOST ends the move when "
                                     "the hand has not held it (the grasp's judge: HOLD_MIN_CONTACTS fingers "
                                     "in contact, short of an empty close) for HOLD_LOST_S")
    hold_min_contacts: int = param(MIN_CONTACTS, lo=1, hi=3, doc="HOLD_MIN_CONTACTS: fingers that hold")
    hold_lost_s: float = param(0.3, unit="s", lo=0.0, hi=10.0,
                               doc="HOLD_LOST_S: a hold missing this long is lost (contacts flicker)")
    tare: bool = param(True, doc="re-zero the wrist at the start: a held object's weight and the grip's "
                                 "reaction are no collision, nor is their going away (a lift-off); "
                                 "FORCE_THRESHOLD then counts what new contacts add")

    def validate(self) -> None:
        _check_pose("target", self.target)
        for i, wp in enumerate(self.waypoints):
            _check_pose(f"waypoints[{i}]", wp)
        try:
            parse_obstacles(self.obstacles)
        except ValueError as e:
            raise ParamError(f"transport: {e}") from None


def _limits(values: tuple[float, ...]) -> np.ndarray | None:
    arr = np.asarray(values, dtype=float)
    return arr if np.any(arr > 0) else None


def _non_finite(tick: Tick) -> str:
    """The first ArmState field the primitive reads that holds a NaN or an infinity, or ''."""
    for field in ("ee_pose", "wrench", "q"):
        if not np.all(np.isfinite(np.asarray(getattr(tick.arm, field), dtype=float))):
            return field
    return ""


@dataclasses.dataclass
class _Leg:
    pos: np.ndarray
    rot: np.ndarray
    final: bool
    plans: int = 0
    best: float = math.inf  # least error of the on-line phase so far (m, rotation weighted)
    best_tick: int = 0


class Transport(Primitive):
    """Transport: Eq. 3.3 with limits, waypoints, obstacle field, and planning for long moves.

    Same on both hands (it drives the arm only): embodiment-independent apart from the hand's size,
    which ``hand_radius_m`` / ``hand_center_offset_m`` describe for the field.
    """

    name = "transport"
    implementation = "transport_cartesian_planned"
    Params = TransportParams
    events = (*(e.value for e in BaseEvent), COLLISION, OBJECT_LOST)
    requires = ("arm_velocity", "arm_trajectory", "wrist_ft")

    def initialise(self, tick: Tick) -> Commands:
        p = self.params
        self.phase = "online"
        self.obstacles = parse_obstacles(p.obstacles)
        self.vel_limits = _limits(p.velocity_limits)
        self.acc_limits = _limits(p.acceleration_limits)
        self.constrained = self.vel_limits is not None or self.acc_limits is not None
        target = p.target if p.target is not None else self.common.approach
        self._error: Outcome | None = None
        if target is None:
            self._error = Outcome(BaseEvent.FAILURE.value,
                                  "transport: no target (set 'target' or 'approach')")
            return STOP
        goals = [*p.waypoints, target]
        self.legs = [_Leg(*pose_parts(g), final=(i == len(goals) - 1)) for i, g in enumerate(goals)]
        self.leg = 0
        self._twist = np.zeros(6)
        self._acc = np.zeros(6)
        ceiling = np.array([p.max_linear_acc_m_s2] * 3 + [p.max_angular_acc_rad_s2] * 3)
        user = self.acc_limits if self.acc_limits is not None else np.zeros(6)
        self._acc_max = np.where(user > 0, user, ceiling)
        self._otg = ruckig.Ruckig(6, self.embodiment.period_s)
        self._planner: JointPlanner | None = None
        self._thread: threading.Thread | None = None
        self._plan_result: Plan | PlanningError | None = None
        self._cancel = threading.Event()
        self._traj_sent_ns = 0
        self._traj_seen = False
        self.measurements = {"plans": 0.0}
        self._held_ns = tick.stamp_ns  # last tick the hand held the object (HOLDING)
        self._error = self._check_fixed_axes(tick)
        if self._error is None:
            self._start_leg(tick)
        # the load the tare takes away (a held object's weight, a grip still pressing it on the table)
        self._load0 = np.array(tick.arm.wrench[:3], dtype=float) if p.tare else np.zeros(3)
        return dataclasses.replace(STOP, tare=p.tare)

    # ------------------------------------------------------------ helpers

    def _can_plan(self) -> bool:
        """A joint path keeps non-zero Cartesian limits (its joint bounds are chosen so), not a fixed axis."""
        return self.params.use_planner and not (self.constrained and self._fixed_axes().any())

    def _fixed_axes(self) -> np.ndarray:
        fixed = np.zeros(6, dtype=bool)
        for lim in (self.vel_limits, self.acc_limits):
            if lim is not None:
                fixed |= lim <= 0
        return fixed

    def _check_fixed_axes(self, tick: Tick) -> Outcome | None:
        """Failure when some leg needs motion along an axis the limits fix."""
        fixed = self._fixed_axes()
        if not fixed.any():
            return None
        pos, rot = pose_parts(tick.arm.ee_pose)
        tol = np.array([self.params.position_tolerance_m] * 3 + [self.params.orientation_tolerance_rad] * 3)
        for i, leg in enumerate(self.legs):
            err = np.concatenate([leg.pos - pos, rotation_error(leg.rot, rot)])
            bad = np.flatnonzero(fixed & (np.abs(err) > tol))
            if bad.size:
                axis = ("vx", "vy", "vz", "wx", "wy", "wz")[int(bad[0])]
                return Outcome(BaseEvent.FAILURE.value,
                               f"transport: goal {i} needs {err[bad[0]]:.4g} along {axis}, which the "
                               f"velocity/acceleration limits fix (a zero limit)",
                               measurements={"error": float(err[bad[0]]), "axis": float(bad[0])})
            pos, rot = leg.pos, leg.rot
        return None

    def _errors(self, tick: Tick, leg: _Leg) -> tuple[np.ndarray, float, float]:
        pos, rot = pose_parts(tick.arm.ee_pose)
        err = np.concatenate([leg.pos - pos, rotation_error(leg.rot, rot)])
        return err, float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))

    def _start_leg(self, tick: Tick) -> None:
        leg = self.legs[self.leg]
        _, dist, _ = self._errors(tick, leg)
        leg.best, leg.best_tick = math.inf, tick.tick
        # with Cartesian limits the on-line controller keeps them exactly: a planned path (bounded by
        # joint speeds that keep them, and so slower) only when it is caught in a local minimum
        far = dist > self.params.planning_distance_limit_m and not self.constrained \
            and self.leg >= self.params.online_legs
        if far and self._can_plan():
            self._start_planning(tick)
        else:
            self.phase = "online"

    def _contact_force(self, tick: Tick) -> float:
        """What a collision adds to the wrist force, N: the growth of the load's norm over the start's.

        After the tare the wrench reads the change since the start; a new contact makes the load larger,
        but a load that goes away (an object lifted off the table: the grip no longer presses it down,
        the table no longer holds its weight) changes the wrench as much while making it smaller, and is
        no collision.  A contact pushing against a load the hand already had is seen once it has undone
        that load and added the threshold.
        """
        load = np.asarray(tick.arm.wrench[:3], dtype=float) + self._load0
        return float(np.linalg.norm(load) - np.linalg.norm(self._load0))

    # ------------------------------------------------------------ the tick

    def update(self, tick: Tick) -> Commands | Outcome:
        if self._error is not None:
            return self._error
        bad = _non_finite(tick)
        if bad:
            return Outcome(BaseEvent.FAILURE.value, f"transport: ArmState.{bad} is not finite: arm stopped")
        force = self._contact_force(tick)
        self.measurements["force_n"] = force
        if force >= self.params.force_threshold_n:  # Eq. 3.3, second case
            limit = self.params.force_threshold_n
            return Outcome(COLLISION, f"transport: ||F|| = {force:.3g} N >= {limit} N",
                           measurements={"force_n": force, "leg": float(self.leg),
                                         "wrench_change_n": float(np.linalg.norm(tick.arm.wrench[:3]))},
                           outputs={"contact_pose": tick.arm.ee_pose, "wrench": tick.arm.wrench})
        lost = self._lost(tick)
        if lost is not None:
            return lost
        if self.phase == "planning":
            return self._planning_tick(tick)
        if self.phase == "executing":
            return self._executing_tick(tick)
        return self._online_tick(tick)

    def _lost(self, tick: Tick) -> Outcome | None:
        """HOLDING: OBJECT_LOST once the hand has not held the object for HOLD_LOST_S; else None."""
        p = self.params
        if not p.holding or tick.hand is None:
            return None
        if holding(tick.hand, FINGER_LOST_MARGIN, p.hold_min_contacts):
            self._held_ns = tick.stamp_ns
            return None
        gone_s = (tick.stamp_ns - self._held_ns) * 1e-9
        if gone_s < p.hold_lost_s:
            return None
        on = [f.name for f in tick.hand.fingers if f.in_contact]
        return Outcome(OBJECT_LOST, f"transport: the object is no longer held ({gone_s:.2f} s; fingers in "
                                    f"contact: {', '.join(on) or 'none'}, {p.hold_min_contacts} needed); "
                                    f"arm stopped", measurements={"leg": float(self.leg)},
                       outputs={"contact_pose": tick.arm.ee_pose})

    def _online_tick(self, tick: Tick) -> Commands | Outcome:
        p, leg = self.params, self.legs[self.leg]
        err, dist, angle = self._errors(tick, leg)
        self.measurements.update(position_error_m=dist, orientation_error_rad=angle, leg=float(self.leg))
        tol = p.position_tolerance_m if leg.final else p.waypoint_tolerance_m
        if dist < tol and angle < p.orientation_tolerance_rad:
            if leg.final:
                return Outcome(BaseEvent.SUCCESS.value, "transport: target reached",
                               measurements={"position_error_m": dist, "orientation_error_rad": angle},
                               outputs={"pose": tick.arm.ee_pose})
            self.leg += 1
            self._start_leg(tick)
            return self._twist_command() if self.phase == "online" else self._planning_tick(tick)
        stalled = self._stalled(tick, leg, dist + ROTATION_WEIGHT_M * angle)
        if stalled is not None:
            return stalled
        self._twist = self._command_velocity(tick, err)
        return self._twist_command()

    def _stalled(self, tick: Tick, leg: _Leg, error: float) -> Commands | Outcome | None:
        """A local minimum: the error has not come down by the progress needed for stall_time_s.

        (The net motion is no test: the field can make the hand oscillate around a minimum.)
        """
        p = self.params
        if error < leg.best - min(p.stall_progress_m, error / 3.0):
            leg.best, leg.best_tick = error, tick.tick
            return None
        if (tick.tick - leg.best_tick) * self.embodiment.period_s < p.stall_time_s:
            return None
        if not self._can_plan():
            why = "planner disabled" if not p.use_planner else "a zero limit fixes an axis: no plan keeps it"
            return Outcome(BaseEvent.FAILURE.value,
                           f"transport: local minimum, no progress for {p.stall_time_s} s ({why})",
                           measurements={"error": error, "leg": float(self.leg)})
        if leg.plans >= p.max_plans:
            return Outcome(BaseEvent.FAILURE.value,
                           f"transport: no progress for {p.stall_time_s} s after {leg.plans} plan(s)",
                           measurements={"error": error, "leg": float(self.leg)})
        self._start_planning(tick)
        return self._planning_tick(tick)

    def _command_velocity(self, tick: Tick, err: np.ndarray) -> np.ndarray:
        p = self.params
        v = p.gain_1_s * err
        v[:3] += self._repulsion(tick)
        v[self._fixed_axes()] = 0.0
        # braking bound: from v an axis stops within |err| at its acceleration limit
        brake = np.sqrt(2.0 * self._acc_max * np.abs(err))
        v = np.clip(v, -brake, brake)
        v *= self._scale(v)
        return self._ruckig_step(v)

    def _scale(self, v: np.ndarray) -> float:
        """The normalisation n: one factor for the whole twist, into the limits (keeps the direction)."""
        p, scale = self.params, 1.0
        if self.vel_limits is not None:
            for lim, vi in zip(self.vel_limits * LIMIT_AIM, v, strict=True):
                if lim > 0 and abs(vi) > lim:
                    scale = min(scale, lim / abs(vi))
        # the ceilings stand in for absent limits; with limits, only the driver's refusal level remains
        lin_max = p.max_linear_m_s if self.vel_limits is None else DRIVER_LINEAR_M_S
        ang_max = p.max_angular_rad_s if self.vel_limits is None else DRIVER_ANGULAR_RAD_S
        lin, ang = float(np.linalg.norm(v[:3])), float(np.linalg.norm(v[3:]))
        if lin * scale > lin_max:
            scale = lin_max / lin
        if ang * scale > ang_max:
            scale = ang_max / ang
        return scale

    def _ruckig_step(self, v: np.ndarray) -> np.ndarray:
        """One control period of Ruckig's velocity interface from the last command toward ``v``."""
        acc = self._acc_max
        inp = ruckig.InputParameter(6)
        inp.control_interface = ruckig.ControlInterface.Velocity
        inp.current_position = [0.0] * 6
        inp.current_velocity = self._twist.tolist()
        inp.current_acceleration = self._acc.tolist()
        inp.target_velocity = v.tolist()
        inp.target_acceleration = [0.0] * 6
        inp.max_acceleration = acc.tolist()
        inp.max_jerk = (JERK_PER_ACCEL * acc).tolist()
        out = ruckig.OutputParameter(6)
        result = self._otg.update(inp, out)
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            return np.zeros(6)
        self._acc = np.array(out.new_acceleration)
        return np.array(out.new_velocity)

    def _repulsion(self, tick: Tick) -> np.ndarray:
        """Khatib's repulsive velocity (3,) m/s on the hand sphere, summed over the obstacles."""
        p = self.params
        if not self.obstacles or p.repulsion_gain <= 0:
            return np.zeros(3)
        pos, rot = pose_parts(tick.arm.ee_pose)
        centre = pos + rot[:, 2] * p.hand_center_offset_m
        v = np.zeros(3)
        for ob in self.obstacles:
            d, normal = ob.distance(centre)
            rho = max(d - p.hand_radius_m, MIN_REPULSION_DISTANCE_M)
            if rho < p.influence_distance_m:
                v += p.repulsion_gain * (1.0 / rho - 1.0 / p.influence_distance_m) / (rho * rho) * normal
        return v

    def _twist_command(self) -> Commands:
        return Commands(twist=tuple(float(x) for x in self._twist))

    # ------------------------------------------------------------ planning

    def _start_planning(self, tick: Tick) -> None:
        p, leg = self.params, self.legs[self.leg]
        leg.plans += 1
        self.measurements["plans"] += 1.0
        self.phase = "planning"
        self._plan_result = None
        q = np.asarray(tick.arm.q, dtype=float)

        done: concurrent.futures.Future = concurrent.futures.Future()
        self.embodiment.queries.track(done)  # work off the tick: a lockstep executor holds the tick till done

        def work():
            try:
                if self._planner is None:
                    kin = ArmKinematics.from_cell(self.embodiment.side, cell_model(self.embodiment))
                    self._planner = JointPlanner(kin, self.obstacles, p.planner_clearance_m,
                                                 p.planning_time_s, p.seed, cancel=self._cancel)
                self._plan_result = self._planner.plan(q, leg.pos, leg.rot)
            except PlanningError as e:
                self._plan_result = e
            except Exception as e:  # noqa: BLE001 -- a worker that dies silently would hang the primitive
                self._plan_result = PlanningError(f"planner error: {e!r}")
            finally:
                done.set_result(None)

        self._thread = threading.Thread(target=work, name="transport-planner", daemon=True)
        self._thread.start()

    def _planning_tick(self, tick: Tick) -> Commands | Outcome:
        result = self._plan_result
        if result is None or np.any(self._twist != 0.0):
            # while the worker plans, come to rest at the acceleration limits: a sudden stop from speed
            # would make the wrist sensor feel the hand's inertia above the force threshold
            self._twist = self._ruckig_step(np.zeros(6))
            if np.max(np.abs(self._twist)) < 1e-6:
                self._twist, self._acc = np.zeros(6), np.zeros(6)
            return self._twist_command()
        if isinstance(result, PlanningError):
            # unreachable: 1 when the goal has no IK solution (a caller may try a nearer goal), 0 when no
            # path was found to a goal that has one
            return Outcome(BaseEvent.FAILURE.value, f"transport: planning failed: {result}",
                           measurements={"leg": float(self.leg), "plans": self.measurements["plans"],
                                         "unreachable": float(isinstance(result, UnreachableError))})
        self.measurements["plan_waypoints"] = float(len(result.waypoints))
        self.planner_backend = result.backend
        self.phase = "executing"
        self._traj_sent_ns, self._traj_seen = tick.stamp_ns, False
        return Commands(trajectory=result.waypoints, **self._trajectory_bounds(tick, result.waypoints))

    def _trajectory_bounds(self, tick: Tick, waypoints) -> dict[str, tuple[float, ...]]:
        """Joint bounds that keep the planned path within the Cartesian limits (none if there are none)."""
        if not self.constrained:
            return {}
        kin = self._planner.kin if self._planner is not None \
            else ArmKinematics.from_cell(self.embodiment.side, cell_model(self.embodiment))
        w_vel, w_acc = joint_bounds_for_cartesian_limits(kin, [tick.arm.q, *waypoints], self.vel_limits,
                                                         self.acc_limits)
        self.measurements["plan_joint_speed_rad_s"] = w_vel if math.isfinite(w_vel) else -1.0
        out = {}
        if math.isfinite(w_vel):
            out["trajectory_max_velocity"] = (w_vel,) * len(tick.arm.q)
        if math.isfinite(w_acc):
            out["trajectory_max_acceleration"] = (w_acc,) * len(tick.arm.q)
        return out

    def _executing_tick(self, tick: Tick) -> Commands | Outcome:
        if tick.arm.mode == "trajectory":
            self._traj_seen = True
            return Commands()  # the driver runs it; the force is watched in update()
        if not self._traj_seen:
            if (tick.stamp_ns - self._traj_sent_ns) * 1e-9 > TRAJECTORY_START_S:
                return Outcome(BaseEvent.FAILURE.value, "transport: the arm driver did not take the planned "
                                                        "trajectory (refused?)")
            return Commands()
        # the plan is done: the on-line controller finishes the leg to the tolerances
        self.phase = "online"
        leg = self.legs[self.leg]
        leg.best, leg.best_tick = math.inf, tick.tick
        return self._online_tick(tick)

    def terminate(self, tick: Tick | None, outcome: Outcome) -> Commands:
        """Stop the arm (a trajectory under way too) and abandon a planning under way."""
        self.phase = "done"
        cancel = getattr(self, "_cancel", None)
        if cancel is not None:
            cancel.set()
        return STOP


PRIMITIVES = (Transport,)
