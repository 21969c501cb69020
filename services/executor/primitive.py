"""The manipulation-primitive interface (Sec. 3.2-3.3 of the chapter).

A primitive is one reactive controller with declared parameters and the events
it can emit.  Its lifecycle follows py_trees' ``Behaviour``:

* :meth:`Primitive.initialise` once, with the first sensor snapshot;
* :meth:`Primitive.update` once per control tick: it reads a :class:`Tick`
  (arm and hand state of this tick) and returns the :class:`Commands` for this
  tick, or an :class:`Outcome` when it has finished.  It never blocks.
* :meth:`Primitive.terminate` once at the end (finished, cancelled or timed
  out): the commands that leave the arm and hand safe (zero twist, hold).

Parameters are a frozen dataclass whose fields are declared with :func:`param`
(default, unit, range, description); :func:`make_params` builds one from a
dict of user values and raises :class:`ParamError` naming the field and the
value, like ruckig's ``validate()``.  Every primitive also takes
:class:`CommonParams` (the approach vector and a timeout).
"""

from __future__ import annotations

import dataclasses
import enum
import math
import typing
from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any, ClassVar

from common.messages import ArmState, HandCommand, HandState, Pose
from services.executor.queries import NoQueries, OffTick

# ------------------------------------------------------------------ parameters


class ParamError(ValueError):
    """A parameter that is unknown, of the wrong type, or out of range; names the field and value."""


def param(default: Any, *, unit: str = "", lo: float | None = None, hi: float | None = None,
          doc: str = "", choices: tuple[str, ...] = (), length: int | None = None,
          item_length: int | None = None):
    """Declare a parameter field: default, unit, inclusive range [lo, hi], description.

    For tuples, ``lo``/``hi`` bound every number and ``length`` fixes the size; for a tuple of tuples
    (``tuple[tuple[float, ...], ...]``: positions, poses) ``item_length`` fixes each item's size.
    """
    meta = {"unit": unit, "lo": lo, "hi": hi, "doc": doc, "choices": choices, "length": length,
            "item_length": item_length}
    if isinstance(default, (list, tuple)):
        return dataclasses.field(default_factory=lambda d=tuple(default): d, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _check_number(name: str, value: Any, meta: Mapping[str, Any], where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParamError(f"{where}: {name} = {value!r}: expected a number")
    if not math.isfinite(value):
        raise ParamError(f"{where}: {name} = {value!r}: not a finite number")
    lo, hi = meta.get("lo"), meta.get("hi")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        unit = f" {meta['unit']}" if meta.get("unit") else ""
        raise ParamError(f"{where}: {name} = {value!r}{unit} is out of range [{lo}, {hi}]{unit}")
    return float(value)


def _coerce(name: str, tp: Any, value: Any, meta: Mapping[str, Any], where: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, __import__("types").UnionType) and type(None) in args:
        if value is None:
            return None
        tp = next(a for a in args if a is not type(None))
        origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is float:
        return _check_number(name, value, meta, where)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParamError(f"{where}: {name} = {value!r}: expected an integer")
        _check_number(name, value, meta, where)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ParamError(f"{where}: {name} = {value!r}: expected true or false")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ParamError(f"{where}: {name} = {value!r}: expected a string")
        if meta.get("choices") and value not in meta["choices"]:
            raise ParamError(f"{where}: {name} = {value!r}: not one of {list(meta['choices'])}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ParamError(f"{where}: {name} = {value!r}: expected a list")
        n = meta.get("length")
        if n is not None and len(value) != n:
            raise ParamError(f"{where}: {name} = {list(value)!r}: expected {n} values, got {len(value)}")
        item = args[0] if args else Any
        if item is float:
            return tuple(_check_number(f"{name}[{i}]", v, meta, where) for i, v in enumerate(value))
        if typing.get_origin(item) is tuple:  # each item a tuple itself, of item_length values
            inner = {**meta, "length": meta.get("item_length"), "item_length": None}
            return tuple(_coerce(f"{name}[{i}]", item, v, inner, where) for i, v in enumerate(value))
        return tuple(value)
    return value


def make_params(cls: type, values: Mapping[str, Any] | None = None, where: str = "") -> Any:
    """Build a params dataclass from user values, checking names, types and ranges.

    Raises:
        ParamError: an unknown name (the valid ones listed), a wrong type, or a value out of range.
    """
    values = dict(values or {})
    where = where or cls.__name__
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ParamError(f"{where}: unknown parameter(s) {unknown}; valid: {sorted(fields)}")
    hints = typing.get_type_hints(cls)
    kwargs = {n: _coerce(n, hints[n], v, fields[n].metadata, where) for n, v in values.items()}
    obj = cls(**kwargs)
    check = getattr(obj, "validate", None)
    if check is not None:
        check()  # cross-field rules; raises ParamError
    return obj


def param_schema(cls: type) -> list[dict[str, Any]]:
    """Name, type, unit, default, range and description of each parameter (the vocabulary's schema)."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        out.append({"name": f.name, "type": _type_name(hints[f.name]), "unit": f.metadata.get("unit", ""),
                    "default": list(default) if isinstance(default, tuple) else default,
                    "min": f.metadata.get("lo"), "max": f.metadata.get("hi"),
                    "choices": list(f.metadata.get("choices") or ()), "doc": f.metadata.get("doc", "")})
    return out


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is tuple:
        return f"list[{_type_name(typing.get_args(tp)[0])}]"
    if origin is not None and type(None) in typing.get_args(tp):
        return _type_name(next(a for a in typing.get_args(tp) if a is not type(None))) + "?"
    return getattr(tp, "__name__", str(tp))


@dataclasses.dataclass(frozen=True)
class CommonParams:
    """Parameters every primitive takes (Sec. 3.3: "one common parameter: an approach vector")."""
    approach: Pose | None = param(None, unit="m, quaternion wxyz",
                                  doc="approach vector: 6D pose of the hand frame in the base frame; "
                                      "None = start from where the hand is")
    timeout_s: float = param(60.0, unit="s", lo=0.01, hi=3600.0, doc="sim seconds before the primitive fails")


# ------------------------------------------------------------------ per-tick I/O


@dataclasses.dataclass(frozen=True)
class Tick:
    """What a primitive sees at one control tick."""
    tick: int
    stamp_ns: int
    arm: ArmState
    hand: HandState | None
    #: the sim stamp of the cell's last reset (0: none seen): a draw seeded with the time since it (not the
    #: absolute stamp, which depends on how long the cell ran before) repeats in every run of a trial
    reset_stamp_ns: int = 0


@dataclasses.dataclass(frozen=True)
class Commands:
    """What a primitive sends at one tick.  ``None`` fields leave that device as it is.

    ``twist``: hand-frame or base-frame twist (vx, vy, vz, wx, wy, wz) in m/s and rad/s, streamed
    every tick (the driver's watchdog stops the arm when it stops coming).
    """
    twist: tuple[float, float, float, float, float, float] | None = None
    twist_frame: str = "base"  # "base" | "hand"
    joint_velocity: tuple[float, ...] | None = None
    trajectory: tuple[tuple[float, ...], ...] | None = None  # joint waypoints (rad), sent once
    #: (7,) rad/s and rad/s^2 bounds of that trajectory; empty: the driver's own
    trajectory_max_velocity: tuple[float, ...] = ()
    trajectory_max_acceleration: tuple[float, ...] = ()
    hand: HandCommand | None = None  # sent when not None (a new hand command)
    tare: bool = False  # re-zero the wrist wrench before the next tick (e.g. an object now held)


STOP = Commands(twist=(0.0,) * 6)


class BaseEvent(enum.StrEnum):
    """Events every primitive can emit."""
    SUCCESS = "success"
    FAILURE = "failure"
    TIMEOUT = "timeout"
    PREEMPTED = "preempted"


@dataclasses.dataclass(frozen=True)
class Outcome:
    """How a primitive ended: the event, the measurements that triggered it, and its outputs."""
    event: str
    message: str = ""
    measurements: Mapping[str, float] = dataclasses.field(default_factory=dict)
    outputs: Mapping[str, Any] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class Embodiment:
    """One arm-and-hand: what primitives may assume about the hardware they drive."""
    name: str  # e.g. "torso/right"
    cell: str  # bus cell id
    side: str  # "right" | "left"
    hand_kind: str  # "barrett" | "sdh2" | "parallel"
    fingers: tuple[str, ...]
    period_s: float  # control period
    #: how a primitive asks other services and tracks its work off the tick (``services.executor.queries``);
    #: the default has no bus: every question fails at once, naming it
    queries: OffTick = dataclasses.field(default_factory=NoQueries, compare=False, repr=False)


def cell_model(embodiment: Embodiment) -> str:
    """The cell model an embodiment's arm is in: the robot part of its name (``panda/arm`` -> ``panda``)."""
    robot, sep, _ = embodiment.name.partition("/")
    return robot if sep and robot else "torso"


# ------------------------------------------------------------------ the primitive


class Primitive(ABC):
    """One reactive controller.  Subclasses set the class attributes and implement ``update``.

    Class attributes:
        name: the abstract name (``grasp``, ``transport``, ...): the same on every embodiment.
        implementation: what is behind the name on this embodiment (``robust_grasp_barrett``).
        Params: frozen dataclass of the primitive's own parameters (fields via :func:`param`).
        events: every event it can emit (BaseEvent values plus its own).
        requires: sensors and control modes it needs (Table 3.2), e.g. ("arm_velocity", "wrist_ft").
        perceptual: True for perceptual primitives.
    """

    name: ClassVar[str]
    implementation: ClassVar[str]
    Params: ClassVar[type]
    events: ClassVar[tuple[str, ...]] = tuple(e.value for e in BaseEvent)
    requires: ClassVar[tuple[str, ...]] = ()
    perceptual: ClassVar[bool] = False

    def __init__(self, params: Any, common: CommonParams, embodiment: Embodiment):
        self.params = params
        self.common = common
        self.embodiment = embodiment
        self.phase = "init"
        self.measurements: dict[str, float] = {}

    def initialise(self, tick: Tick) -> Commands:
        """Called once with the first tick; returns that tick's commands."""
        self.phase = "running"
        return Commands()

    @abstractmethod
    def update(self, tick: Tick) -> Commands | Outcome:
        """One control tick: the commands for this tick, or the outcome. Never blocks."""

    def terminate(self, tick: Tick | None, outcome: Outcome) -> Commands:
        """Called once at the end, whatever the reason; returns the commands that leave it safe."""
        return STOP

    def feedback(self) -> tuple[str, Mapping[str, float]]:
        """The current phase and key measurements, for the feedback stream."""
        return self.phase, dict(self.measurements)


class Registry:
    """Primitives by abstract name, for one embodiment."""

    def __init__(self) -> None:
        self._by_name: dict[str, type[Primitive]] = {}

    def register(self, cls: type[Primitive]) -> type[Primitive]:
        if cls.name in self._by_name:
            raise ValueError(f"primitive {cls.name!r} registered twice")
        self._by_name[cls.name] = cls
        return cls

    def get(self, name: str) -> type[Primitive]:
        try:
            return self._by_name[name]
        except KeyError:
            valid = sorted(self._by_name)
            raise KeyError(f"unknown primitive {name!r}; this embodiment has: {valid}") from None

    def names(self) -> list[str]:
        return sorted(self._by_name)

    def create(self, name: str, values: Mapping[str, Any], embodiment: Embodiment) -> Primitive:
        """Look up, validate the parameters (own and common), and instantiate.

        Raises:
            KeyError: unknown primitive (the valid names listed).
            ParamError: a bad parameter (field and value named).
        """
        cls = self.get(name)
        own = {f.name for f in dataclasses.fields(cls.Params)}
        common_names = {f.name for f in dataclasses.fields(CommonParams)}
        unknown = sorted(set(values) - own - common_names)
        if unknown:
            raise ParamError(f"{name}: unknown parameter(s) {unknown}; valid: {sorted(own | common_names)}")
        params = make_params(cls.Params, {k: v for k, v in values.items() if k in own}, name)
        common = make_params(CommonParams, {k: v for k, v in values.items() if k in common_names}, name)
        return cls(params, common, embodiment)
