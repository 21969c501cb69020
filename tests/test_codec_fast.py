"""The codec's fast path decodes as ``_build`` does: the same message, or the same error.

``codec.decode`` first tries a function generated per message type that checks the parsed JSON with
C-level tests, and goes to ``_build`` (field by field, naming the bad one) at its first doubt.  Every
registered message type is exercised: a valid object built from its type hints must be taken by the
fast path itself, and every single-field mutation of it (wrong type, NaN, missing, unknown field,
wrong length, nested...) must decode to what ``_build`` decodes or fail with ``_build``'s error text.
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


def build(cls, obj):
    """``_build``'s verdict on a parsed JSON value: ("ok", message) or ("error", its text)."""
    try:
        return "ok", codec._build(cls, obj, codec.type_name(cls))
    except codec.CodecError as e:
        return "error", str(e)


def decoded(cls, obj):
    """``decode``'s verdict on the wire form of ``obj``, as :func:`build`'s."""
    payload = json.dumps(obj).encode()  # NaN/inf go out as NaN/Infinity literals, as a bad sender's would
    try:
        return "ok", codec.decode(payload, cls)
    except codec.CodecError as e:
        return "error", str(e)


TYPES = sorted(codec.REGISTRY.items())


@pytest.mark.parametrize(("name", "cls"), TYPES, ids=[n for n, _ in TYPES])
def test_a_valid_message_takes_the_fast_path(name, cls):
    wire = json.loads(json.dumps(example(cls)))
    assert build(cls, wire)[0] == "ok", f"{name}: the example itself is not valid"
    assert codec._fast(cls)(wire) == build(cls, wire)[1]  # no _Doubt: the fast path decided


@pytest.mark.parametrize(("name", "cls"), TYPES, ids=[n for n, _ in TYPES])
def test_every_mutation_decodes_as_build_decodes_it(name, cls):
    obj = example(cls)
    variants = [removed(obj, p) for p in paths(obj)]
    variants += [mutated(obj, p, v) for p in paths(obj) for v in BAD_VALUES]
    variants += [{**obj, "unknown_field": 1}]
    refused = 0
    for v in variants:
        want = build(cls, json.loads(json.dumps(v)))
        assert decoded(cls, v) == want, f"{name}: {v!r}"
        refused += want[0] == "error"
    assert refused > 0, f"{name}: no mutation was refused: nothing is checked"


def test_an_overflowing_sum_is_decoded_and_a_huge_integer_refused_by_name():
    """The fast path's doubts go to _build: finite values whose sum overflows decode; 10**400 is named."""
    from common.messages import JointVelocityCommand

    obj = {"stamp_ns": 0, "tick": 0, "qd": [1e308, 1e308]}
    assert codec.decode(json.dumps(obj).encode(), JointVelocityCommand).qd == (1e308, 1e308)
    with pytest.raises(codec.CodecError, match=r"qd\[1\]: 1000.* is out of a float's range"):
        codec.decode(json.dumps({**obj, "qd": [1.0, 10**400]}).encode(), JointVelocityCommand)
