"""The hand driver's logic, with no bus: hardware state in, hand state and hardware command out.

Every finger is driven through one number, its closure reference ``r`` (0 open
.. 1 closed, see :mod:`services.hand.hands`), mapped onto the position
references of its closing actuators; the spread (Barrett) or rotation (SDH2)
actuator follows the preshape.  Per finger a small state machine (``phase``)
runs the command modes:

* ``hold``: ``r`` fixed (preshape, aperture, position, stop, refused commands); a
  preshape that turns the spread first opens the fingers, then turns the spread,
  then closes them to its aperture;
* ``velocity``: ``r`` integrated from a closing velocity;
* ``closing``: ``r`` ramps closed at ``close_speed`` until the finger touches or
  is blocked, then ``stopped`` (``close``) or ``squeeze`` (``force``);
* ``stopped``: ``r`` frozen just past the contact, a light touch;
* ``squeeze``: ``r`` integrates the fingertip force error, pushing the
  reference into the object until the pad presses ``force_n`` -- under an
  effort limit derived from the force and the finger's lever.

In every moving phase ``r`` may lead the measured closure by at most a bounded
amount, so that a finger stopped by an object never winds its reference up.

A finger's tactile reading covers all its pads: the SDH2 publishes each finger as one grid, its
fingertip rows then its proximal rows (:class:`services.hand.hands.Pad`), so ``force_n``, ``in_contact``
and ``centroid`` of its :class:`FingerState` count a contact on either phalanx.
"""

from __future__ import annotations

import collections
import dataclasses
import math

import mujoco
import numpy as np

from common import keys
from common.geometry import clip
from common.messages import DriverEvent, FingerState, HandCommand, HandHwCommand, HandHwState, HandState
from services.hand import hands
from services.hand.hands import HandLayout
from services.hand.tactile import TactileKinematics, centroid


def _clamp(x: float, lo: float, hi: float) -> float:
    """``float(np.clip(x, lo, hi))`` of a scalar, without numpy's call (run per finger and tick)."""
    return float(min(max(x, lo), hi))


MODES = ("preshape", "aperture", "position", "velocity", "close", "force", "stop")


@dataclasses.dataclass(frozen=True)
class DriverParams:
    """Tuning of the driver (closure is dimensionless 0..1, forces in N, times in s).

    Attributes:
        contact_threshold_n: pad force above which a finger is ``in_contact``.
        close_speed: closure rate of ``close`` / ``force`` before contact, 1/s.
        max_velocity: largest accepted ``velocity`` target magnitude, 1/s.
        max_force_n: largest accepted ``force_n``.
        max_lead: how far ``r`` may at least run ahead of the measured closure while
            moving (more if the servo's lag at the commanded speed needs it).
        touch_force_n: force ``close`` aims to keep on a touched object (light contact).
        block_window_s: window over which a finger that should close but moves
            less than ``block_motion`` counts as ``blocked`` (judged only once the
            intent to close is older than the window plus two servo time constants).
        block_motion: closure travel below which the finger is not moving.
        block_lead: ``r`` ahead of the closure by more than this = commanded to close.
        force_bandwidth: closed-loop rate of the force regulation, rad/s.
        effort_margin: effort limit in ``force`` = margin x force_n x lever.
        force_tolerance: relative force error at which ``force_reached`` is reported.
        spread_tolerance: spread error (rad) below which a preshape's spread has arrived;
            a preshape that turns the spread further opens the fingers first.
        spread_timeout_s: longest wait for each stage of a preshape change (fingers
            opening, spread turning) before the next one starts anyway.
        open_tolerance: closure below which a finger counts as open for a preshape change.
    """
    contact_threshold_n: float = 0.3
    close_speed: float = 0.6
    max_velocity: float = 2.0
    max_force_n: float = 40.0
    max_lead: float = 0.12
    touch_force_n: float = 1.0
    block_window_s: float = 0.05
    block_motion: float = 0.004
    block_lead: float = 0.02
    force_bandwidth: float = 12.0
    effort_margin: float = 3.0
    force_tolerance: float = 0.1
    spread_tolerance: float = 0.05
    spread_timeout_s: float = 2.0
    open_tolerance: float = 0.03


@dataclasses.dataclass
class _Finger:
    """Mutable per-finger control state."""
    name: str
    r: float = 0.0  # closure reference
    phase: str = "hold"
    velocity: float = 0.0  # 1/s, velocity mode
    force_target: float = 0.0  # N
    closure: float = 0.0  # measured
    force: float = 0.0  # N, measured
    in_contact: bool = False
    blocked: bool = False
    intent_since_ns: int | None = None  # when the finger was last told to close
    moved: bool = False  # it has moved since then
    intent_closure: float = 0.0  # its closure then
    history: collections.deque = dataclasses.field(default_factory=collections.deque)  # (stamp_ns, closure)


class CommandError(ValueError):
    """A hand command the driver refuses; the text names the field and value."""


class HandDriver:
    """One hand's driver logic.

    Args:
        model: an MjModel holding this hand (the cell); used for names, limits and
            taxel kinematics only, never stepped.
        side: ``right`` | ``left``.
        params: tuning, see :class:`DriverParams`.
    """

    def __init__(self, model: mujoco.MjModel, side: str, params: DriverParams | None = None):
        self.layout: HandLayout = hands.bind(model, side)
        self.kind = self.layout.kind
        self.side = side
        self.source = keys.service("hand", side)
        self.params = params or DriverParams()
        self.kin = TactileKinematics(model, self.layout)
        self._levers = {f: [self.kin.pad_lever(f, a) for a in self.layout.finger_acts[f]]
                        for f in self.kind.fingers}
        self._gain = {f: self._force_gain(f) for f in self.kind.fingers}
        self._tau = {f: self.layout.servo_time_constant(f) for f in self.kind.fingers}
        self.fingers = {f: _Finger(f) for f in self.kind.fingers}
        self.preshape = self.kind.preshapes[self.kind.default_preshape]
        self.spread_ref = self.preshape.spread_rad
        self.mode = "stop"
        self._commanded = False  # an accepted command came (else the first state is held as found)
        self._pending: dict[str, float] | None = None  # finger closures once the spread has turned
        self._pending_since_ns: int | None = None
        self._pending_stage: str | None = None  # "opening" the fingers, then "turning" the spread
        self._events: list[DriverEvent] = []
        self._done_reported = False
        self._last: HandHwState | None = None
        self._dt_s = 0.0
        self._q_act = np.zeros(self.layout.n_act)
        self._index_cache: tuple[tuple[str, ...], np.ndarray, dict[str, int]] | None = None
        self._index_shapes: tuple[tuple[int, int], ...] = ()

    def _spread_q(self) -> float:
        """Measured spread (rotation) joint, rad; 0 for a hand without one (the parallel gripper)."""
        if self.layout.spread_act is None:
            return 0.0
        return float(self._q_act[self.layout.spread_act])

    @property
    def last_stamp_ns(self) -> int:
        """Stamp of the last accepted HandHwState (0 before the first), ns."""
        return self._last.stamp_ns if self._last is not None else 0

    # ------------------------------------------------------------------ model facts

    def _force_gain(self, finger: str) -> float:
        """Fingertip force per unit closure of a finger pressing a rigid object, N.

        Sum over the closing joints of ``kp * span / lever``: a position servo
        makes torque ``kp * (q_ref - q)``, the pad converts it to ``torque / lever``.
        """
        lay = self.layout
        span = np.abs(lay.finger_closed[finger] - lay.finger_open[finger])
        gains = [lay.act_kp[a] * s / max(lever, 1e-3)
                 for a, s, lever in zip(lay.finger_acts[finger], span, self._levers[finger], strict=True)]
        return float(max(sum(gains), 1e-6))

    # ------------------------------------------------------------------ events

    def _event(self, stamp_ns: int, kind: str, message: str) -> DriverEvent:
        ev = DriverEvent(stamp_ns=stamp_ns, source=self.source, kind=kind, message=message)
        self._events.append(ev)
        return ev

    def pop_events(self) -> list[DriverEvent]:
        """Events of the control loop since the last call (``close_done``, ``force_reached``)."""
        out, self._events = self._events, []
        return out

    # ------------------------------------------------------------------ commands

    def set_command(self, cmd: HandCommand) -> DriverEvent | None:
        """Take a command; a bad one is refused (the hand holds) and its ``refused`` event returned.

        The refusal is returned, not queued: the caller publishes it.
        """
        try:
            self._apply(cmd)
        except CommandError as e:
            self._hold()
            self.mode = "stop"
            return DriverEvent(stamp_ns=cmd.stamp_ns, source=self.source, kind="refused",
                               message=f"{cmd.mode or '<empty mode>'}: {e}")
        self.mode = cmd.mode
        self._done_reported = False
        self._commanded = True
        return None

    def _apply(self, cmd: HandCommand) -> None:
        mode = cmd.mode
        if mode not in MODES:
            raise CommandError(f"unknown mode {mode!r}; valid modes: {', '.join(MODES)}")
        if mode == "preshape":
            shape = self._check_preshape(cmd.preshape)
            aperture = self._check_aperture(cmd.aperture)
            targets = {f: (1.0 - aperture if f in shape.active else 0.0) for f in self.fingers}
            moving = self._last is None or abs(self._spread_q() - shape.spread_rad) \
                > self.params.spread_tolerance  # no state yet: the spread is unknown, assume it moves
            self.preshape, self.spread_ref = shape, shape.spread_rad
            # turning the spread with flexed fingers sweeps them into each other: open them, then
            # turn the spread, then close them to the aperture
            self._pending = targets if moving else None
            self._pending_stage = "opening" if moving else None
            self._pending_since_ns = self._last.stamp_ns if moving and self._last is not None else None
            if moving and self._last is not None:
                self.spread_ref = self._spread_q()
            for f in self.fingers.values():
                self._set_hold(f, 0.0 if moving else targets[f.name])
        elif mode == "aperture":
            aperture = self._check_aperture(cmd.aperture)
            for name in self.preshape.active:
                if self._pending is not None:  # the spread is still turning: close once it has
                    self._pending[name] = 1.0 - aperture
                else:
                    self._set_hold(self.fingers[name], 1.0 - aperture)
        elif mode == "position":
            targets = self._check_targets(cmd.targets, "targets", 0.0, 1.0)
            for f, t in zip(self.fingers.values(), targets, strict=True):
                self._set_hold(f, t)
        elif mode == "velocity":
            lim = self.params.max_velocity
            targets = self._check_targets(cmd.targets, "targets", -lim, lim)
            for f, v in zip(self.fingers.values(), targets, strict=True):
                f.phase, f.velocity = "velocity", v
                self._start_intent(f, cmd.stamp_ns)
        elif mode in ("close", "force"):
            force = self._check_force(cmd.force_n, required=(mode == "force"))
            for f in self.fingers.values():
                if f.name in self.preshape.active:
                    f.phase, f.force_target = "closing", force
                    self._start_intent(f, cmd.stamp_ns)
        else:  # stop
            self._hold()
        if mode not in ("preshape", "aperture"):
            self._pending = None

    def _check_preshape(self, name: str) -> hands.Preshape:
        if name not in self.kind.preshapes:
            raise CommandError(f"unknown preshape {name!r}; valid: {', '.join(sorted(self.kind.preshapes))}")
        return self.kind.preshapes[name]

    @staticmethod
    def _check_aperture(a: float) -> float:
        if not isinstance(a, (int, float)) or not math.isfinite(a) or not 0.0 <= a <= 1.0:
            raise CommandError(f"aperture {a!r} is not in 0..1")
        return float(a)

    def _check_targets(self, targets, field: str, lo: float, hi: float) -> list[float]:
        n = len(self.fingers)
        if len(targets) != n:
            raise CommandError(f"{field} has {len(targets)} values, need {n} (one per finger "
                               f"{', '.join(self.fingers)})")
        for i, t in enumerate(targets):
            if not isinstance(t, (int, float)) or not math.isfinite(t):
                raise CommandError(f"{field}[{i}] = {t!r} is not a finite number")
            if not lo <= t <= hi:
                raise CommandError(f"{field}[{i}] = {t!r} is outside {lo}..{hi}")
        return [float(t) for t in targets]

    def _check_force(self, force: float, required: bool) -> float:
        hi = self.params.max_force_n
        if not isinstance(force, (int, float)) or not math.isfinite(force):
            raise CommandError(f"force_n {force!r} is not a finite number")
        if force < 0 or force > hi or (required and force == 0):
            need = "in (0, " if required else "in [0, "
            raise CommandError(f"force_n {force!r} is not {need}{hi}] N")
        return float(force)

    def _set_hold(self, f: _Finger, r: float) -> None:
        f.phase, f.r, f.velocity, f.intent_since_ns = "hold", _clamp(r, 0.0, 1.0), 0.0, None

    def _start_intent(self, f: _Finger, stamp_ns: int) -> None:
        now = self._last.stamp_ns if self._last is not None else stamp_ns
        f.intent_since_ns, f.moved, f.intent_closure = now, False, f.closure
        f.history.clear()

    def _hold(self) -> None:
        """Stop every motion where it is; a finger pressing an object keeps its reference (and grip)."""
        self._pending = None
        for f in self.fingers.values():
            if f.in_contact:
                r = f.r
            else:
                r = f.closure if self._last is not None else f.r
            self._set_hold(f, r)
        if self._last is not None:
            self.spread_ref = self._spread_q()

    # ------------------------------------------------------------------ state

    def _indices(self, hw: HandHwState) -> tuple[np.ndarray, dict[str, int]]:
        """Index of each actuated joint in ``hw.q``, and of each finger's pad in ``hw.taxels``."""
        if self._index_cache is not None and self._index_cache[0] == (hw.joint_names + hw.pad_names) \
                and self._index_shapes == hw.pad_shapes:
            return self._index_cache[1], self._index_cache[2]
        pos = {n: i for i, n in enumerate(hw.joint_names)}
        missing = [j for j in self.layout.act_joints if j not in pos]
        if missing:
            raise ValueError(f"HandHwState.joint_names lacks actuated joint(s) {missing}")
        act_idx = np.array([pos[j] for j in self.layout.act_joints], dtype=int)
        pads = {}
        for p, name in enumerate(hw.pad_names):
            short = name.removeprefix(f"{self.side}_").removesuffix("_pad")
            pads[short] = p
        missing = [f for f in self.fingers if f not in pads]
        if missing:
            raise ValueError(f"HandHwState.pad_names {hw.pad_names} lacks the pad of finger(s) {missing}")
        for f in self.fingers:
            grid, n = self.layout.pads[f], len(hw.taxels[pads[f]])
            if n not in (len(grid.site_ids), grid.tip_taxels):
                raise ValueError(f"HandHwState pad {hw.pad_names[pads[f]]!r}: {n} taxels, the model's "
                                 f"finger {f} has {len(grid.site_ids)} (fingertip {grid.tip_taxels})")
        self._index_cache = (hw.joint_names + hw.pad_names, act_idx, pads)
        self._index_shapes = hw.pad_shapes
        return act_idx, pads

    def _validate(self, hw: HandHwState) -> None:
        if hw.side != self.side:
            raise ValueError(f"HandHwState.side {hw.side!r} is not this driver's {self.side!r}")
        n = len(hw.joint_names)
        for field in ("q", "qd", "effort"):
            values = getattr(hw, field)
            if len(values) != n:
                raise ValueError(f"HandHwState.{field} has {len(values)} values for {n} joint_names")
            if not all(map(math.isfinite, values)):
                raise ValueError(f"HandHwState.{field} holds a non-finite value")
        if not len(hw.pad_names) == len(hw.pad_shapes) == len(hw.taxels):
            raise ValueError("HandHwState: pad_names, pad_shapes and taxels differ in length")
        for name, shape, tx in zip(hw.pad_names, hw.pad_shapes, hw.taxels, strict=True):
            if shape[0] * shape[1] != len(tx):
                raise ValueError(f"HandHwState pad {name!r}: {len(tx)} taxels for shape {tuple(shape)}")
            if not all(map(math.isfinite, tx)):
                raise ValueError(f"HandHwState pad {name!r} holds a non-finite taxel")
        if self._last is not None and hw.stamp_ns < self._last.stamp_ns:
            raise ValueError(f"HandHwState.stamp_ns {hw.stamp_ns} goes back from {self._last.stamp_ns}")

    def on_hw_state(self, hw: HandHwState) -> HandState:
        """Take the sim's hand state; return the driver's :class:`HandState`.

        Raises:
            ValueError: a malformed state (wrong side, lengths, names, non-finite
                values); the driver's state is then unchanged.
        """
        self._validate(hw)
        act_idx, pads = self._indices(hw)
        q = np.asarray(hw.q, dtype=float)
        first = self._last is None
        self._dt_s = (hw.stamp_ns - self._last.stamp_ns) * 1e-9 if not first else 0.0
        self._q_act = q[act_idx]
        self._last = hw
        taxels = {f: np.asarray(hw.taxels[pads[f]], dtype=float) for f in self.fingers}
        for f in self.fingers.values():
            self._measure(f, taxels[f.name], hw.stamp_ns)
        if any(f.in_contact for f in self.fingers.values()):  # centroids need the kinematics
            self.kin.set_joints(hw.joint_names, q)
        states = [self._finger_state(f, taxels[f.name], tuple(hw.pad_shapes[pads[f.name]]))
                  for f in self.fingers.values()]
        if first and not self._commanded:
            self._start_where_it_is()
        return HandState(
            stamp_ns=hw.stamp_ns, tick=hw.tick, side=self.side, kind=self.kind.name,
            joint_names=hw.joint_names, q=hw.q, aperture=self.aperture(), preshape=self.preshape.name,
            fingers=tuple(states), mode=self.mode)

    def _start_where_it_is(self) -> None:
        """First state, no command yet: hold the hand as found (a restarted driver drops nothing)."""
        spread = self._spread_q()
        self.preshape = min(self.kind.preshapes.values(), key=lambda p: abs(p.spread_rad - spread))
        self.spread_ref = spread
        for f in self.fingers.values():
            self._set_hold(f, f.closure)

    def _measure(self, f: _Finger, taxels: np.ndarray, stamp_ns: int) -> None:
        f.closure = hands.q_to_closure(self.layout, f.name, self._q_act)
        f.force = float(np.maximum(taxels, 0.0).sum())  # np.clip(taxels, 0, None)'s sum, without its wrapper
        f.in_contact = f.force > self.params.contact_threshold_n
        f.history.append((stamp_ns, f.closure))
        window_ns = int(self.params.block_window_s * 1e9)
        # keep the newest sample at or before the window's start, so that the motion is judged over
        # at least the whole window: in realtime a loaded driver drops stale states, and a gap longer
        # than the window would otherwise leave one sample, no motion, and a moving finger "blocked"
        while len(f.history) > 1 and stamp_ns - f.history[1][0] >= window_ns:
            f.history.popleft()
        f.blocked = self._is_blocked(f, stamp_ns)

    def _closing_intent(self, f: _Finger) -> bool:
        if f.phase in ("closing", "stopped", "squeeze"):
            return True
        if f.phase == "velocity":
            return f.velocity > 0.0
        return f.r - f.closure > self.params.block_lead

    def _is_blocked(self, f: _Finger, stamp_ns: int) -> bool:
        """Commanded to close but the closure moved less than ``block_motion`` over the window."""
        if not self._closing_intent(f):
            f.intent_since_ns = None
            return False
        window_ns = int(self.params.block_window_s * 1e9)
        if f.intent_since_ns is None:
            f.intent_since_ns, f.moved, f.intent_closure = stamp_ns, False, f.closure
        # a servo starting from rest needs a couple of its time constants to get going, unless
        # it has visibly got going already
        f.moved = f.moved or abs(f.closure - f.intent_closure) > 2 * self.params.block_motion
        elapsed = stamp_ns - f.intent_since_ns
        if elapsed < window_ns or (not f.moved and elapsed < window_ns + int(2e9 * self._tau[f.name])):
            return False
        recent = [c for _, c in f.history]
        return max(recent) - min(recent) < self.params.block_motion

    def _finger_state(self, f: _Finger, taxels: np.ndarray, shape: tuple[int, int]) -> FingerState:
        c = centroid(self.kin.taxels_in_hand(f.name, len(taxels)), taxels) if f.in_contact else None
        return FingerState(
            name=f.name, blocked=f.blocked, in_contact=f.in_contact, force_n=f.force,
            centroid=tuple(c.tolist()) if c is not None else (0.0, 0.0, 0.0),
            taxels=tuple(taxels.tolist()), shape=shape)

    def aperture(self) -> float:
        """Measured opening 0 (closed) .. 1 (open) of the preshape's fingers."""
        active = np.array([self.fingers[n].closure for n in self.preshape.active])
        return _clamp(1.0 - np.add.reduce(active) / len(active), 0.0, 1.0)  # np.mean's sum and division

    # ------------------------------------------------------------------ control

    def command(self, tick: int) -> HandHwCommand:
        """Advance every finger one control period and return the hardware command."""
        dt = self._dt_s
        self._release_pending()
        effort = np.zeros(self.layout.n_act)
        q_ref = np.zeros(self.layout.n_act)
        if self.layout.spread_act is not None:
            q_ref[self.layout.spread_act] = self.spread_ref
        for f in self.fingers.values():
            self._step(f, dt)
            acts = list(self.layout.finger_acts[f.name])
            q_ref[acts] = hands.closure_to_q(self.layout, f.name, f.r)
            if f.phase in ("closing", "squeeze") and f.force_target > 0:
                effort[acts] = self._effort_limit(f)
        q_ref = clip(q_ref, self.layout.act_range[:, 0], self.layout.act_range[:, 1])
        self._report_done()
        stamp = self._last.stamp_ns if self._last is not None else 0
        return HandHwCommand(stamp_ns=stamp, tick=tick, side=self.side, q_ref=tuple(q_ref.tolist()),
                             effort_limit=tuple(effort.tolist()))

    def _release_pending(self) -> None:
        """Sequence a preshape change: fingers open, then the spread turns, then the fingers close.

        Each stage ends when it arrived or after ``spread_timeout_s`` (it then goes on anyway).
        """
        if self._pending is None or self._last is None:
            return
        now = self._last.stamp_ns
        if self._pending_since_ns is None:
            self._pending_since_ns = now
        late = (now - self._pending_since_ns) * 1e-9 >= self.params.spread_timeout_s
        p = self.params
        if self._pending_stage == "opening":
            if late or all(f.closure <= p.open_tolerance for f in self.fingers.values()):
                self._pending_stage, self._pending_since_ns = "turning", now
                self.spread_ref = self.preshape.spread_rad
        elif late or abs(self._spread_q() - self.spread_ref) <= p.spread_tolerance:
            for f in self.fingers.values():
                self._set_hold(f, self._pending[f.name])
            self._pending = self._pending_stage = None

    def _effort_limit(self, f: _Finger) -> np.ndarray:
        """(k,) effort limits (N m) for a finger squeezing ``force_target``: enough, but bounded."""
        acts = list(self.layout.finger_acts[f.name])
        need = self.params.effort_margin * f.force_target * np.asarray(self._levers[f.name])
        return np.minimum(need, self.layout.act_effort[acts])

    def _step(self, f: _Finger, dt: float) -> None:
        p = self.params
        if self._last is None:
            return
        if f.phase == "velocity":
            f.r = self._lead_clip(f, f.r + f.velocity * dt)
        elif f.phase == "closing":
            if f.in_contact or f.blocked:
                self._on_touch(f)
            else:
                f.r = self._lead_clip(f, f.r + p.close_speed * dt)
        elif f.phase == "stopped":
            # the impact may leave the finger pressing harder than a touch: ease off, never chase
            touch = max(p.touch_force_n, f.force_target)
            if f.force > touch:
                # ...but never below where it stopped (r = closure pushes no more): the easing shows
                # only once the sim applies it, and a late command (a loaded driver, a slow bus)
                # would otherwise let the force of one impact wind r down and the finger drift open
                eased = self._lead_clip(f, f.r - self._force_rate(f) * (f.force - touch) * dt)
                f.r = max(eased, min(f.r, f.closure))
        elif f.phase == "squeeze":
            rate = self._force_rate(f)
            lead = min(0.5, max(p.max_lead, 3.0 * f.force_target / self._gain[f.name]))
            r = f.r + rate * (f.force_target - f.force) * dt
            f.r = _clamp(r, max(0.0, f.closure - lead), min(1.0, f.closure + lead))

    def _force_rate(self, f: _Finger) -> float:
        """Integral gain of the fingertip force regulation, closure per second per N."""
        return self.params.force_bandwidth / self._gain[f.name]

    def _on_touch(self, f: _Finger) -> None:
        """The closing finger touched or stopped: a light touch (``close``) or the squeeze (``force``)."""
        # the approach left r well ahead of the finger (the servo lags): pull it back to about the
        # lead that makes the wanted force, or the impact squeezes several times harder
        if self.mode == "force":
            f.r = float(min(f.r, f.closure + f.force_target / self._gain[f.name]))
            f.phase = "squeeze"
            return
        touch = max(self.params.touch_force_n, f.force_target)
        f.r = float(min(f.r, f.closure + touch / self._gain[f.name]))
        f.phase = "stopped"

    def _lead_clip(self, f: _Finger, r: float) -> float:
        """Bound ``r`` to the measured closure +- the lead the servo needs at the commanded speed."""
        speed = max(abs(f.velocity), self.params.close_speed)
        lead = max(self.params.max_lead, 2.0 * speed * self._tau[f.name])
        return _clamp(r, max(0.0, f.closure - lead), min(1.0, f.closure + lead))

    def _report_done(self) -> None:
        if self._done_reported or self._last is None or self.mode not in ("close", "force"):
            return
        active = [self.fingers[n] for n in self.preshape.active]
        stamp = self._last.stamp_ns
        if self.mode == "close" and all(f.phase == "stopped" for f in active):
            touched = [f.name for f in active if f.in_contact]
            self._event(stamp, "close_done", f"fingers stopped; in contact: {touched or 'none'}")
            self._done_reported = True
        elif self.mode == "force" and all(
                f.phase == "squeeze" and abs(f.force - f.force_target) <= self.params.force_tolerance
                * f.force_target for f in active):
            forces = ", ".join(f"{f.name} {f.force:.2f} N" for f in active)
            self._event(stamp, "force_reached", forces)
            self._done_reported = True
