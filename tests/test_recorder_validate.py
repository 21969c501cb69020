"""The recorder's fast message check agrees with the codec: never accepts what the codec refuses.

Every registered message type is exercised: a valid object built from its type hints
must pass, and every single-field mutation of it (wrong type, NaN, missing, unknown
field, wrong length, ...) that the check accepts must also decode with the codec.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import types
import typing
from typing import Any

import pytest

import common.messages  # noqa: F401 -- registers every message type
from common import codec
from services.recorder import validate

BAD_VALUES = [None, True, 0, -3, 1.5, 10**400, float("nan"), float("inf"), "x", "!!notb64", [], [1.0], {},
              {"a": 1}]


def example(tp: Any) -> Any:
    """A valid JSON value of a type hint (the codec's wire form)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return example(next(a for a in typing.get_args(tp) if a is not type(None)))
    if dataclasses.is_dataclass(tp):
        hints = typing.get_type_hints(tp)
        return {f.name: example(hints[f.name]) for f in dataclasses.fields(tp)}
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return [example(args[0]), example(args[0])]
        return [example(a) for a in args]
    if origin is dict:
        return {"k": example(typing.get_args(tp)[1])}
    return {float: 0.25, int: 3, bool: True, str: "s", bytes: "AAEC", Any: {"free": 1}}[tp]


def paths(value: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path into a JSON value (dict keys and list indexes)."""
    out = [prefix] if prefix else []
    if isinstance(value, dict):
        for k, v in value.items():
            out += paths(v, (*prefix, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out += paths(v, (*prefix, i))
    return out


def mutated(obj: Any, path: tuple, value: Any) -> Any:
    new = copy.deepcopy(obj)
    target = new
    for p in path[:-1]:
        target = target[p]
    target[path[-1]] = value
    return new


def removed(obj: Any, path: tuple) -> Any:
    new = copy.deepcopy(obj)
    target = new
    for p in path[:-1]:
        target = target[p]
    del target[path[-1]]
    return new


def codec_accepts(cls, obj) -> bool:
    try:
        payload = json.dumps(obj).encode()  # NaN/inf go out as NaN/Infinity literals, as a bad sender's would
        codec.decode(payload, cls)
    except (ValueError, TypeError, OverflowError):
        return False
    return True


TYPES = sorted(codec.REGISTRY.items())


@pytest.mark.parametrize(("name", "cls"), TYPES, ids=[n for n, _ in TYPES])
def test_valid_example_passes_the_fast_check(name, cls):
    obj = example(cls)
    assert codec_accepts(cls, obj), f"{name}: the example itself is not valid"
    assert validate.checker(cls)(json.loads(json.dumps(obj))), f"{name}: fast check refuses a valid message"


@pytest.mark.parametrize(("name", "cls"), TYPES, ids=[n for n, _ in TYPES])
def test_fast_check_never_accepts_what_the_codec_refuses(name, cls):
    obj = example(cls)
    check = validate.checker(cls)
    variants = [removed(obj, p) for p in paths(obj)]
    variants += [mutated(obj, p, v) for p in paths(obj) for v in BAD_VALUES]
    variants += [{**obj, "unknown_field": 1}, [obj], "text", None]
    refused = 0
    for v in variants:
        wire = json.loads(json.dumps(v))  # what the recorder sees after json.loads
        if check(wire):
            assert codec_accepts(cls, v), f"{name}: fast check accepts {v!r}, the codec refuses it"
        else:
            refused += 1
    assert refused > 0, f"{name}: no mutation was refused: the check checks nothing"


def test_false_alarm_is_only_a_false_alarm():
    """A float array whose sum overflows is valid: refused by the fast check, accepted by the codec."""
    from common.messages import JointVelocityCommand

    obj = {"stamp_ns": 0, "tick": 0, "qd": [1e308, 1e308]}
    assert not validate.checker(JointVelocityCommand)(obj)
    assert codec_accepts(JointVelocityCommand, obj)
