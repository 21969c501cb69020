"""The arm driver's logic, free of any bus: hardware state in, arm state and hardware command out.

One :class:`ArmDriver` per arm.  Each control tick the service calls :meth:`ArmDriver.on_hw_state` with
the sim's :class:`ArmHwState` (-> the :class:`ArmState` to publish) and then :meth:`ArmDriver.command`
(-> the :class:`ArmHwCommand`).  Between ticks, commanders set the motion with :meth:`set_twist`,
:meth:`set_joint_velocity` or :meth:`set_trajectory`, and :meth:`tare` re-zeroes the wrist wrench.
Every public method is thread-safe (the service calls them from Zenoh's callback threads).

Time is the sim's: the watchdog and the trajectories run on ``stamp_ns`` of the hardware states, never
on the wall clock, so a lockstep run is deterministic.

Wrench convention (Eq. 3.2 and 3.5 of the chapter): ``ArmState.wrench`` is what the environment exerts
on the hand, in the hand frame, torque about the hand frame origin; the hand's own weight and the tare
removed.  Pressing the hand along its +z onto the table gives Fz < 0.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import threading

import numpy as np
import ruckig

from common import keys
from common.geometry import norm, rot_to_quat
from common.messages import (
    ArmHwCommand,
    ArmHwState,
    ArmState,
    DriverEvent,
    JointTrajectoryCommand,
    JointVelocityCommand,
    TareReply,
    TareRequest,
    TwistCommand,
)
from services.arm.kinematics import (
    LIMIT_MARGIN_RAD,
    N_JOINTS,
    ArmFrames,
    ArmKinematics,
    cross3,
)

NS = 1_000_000_000
MODES = ("idle", "twist", "joint_velocity", "trajectory")
TWIST_FRAMES = ("base", "hand")


@dataclasses.dataclass(frozen=True)
class DriverConfig:
    """Tunables of one arm driver.

    Attributes:
        max_linear_m_s: a twist whose linear speed is above this is refused (m/s).
        max_angular_rad_s: a twist whose angular speed is above this is refused (rad/s).
        joint_velocity_refuse_factor: a joint velocity above this many times the joint's limit is refused;
            below it, the vector is scaled down to the limits.
        watchdog_ns: a streaming command (twist, joint velocity) older than this, in sim time, is dropped.
        period_ns: control period assumed until two hardware states have shown the real one.
        trajectory_gain: position feedback gain on the trajectory reference (1/s).
        accel_per_velocity: default joint acceleration limit = this x the velocity limit (1/s).
        jerk_per_accel: default joint jerk limit = this x the acceleration limit (1/s).
        settle_tol_rad: a trajectory is done once every joint is this close to the last waypoint...
        settle_velocity_rad_s: ... and every joint moves slower than this (rad/s).
        settle_timeout_ns: after the timed end, at most this long (sim time) to settle.
    """
    max_linear_m_s: float = 0.5
    max_angular_rad_s: float = 1.5
    joint_velocity_refuse_factor: float = 1.5
    watchdog_ns: int = 50_000_000
    period_ns: int = 2_000_000
    trajectory_gain: float = 5.0
    accel_per_velocity: float = 3.0
    jerk_per_accel: float = 10.0
    settle_tol_rad: float = 1e-3
    settle_velocity_rad_s: float = 0.01
    settle_timeout_ns: int = 1_000_000_000


class Refused(ValueError):
    """A command the driver will not execute; the text names the field and the value."""


@dataclasses.dataclass
class _Trajectory:
    """A trajectory under way: waypoints (k, 7) rad, limits (7,) each, the current Ruckig segment."""
    waypoints: list[np.ndarray]
    max_velocity: np.ndarray
    max_acceleration: np.ndarray
    max_jerk: np.ndarray
    source: str
    index: int = 0
    segment: ruckig.Trajectory | None = None
    segment_start_ns: int = 0
    settle_start_ns: int | None = None


def _floats(values, n: int, field: str) -> np.ndarray:
    """``values`` as a finite (n,) array, or :class:`Refused` naming ``field``."""
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as e:
        raise Refused(f"{field}: not a list of numbers ({values!r})") from e
    if arr.shape != (n,):
        raise Refused(f"{field}: {arr.size} values, expected {n}")
    if not np.isfinite(arr).all():
        i = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise Refused(f"{field}[{i}] = {arr[i]}: not a finite number")
    return arr


class ArmDriver:
    """Logic of one arm driver.

    Args:
        kinematics: the arm's model (limits, Jacobian, hand load).
        config: tunables.
    """

    def __init__(self, kinematics: ArmKinematics, config: DriverConfig | None = None):
        self.kin = kinematics
        self.side = kinematics.side
        self.config = config or DriverConfig()
        self.source = keys.service("arm", self.side)
        self._lock = threading.RLock()
        self._events: list[DriverEvent] = []
        self._state: ArmHwState | None = None
        self._frames: ArmFrames | None = None
        self._period_ns = int(self.config.period_ns)
        self._wrench_raw = np.zeros(6)  # hand frame, weight removed, before the tare
        self._tare = np.zeros(6)
        self._mode = "idle"
        self._twist: tuple[np.ndarray, str] | None = None
        self._qd_ref: np.ndarray | None = None
        self._stream_ns: int | None = None  # sim time the streaming command was received at
        self._trajectory: _Trajectory | None = None
        self._qd_last = np.zeros(N_JOINTS)
        self._limited = False
        self._limited_joints: tuple[str, ...] = ()
        self._guard_n = 0.0  # the running twist's stop_force_n (N), 0 = none
        self._guard_tripped = False  # a guard stopped the arm: guarded twists dropped until an unguarded one
        self._last_tick: dict[str, int] = {}  # per command source: the tick of its newest command taken

    # ------------------------------------------------------------ introspection

    @property
    def mode(self) -> str:
        with self._lock:
            return self._mode

    @property
    def period_s(self) -> float:
        """Control period (s): the configured guess until two states have shown the sim's."""
        with self._lock:
            return self._period_ns / NS

    def pop_events(self) -> list[DriverEvent]:
        """The events raised since the last call, oldest first."""
        with self._lock:
            events, self._events = self._events, []
            return events

    def _now_ns(self) -> int:
        return self._state.stamp_ns if self._state is not None else 0

    def _event(self, kind: str, message: str) -> None:
        self._events.append(DriverEvent(stamp_ns=self._now_ns(), source=self.source, kind=kind,
                                        message=message))

    # ------------------------------------------------------------ state

    def _check_hw_state(self, st: ArmHwState) -> None:
        if st.side != self.side:
            raise ValueError(f"ArmHwState.side = {st.side!r}, this driver is the {self.side!r} arm")
        for field, n in (("q", N_JOINTS), ("qd", N_JOINTS), ("force", 3), ("torque", 3)):
            values = getattr(st, field)
            with contextlib.suppress(TypeError):  # not plain numbers: _floats decides, and names the fault
                if len(values) == n and all(map(math.isfinite, values)):
                    continue  # the common case, without numpy's calls
            try:
                _floats(values, n, f"ArmHwState.{field}")
            except Refused as e:
                raise ValueError(str(e)) from None

    def on_hw_state(self, st: ArmHwState) -> ArmState:
        """Take one hardware state; return the arm state to publish.

        Raises:
            ValueError: the state is for the other arm, has wrong lengths or non-finite values (the
                driver keeps its previous state).
        """
        self._check_hw_state(st)
        q = np.asarray(st.q, dtype=float)
        frames = self.kin.frames(q)
        wrench_raw = self._external_wrench(frames, np.asarray(st.force, float), np.asarray(st.torque, float))
        with self._lock:
            prev = self._state
            if prev is not None and st.tick > prev.tick and st.stamp_ns > prev.stamp_ns:
                self._period_ns = (st.stamp_ns - prev.stamp_ns) // (st.tick - prev.tick)
            if prev is not None and st.stamp_ns < prev.stamp_ns:
                self._last_tick.clear()  # a restarted sim counts its ticks from 0 again
            if prev is not None and st.stamp_ns < prev.stamp_ns and self._mode != "idle":
                # a restarted sim: every sim-time deadline of the motion is meaningless now
                self._state = st
                self._event("watchdog", f"sim time went back from {prev.stamp_ns} to {st.stamp_ns} ns: "
                                        f"{self._mode} stopped")
                self._hold()
            if self._stream_ns is None and self._mode in ("twist", "joint_velocity"):
                self._stream_ns = st.stamp_ns  # a command that came before the first state
            self._state, self._frames, self._wrench_raw = st, frames, wrench_raw
            wrench = wrench_raw - self._tare
            rot = frames.hand_rot
            wrench_base = np.concatenate([rot @ wrench[:3], rot @ wrench[3:]])
            self._check_guard(norm(wrench_base[:3]))
            pose = np.concatenate([frames.hand_pos, rot_to_quat(rot)])
            return ArmState(stamp_ns=st.stamp_ns, tick=st.tick, side=self.side, q=tuple(st.q),
                            qd=tuple(st.qd), ee_pose=tuple(pose.tolist()), wrench=tuple(wrench.tolist()),
                            wrench_base=tuple(wrench_base.tolist()), mode=self._mode, limited=self._limited)

    def _external_wrench(self, frames: ArmFrames, force: np.ndarray, torque: np.ndarray) -> np.ndarray:
        """What the environment exerts on the hand: (6,) hand frame, torque about the hand frame origin.

        ``force``/``torque`` are the raw reading, sensor frame: the load the hand puts on the sensor.  In
        equilibrium that load is the hand's weight plus whatever the environment pushes on the hand.
        """
        weight_f, weight_t = self.kin.hand_weight_wrench(frames)
        force_base = frames.ft_rot @ (force - weight_f)
        torque_base = frames.ft_rot @ (torque - weight_t)
        torque_base = torque_base + cross3(frames.ft_pos - frames.hand_pos, force_base)
        rot_t = frames.hand_rot.T
        return np.concatenate([rot_t @ force_base, rot_t @ torque_base])

    def _check_guard(self, force_n: float) -> None:
        """Stop a guarded twist whose force has reached its ``stop_force_n``."""
        if self._mode != "twist" or self._guard_n <= 0 or force_n < self._guard_n:
            return
        self._event("guard", f"wrist force {force_n:.3g} N reached the twist's stop_force_n "
                             f"{self._guard_n:.3g} N: arm stopped")
        self._hold()
        self._guard_tripped = True

    # ------------------------------------------------------------ commands

    def _hold(self) -> None:
        self._mode, self._twist, self._qd_ref = "idle", None, None
        self._trajectory, self._stream_ns = None, None
        self._guard_n = 0.0

    def refuse(self, message: str) -> None:
        """Report a refused command (``message`` names the field and value) and hold the arm."""
        with self._lock:
            self._hold()
            self._event("refused", message)

    def _stale(self, cmd) -> bool:
        """``cmd`` is older than a command its source sent before (by tick): a late one, e.g. a held
        tick's twist arriving after the barrier gave up on it and took the next tick's trajectory."""
        with self._lock:
            last = self._last_tick.get(cmd.source)
            if last is not None and cmd.tick < last:
                self._event("stale", f"{type(cmd).__name__} of tick {cmd.tick} from {cmd.source!r} came "
                                     f"after one of tick {last}: dropped")
                return True
            self._last_tick[cmd.source] = cmd.tick
            return False

    def _accept(self, cmd, build) -> bool:
        """Take ``cmd`` by ``build()``: False if it is stale (dropped) or refused (the arm holds).

        The stale check and the build run under one lock: Zenoh calls each key's subscriber on its own
        thread, so a twist checked before a newer trajectory could otherwise be built after it and
        replace it (the unscrew's stop twist over the carry's trajectory: the arm stood until the
        watchdog, twice in a full run).
        """
        with self._lock:
            if self._stale(cmd):
                return False
            try:
                build()
            except Refused as e:
                self.refuse(str(e))
                return False
            return True

    def _start_stream(self, mode: str) -> None:
        self._mode, self._trajectory = mode, None
        self._guard_tripped = False
        self._stream_ns = self._state.stamp_ns if self._state is not None else None

    def set_twist(self, cmd: TwistCommand) -> bool:
        """Stream a hand twist (base or hand frame).  Returns False (and reports ``refused``) if refused,
        or (``stale``) if its source sent a command of a later tick before."""

        def build():
            if cmd.frame not in TWIST_FRAMES:
                raise Refused(f"TwistCommand.frame = {cmd.frame!r}: not one of {list(TWIST_FRAMES)}")
            twist = _floats(cmd.twist, 6, "TwistCommand.twist")
            lin, ang = float(np.linalg.norm(twist[:3])), float(np.linalg.norm(twist[3:]))
            if lin > self.config.max_linear_m_s:
                raise Refused(f"TwistCommand.twist: linear speed {lin:.4g} m/s above the limit "
                              f"{self.config.max_linear_m_s} m/s (--max-linear-m-s)")
            if ang > self.config.max_angular_rad_s:
                raise Refused(f"TwistCommand.twist: angular speed {ang:.4g} rad/s above the limit "
                              f"{self.config.max_angular_rad_s} rad/s (--max-angular-rad-s)")
            guard = _floats([cmd.stop_force_n], 1, "TwistCommand.stop_force_n")[0]
            if guard < 0:
                raise Refused(f"TwistCommand.stop_force_n = {cmd.stop_force_n}: must be a finite number "
                              f">= 0 (N, 0 = no guard)")
            with self._lock:
                if guard > 0 and self._guard_tripped:
                    return  # the commander has not yet seen its guard stop the arm: stay stopped
                self._twist = (twist, cmd.frame)
                self._start_stream("twist")
                self._guard_n = guard

        return self._accept(cmd, build)

    def set_joint_velocity(self, cmd: JointVelocityCommand) -> bool:
        """Stream joint velocities.  Returns False (and reports ``refused``) if refused, or stale."""

        def build():
            qd = _floats(cmd.qd, N_JOINTS, "JointVelocityCommand.qd")
            ceiling = self.config.joint_velocity_refuse_factor * self.kin.velocity_limit
            over = np.flatnonzero(np.abs(qd) > ceiling)
            if over.size:
                i = int(over[0])
                raise Refused(f"JointVelocityCommand.qd[{i}] = {qd[i]:.4g} rad/s: above "
                              f"{self.config.joint_velocity_refuse_factor} x the {self.kin.joint_names[i]} "
                              f"limit {self.kin.velocity_limit[i]:.4g} rad/s")
            with self._lock:
                self._qd_ref = qd
                self._start_stream("joint_velocity")

        return self._accept(cmd, build)

    def _trajectory_limit(self, values, default: np.ndarray, field: str, cap: bool) -> np.ndarray:
        if len(values) == 0:
            return default.copy()
        arr = _floats(values, N_JOINTS, f"JointTrajectoryCommand.{field}")
        neg = np.flatnonzero(arr < 0)
        if neg.size:
            raise Refused(f"JointTrajectoryCommand.{field}[{neg[0]}] = {arr[neg[0]]}: "
                          f"must be >= 0 (0 = default)")
        out = np.where(arr > 0, arr, default)
        return np.minimum(out, default) if cap else out

    def set_trajectory(self, cmd: JointTrajectoryCommand) -> bool:
        """Follow joint waypoints, each reached at rest, timed by Ruckig.  False (``refused``) if refused.

        Waypoints must lie inside the joint range shrunk by the limit margin (the driver never moves a
        joint into the margin).  Velocity limits above the model's are capped to it.  False, too, if stale.
        """

        def build():
            if len(cmd.waypoints) == 0:
                raise Refused("JointTrajectoryCommand.waypoints: empty")
            lo, hi = self.kin.lower + LIMIT_MARGIN_RAD, self.kin.upper - LIMIT_MARGIN_RAD
            waypoints = []
            for k, wp in enumerate(cmd.waypoints):
                arr = _floats(wp, N_JOINTS, f"JointTrajectoryCommand.waypoints[{k}]")
                out = np.flatnonzero((arr < lo) | (arr > hi))
                if out.size:
                    i = int(out[0])
                    raise Refused(f"JointTrajectoryCommand.waypoints[{k}][{i}] = {arr[i]:.4g} rad: "
                                  f"outside the {self.kin.joint_names[i]} range "
                                  f"[{lo[i]:.4g}, {hi[i]:.4g}] rad (joint range less a "
                                  f"{LIMIT_MARGIN_RAD} rad margin)")
                waypoints.append(arr)
            vel_default = self.kin.velocity_limit
            acc_default = self.config.accel_per_velocity * vel_default
            vel = self._trajectory_limit(cmd.max_velocity, vel_default, "max_velocity", cap=True)
            acc = self._trajectory_limit(cmd.max_acceleration, acc_default, "max_acceleration", cap=False)
            jerk = self._trajectory_limit(cmd.max_jerk, self.config.jerk_per_accel * acc_default, "max_jerk",
                                          cap=False)
            with self._lock:
                self._hold()
                self._guard_tripped = False
                self._mode = "trajectory"
                self._trajectory = _Trajectory(waypoints, vel, acc, jerk, cmd.source)

        return self._accept(cmd, build)

    def tare(self, request: TareRequest | None = None) -> TareReply:
        """Take the current wrench as zero (``reset``: back to zero offset).  Not ok before any state."""
        request = request or TareRequest()
        with self._lock:
            if request.reset:
                self._tare = np.zeros(6)
                return TareReply(ok=True, offset=tuple(self._tare.tolist()))
            if self._state is None:
                return TareReply(ok=False, offset=tuple(self._tare.tolist()))
            self._tare = self._wrench_raw.copy()
            return TareReply(ok=True, offset=tuple(self._tare.tolist()))

    # ------------------------------------------------------------ the tick

    def command(self, tick: int) -> ArmHwCommand:
        """The joint velocity command for ``tick``, from the latest state and the current motion."""
        with self._lock:
            st = self._state
            if st is None:
                return ArmHwCommand(stamp_ns=0, tick=tick, side=self.side, qd=(0.0,) * N_JOINTS)
            self._watchdog(st.stamp_ns)
            q = np.asarray(st.q, dtype=float)
            dt = self._period_ns / NS
            request = self._request(q, dt)
            limited = request is not None and request.limited
            qd = request.qd if request is not None else np.zeros(N_JOINTS)
            joints = request.joints if request is not None else ()
            if joints and joints != self._limited_joints:
                self._event("limit", f"position limit margin reached by {', '.join(joints)}")
            self._limited, self._limited_joints, self._qd_last = limited, joints, qd
            return ArmHwCommand(stamp_ns=st.stamp_ns, tick=tick, side=self.side, qd=tuple(qd.tolist()))

    def _watchdog(self, now_ns: int) -> None:
        if self._mode not in ("twist", "joint_velocity") or self._stream_ns is None:
            return
        age = now_ns - self._stream_ns
        if age > self.config.watchdog_ns:
            self._event("watchdog", f"{self._mode} command {age / 1e6:.1f} ms old (sim time), over the "
                                    f"{self.config.watchdog_ns / 1e6:.0f} ms watchdog: arm stopped")
            self._hold()

    def _request(self, q: np.ndarray, dt: float):
        if self._mode == "twist":
            twist, frame = self._twist
            return self.kin.twist_to_joint_velocity(q, twist, dt, frame=frame, frames=self._frames)
        if self._mode == "joint_velocity":
            return self.kin.limit_joint_velocity(q, self._qd_ref, dt)
        if self._mode == "trajectory":
            qd = self._trajectory_velocity(q, dt)
            return self.kin.limit_joint_velocity(q, qd, dt) if qd is not None else None
        return None

    # ------------------------------------------------------------ trajectories

    def _plan_segment(self, traj: _Trajectory, q: np.ndarray, now_ns: int) -> bool:
        inp = ruckig.InputParameter(N_JOINTS)
        inp.current_position = q.tolist()
        inp.current_velocity = np.clip(self._qd_last, -traj.max_velocity, traj.max_velocity).tolist()
        inp.current_acceleration = [0.0] * N_JOINTS
        inp.target_position = traj.waypoints[traj.index].tolist()
        inp.target_velocity = [0.0] * N_JOINTS
        inp.target_acceleration = [0.0] * N_JOINTS
        inp.max_velocity = traj.max_velocity.tolist()
        inp.max_acceleration = traj.max_acceleration.tolist()
        inp.max_jerk = traj.max_jerk.tolist()
        # from rest, phase synchronisation keeps the path on the straight joint-space line to the waypoint
        inp.synchronization = ruckig.Synchronization.Phase
        segment = ruckig.Trajectory(N_JOINTS)
        result = ruckig.Ruckig(N_JOINTS, self._period_ns / NS).calculate(inp, segment)
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            self._event("refused", f"JointTrajectoryCommand.waypoints[{traj.index}]: Ruckig cannot time the "
                                   f"segment ({result}); arm stopped")
            self._hold()
            return False
        traj.segment, traj.segment_start_ns = segment, now_ns
        return True

    def _trajectory_velocity(self, q: np.ndarray, dt: float) -> np.ndarray | None:
        """Feed-forward of the Ruckig reference plus feedback on its position; None when done."""
        traj, now = self._trajectory, self._state.stamp_ns
        gain = self.config.trajectory_gain
        if traj.index < len(traj.waypoints):
            if traj.segment is None and not self._plan_segment(traj, q, now):
                return None
            t = (now - traj.segment_start_ns) / NS
            p_now = np.array(traj.segment.at_time(t)[0])
            p_next = np.array(traj.segment.at_time(t + dt)[0])
            if t + dt >= traj.segment.duration:
                traj.index, traj.segment = traj.index + 1, None
            return (p_next - p_now) / dt + gain * (p_now - q)
        goal = traj.waypoints[-1]
        error = goal - q
        if traj.settle_start_ns is None:
            traj.settle_start_ns = now
        worst = float(np.max(np.abs(error)))
        still = float(np.max(np.abs(self._state.qd))) <= self.config.settle_velocity_rad_s
        timed_out = now - traj.settle_start_ns > self.config.settle_timeout_ns
        if (worst <= self.config.settle_tol_rad and still) or timed_out:
            what = "reached" if not timed_out else "timed out settling at"
            self._event("trajectory_done", f"{what} waypoint {len(traj.waypoints) - 1} of "
                                           f"{len(traj.waypoints)}, max joint error {worst:.2e} rad")
            self._hold()
            return None
        return gain * error

