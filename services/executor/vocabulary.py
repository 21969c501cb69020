"""The vocabulary of an embodiment: its Registry of primitives and the document describing it.

The primitives live in modules of :mod:`services.executor.primitives` (:data:`MODULES`), written
by several people; a module that fails to import is logged and skipped, never fatal, so the
vocabulary offers whatever is there.  A module may list its primitives in ``PRIMITIVES``; else
every concrete :class:`Primitive` subclass defined in it counts.  A class may restrict itself to
some hands with ``hand_kinds = ("barrett",)`` (an embodiment-specific implementation behind a
shared abstract name); otherwise it works on every hand.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import logging
from typing import Any

from services.executor.primitive import CommonParams, Embodiment, Primitive, Registry, param_schema
from services.hand.hands import kind_for_side

#: Modules of services.executor.primitives that may provide primitives, in registration order.
MODULES = ("basic", "grasp", "transport", "unscrew", "gripper", "perception", "strategies")
PACKAGE = "services.executor.primitives"
DEFAULT_PERIOD_S = 0.002

log = logging.getLogger("executor.vocabulary")


@dataclasses.dataclass
class Vocabulary:
    """One embodiment's primitives.

    Attributes:
        embodiment: the hardware it drives.
        registry: the primitives by abstract name.
        modules: the modules that imported (``basic``, ...).
        skipped: ``"module: reason"`` for the ones that did not, or that offered nothing valid.
    """
    embodiment: Embodiment
    registry: Registry
    modules: tuple[str, ...]
    skipped: tuple[str, ...]

    def document(self) -> list[dict[str, Any]]:
        """One entry per primitive: abstract name, implementation, parameters, events, requirements."""
        return [describe(self.registry.get(n)) for n in self.registry.names()]


#: the embodiments: ``<cell model>/<side>`` (the cell model's arm sides, ``common.cell.cell_sides``)
EMBODIMENTS = ("torso/right", "torso/left", "panda/arm")


def embodiment_for(name: str, cell: str = "cell0", period_s: float = DEFAULT_PERIOD_S) -> Embodiment:
    """``torso/right`` | ``torso/left`` | ``panda/arm`` -> the :class:`Embodiment` (hand kind and
    fingers of that side of that cell model).

    Raises:
        ValueError: an unknown embodiment name (the valid ones listed).
    """
    if name not in EMBODIMENTS:
        raise ValueError(f"unknown embodiment {name!r}; valid: {sorted(EMBODIMENTS)}")
    robot, _, side = name.partition("/")
    kind = kind_for_side(side, robot)
    return Embodiment(name=name, cell=cell, side=side, hand_kind=kind.name, fingers=tuple(kind.fingers),
                      period_s=period_s)


def _candidates(module) -> list[type]:
    listed = getattr(module, "PRIMITIVES", None)
    if listed is not None:
        return list(listed)
    return [c for _, c in inspect.getmembers(module, inspect.isclass)
            if issubclass(c, Primitive) and c.__module__ == module.__name__ and not inspect.isabstract(c)
            and isinstance(getattr(c, "name", None), str)]


def _fits(cls: type, embodiment: Embodiment) -> bool:
    kinds = getattr(cls, "hand_kinds", None)
    return kinds is None or embodiment.hand_kind in kinds


def build(embodiment: Embodiment, modules: tuple[str, ...] = MODULES) -> Vocabulary:
    """Import the primitive modules and register the primitives that fit ``embodiment``."""
    registry = Registry()
    ok, skipped, unfit_all = [], [], []
    for mod_name in modules:
        try:
            module = importlib.import_module(f"{PACKAGE}.{mod_name}")
        except Exception as e:  # noqa: BLE001 -- anyone's module may be broken; the rest must load
            log.warning("primitive module %s skipped: %s: %s", mod_name, type(e).__name__, e)
            skipped.append(f"{mod_name}: {type(e).__name__}: {e}")
            continue
        count = 0
        for cls in _candidates(module):
            if not _fits(cls, embodiment):
                unfit_all.append(cls)
                continue
            try:
                _check(cls)
                registry.register(cls)
                count += 1
            except (ValueError, TypeError, AttributeError) as e:
                log.warning("primitive %s of %s skipped: %s", getattr(cls, "__name__", cls), mod_name, e)
                skipped.append(f"{mod_name}.{getattr(cls, '__name__', cls)}: {e}")
        if count:
            ok.append(mod_name)
        else:
            skipped.append(f"{mod_name}: no primitive for {embodiment.name}")
    skipped += _unfit_reasons(unfit_all, registry, embodiment)
    return Vocabulary(embodiment, registry, tuple(ok), tuple(skipped))


def _unfit_reasons(unfit: list[type], registry: Registry, embodiment: Embodiment) -> list[str]:
    """Why each abstract name only offered by hand-specific classes is not on this embodiment.

    E.g. ``unscrew: needs a hand kind in ['barrett', 'sdh2'], this embodiment has 'parallel'``: the
    name the vocabulary lacks and why, so that a plan needing it is refused with the reason.
    """
    kinds_of: dict[str, list[str]] = {}
    for cls in unfit:
        name = getattr(cls, "name", None)
        if isinstance(name, str) and name not in registry.names():
            kinds_of.setdefault(name, []).extend(getattr(cls, "hand_kinds", None) or [])
    return [f"{name}: needs a hand kind in {sorted(set(kinds))}, this embodiment has {embodiment.hand_kind!r}"
            for name, kinds in kinds_of.items()]


def _check(cls: type) -> None:
    for attr in ("name", "implementation", "Params"):
        if not hasattr(cls, attr):
            raise AttributeError(f"missing class attribute {attr!r}")
    if not dataclasses.is_dataclass(cls.Params):
        raise TypeError("Params is not a dataclass")
    param_schema(cls.Params)  # every default must be describable


def describe(cls: type[Primitive]) -> dict[str, Any]:
    """The vocabulary entry of one primitive."""
    doc = (cls.__doc__ or "").strip()
    return {"name": cls.name, "implementation": cls.implementation,
            "description": doc.split("\n\n")[0].replace("\n", " "),
            "params": param_schema(cls.Params), "common_params": param_schema(CommonParams),
            "events": list(cls.events), "requires": list(cls.requires), "perceptual": bool(cls.perceptual),
            "hand_kinds": list(getattr(cls, "hand_kinds", None) or [])}
