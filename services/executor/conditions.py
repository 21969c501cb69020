"""Conditions on a tick's measurements, written like franky's reactions.

::

    contact = (Measure.FORCE_NORM >= 5.0) | Measure.ANY_CONTACT
    pushing = Measure.FORCE_Z < -5.0
    twisted = Measure.TORQUE_Y.abs() > 0.3
    if contact.evaluate(tick): ...
    str(contact)  # "(|F| >= 5 N) | any_contact"

A :class:`Quantity` reads one number from a :class:`~services.executor.primitive.Tick`
(the wrist wrench in the hand frame or the base frame, fingertip forces, contacts);
comparing it with a number gives a :class:`Condition`; conditions combine with
``&``, ``|`` and ``~``.  :meth:`Condition.values` gives the quantities it read, for an
outcome's ``measurements``.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable

from services.executor.primitive import Tick

_OPS: dict[str, Callable[[float, float], bool]] = {
    ">": operator.gt, ">=": operator.ge, "<": operator.lt, "<=": operator.le}


class Quantity:
    """One scalar measurement of a tick.

    Args:
        name: short name used in ``str()`` and as the measurement key, e.g. ``"fz"``.
        read: tick -> value.
        unit: the value's unit, shown in ``str()``.
        label: how ``str()`` shows it (defaults to ``name``).
    """

    def __init__(self, name: str, read: Callable[[Tick], float], unit: str = "", label: str = ""):
        self.name, self._read, self.unit, self.label = name, read, unit, label or name

    def __call__(self, tick: Tick) -> float:
        return float(self._read(tick))

    def abs(self) -> Quantity:
        """The absolute value, e.g. ``Measure.TORQUE_Y.abs() > 0.3``."""
        return Quantity(f"abs_{self.name}", lambda t: abs(self._read(t)), self.unit, f"|{self.label}|")

    def scaled(self, factor: float, name: str) -> Quantity:
        """``factor`` times the value (e.g. -1 to read a pushing force as positive)."""
        return Quantity(name, lambda t: factor * self._read(t), self.unit, name)

    def _compare(self, op: str, value: float) -> Condition:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"condition {self.label} {op} {value!r}: the threshold must be a finite number")
        return Compare(self, op, float(value))

    def __gt__(self, value: float) -> Condition:
        return self._compare(">", value)

    def __ge__(self, value: float) -> Condition:
        return self._compare(">=", value)

    def __lt__(self, value: float) -> Condition:
        return self._compare("<", value)

    def __le__(self, value: float) -> Condition:
        return self._compare("<=", value)

    def __repr__(self) -> str:
        return f"Quantity({self.label})"


class Condition:
    """A boolean function of a tick, combinable with ``&``, ``|``, ``~``."""

    def evaluate(self, tick: Tick) -> bool:
        raise NotImplementedError

    def values(self, tick: Tick) -> dict[str, float]:
        """The measurements this condition reads, by quantity name."""
        return {}

    def __and__(self, other: Condition) -> Condition:
        return Combine("&", self, other)

    def __or__(self, other: Condition) -> Condition:
        return Combine("|", self, other)

    def __invert__(self) -> Condition:
        return Not(self)

    def __bool__(self) -> bool:
        # `a < q < b` would silently drop half of the test: make the mistake loud
        raise TypeError("a Condition has no truth value; evaluate(tick) it, combine with & and |")


class Compare(Condition):
    def __init__(self, quantity: Quantity, op: str, threshold: float):
        self.quantity, self.op, self.threshold = quantity, op, threshold

    def evaluate(self, tick: Tick) -> bool:
        return _OPS[self.op](self.quantity(tick), self.threshold)

    def values(self, tick: Tick) -> dict[str, float]:
        return {self.quantity.name: self.quantity(tick)}

    def __str__(self) -> str:
        unit = f" {self.quantity.unit}" if self.quantity.unit else ""
        return f"{self.quantity.label} {self.op} {self.threshold:g}{unit}"


class Flag(Condition):
    """A condition that is a yes/no measurement itself (e.g. any finger in contact)."""

    def __init__(self, name: str, read: Callable[[Tick], bool]):
        self.name, self._read = name, read

    def evaluate(self, tick: Tick) -> bool:
        return bool(self._read(tick))

    def values(self, tick: Tick) -> dict[str, float]:
        return {self.name: float(self.evaluate(tick))}

    def __str__(self) -> str:
        return self.name


class Combine(Condition):
    def __init__(self, op: str, a: Condition, b: Condition):
        if not isinstance(a, Condition) or not isinstance(b, Condition):
            raise TypeError(f"{op} combines two Conditions, got {type(a).__name__} and {type(b).__name__}")
        self.op, self.a, self.b = op, a, b

    def evaluate(self, tick: Tick) -> bool:
        if self.op == "&":
            return self.a.evaluate(tick) and self.b.evaluate(tick)
        return self.a.evaluate(tick) or self.b.evaluate(tick)

    def values(self, tick: Tick) -> dict[str, float]:
        return {**self.a.values(tick), **self.b.values(tick)}

    def __str__(self) -> str:
        return f"({self.a}) {self.op} ({self.b})"


class Not(Condition):
    def __init__(self, a: Condition):
        self.a = a

    def evaluate(self, tick: Tick) -> bool:
        return not self.a.evaluate(tick)

    def values(self, tick: Tick) -> dict[str, float]:
        return self.a.values(tick)

    def __str__(self) -> str:
        return f"~({self.a})"


# ------------------------------------------------------------------ readers


def _norm3(v) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _fingers(tick: Tick):
    return tick.hand.fingers if tick.hand is not None else ()


def finger_force(finger: str) -> Quantity:
    """Normal force on one fingertip pad, N (0 when the hand or finger is unknown)."""
    def read(t: Tick) -> float:
        return next((f.force_n for f in _fingers(t) if f.name == finger), 0.0)
    return Quantity(f"force_{finger}", read, "N", f"F_{finger}")


def finger_contact(finger: str) -> Flag:
    return Flag(f"contact_{finger}", lambda t: any(f.in_contact for f in _fingers(t) if f.name == finger))


def normal_force(normal) -> Quantity:
    """Wrist force along a base-frame unit ``normal`` (3,): positive when the environment pushes the hand
    along the normal, as a surface does on a hand pressing on it."""
    n = [float(x) for x in normal]
    def read(t: Tick) -> float:
        return sum(a * b for a, b in zip(t.arm.wrench_base[:3], n, strict=True))
    return Quantity("normal_force", read, "N", "F_n")


class Measure:
    """The quantities of a tick.  Wrist wrench in the hand frame (``FORCE_*``, ``TORQUE_*``) and in the
    base frame (``BASE_FORCE_*``), N and N m; fingertip forces in N."""

    FORCE_X = Quantity("fx", lambda t: t.arm.wrench[0], "N", "Fx")
    FORCE_Y = Quantity("fy", lambda t: t.arm.wrench[1], "N", "Fy")
    FORCE_Z = Quantity("fz", lambda t: t.arm.wrench[2], "N", "Fz")
    TORQUE_X = Quantity("tx", lambda t: t.arm.wrench[3], "N m", "Tx")
    TORQUE_Y = Quantity("ty", lambda t: t.arm.wrench[4], "N m", "Ty")
    TORQUE_Z = Quantity("tz", lambda t: t.arm.wrench[5], "N m", "Tz")
    FORCE_NORM = Quantity("force_norm", lambda t: _norm3(t.arm.wrench[:3]), "N", "|F|")
    TORQUE_NORM = Quantity("torque_norm", lambda t: _norm3(t.arm.wrench[3:]), "N m", "|T|")
    BASE_FORCE_X = Quantity("base_fx", lambda t: t.arm.wrench_base[0], "N", "Fx_base")
    BASE_FORCE_Y = Quantity("base_fy", lambda t: t.arm.wrench_base[1], "N", "Fy_base")
    BASE_FORCE_Z = Quantity("base_fz", lambda t: t.arm.wrench_base[2], "N", "Fz_base")
    FINGER_FORCE_MAX = Quantity("finger_force_max",
                                lambda t: max((f.force_n for f in _fingers(t)), default=0.0),
                                "N", "max F_finger")
    FINGER_FORCE_SUM = Quantity("finger_force_sum", lambda t: sum(f.force_n for f in _fingers(t)), "N",
                                "sum F_finger")
    ANY_CONTACT = Flag("any_contact", lambda t: any(f.in_contact for f in _fingers(t)))
    finger_force = staticmethod(finger_force)
    finger_contact = staticmethod(finger_contact)
    normal_force = staticmethod(normal_force)
