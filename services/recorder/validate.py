"""A fast check that a parsed JSON object is a valid message of a type, for the recorder.

``common.codec.decode`` builds the message, field by field, which costs ~0.5 ms for a
hand state with its taxel arrays -- too much for a recorder that sees every sample of
the cell.  :func:`checker` compiles, once per type, a predicate from the same type hints
that only *checks* the parsed JSON.  It is sound with respect to the codec: when it
says True, ``codec.decode`` accepts the payload; when it says False the recorder asks
the codec itself for the verdict (and the error text), so a rare false alarm (e.g. a
float array whose sum overflows) costs time, never a wrongly typed record.
"""

from __future__ import annotations

import base64
import binascii
import dataclasses
import math
import types
import typing
from collections.abc import Callable
from typing import Any

Check = Callable[[Any], bool]

_CACHE: dict[type, Check] = {}
_NUMBER_TYPES = frozenset((float, int))


def checker(cls: type) -> Check:
    """The predicate of message type ``cls`` on a parsed JSON value (compiled once, cached)."""
    check = _CACHE.get(cls)
    if check is None:
        check = _CACHE[cls] = _compile(cls)
    return check


def _is_number(v: Any) -> bool:
    if type(v) is not float and type(v) is not int:
        return False
    try:
        return math.isfinite(v)
    except OverflowError:  # an int too large for a float
        return False


def _number_list(v: Any) -> bool:
    if type(v) is not list:
        return False
    if not _NUMBER_TYPES.issuperset(map(type, v)):  # bool is a type of its own: refused
        return False
    try:
        return math.isfinite(sum(v))  # any NaN or infinity makes the sum non-finite
    except OverflowError:  # an int too large for a float: let the codec judge
        return False


def _base64(v: Any) -> bool:
    if type(v) is not str:
        return False
    try:
        base64.b64decode(v)
    except (binascii.Error, ValueError):
        return False
    return True


def _compile(tp: Any) -> Check:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return _union(typing.get_args(tp))
    if dataclasses.is_dataclass(tp):
        return _dataclass(tp)
    if origin is tuple:
        return _tuple(typing.get_args(tp))
    if origin is dict:
        values = _compile(typing.get_args(tp)[1])
        return lambda v: type(v) is dict and all(values(x) for x in v.values())
    simple: dict[Any, Check] = {
        float: _is_number,
        int: lambda v: type(v) is int,
        bool: lambda v: type(v) is bool,
        str: lambda v: type(v) is str,
        bytes: _base64,
        Any: lambda v: True,
    }
    if tp in simple:
        return simple[tp]
    return lambda v: False  # a type the codec does not know: the codec will say what is wrong


def _union(args: tuple) -> Check:
    allows_none = type(None) in args
    options = [_compile(a) for a in args if a is not type(None)]
    return lambda v: (v is None and allows_none) or any(c(v) for c in options)


def _tuple(args: tuple) -> Check:
    if len(args) == 2 and args[1] is Ellipsis:
        if args[0] is float:
            return _number_list
        item = _compile(args[0])
        return lambda v: type(v) is list and all(item(x) for x in v)
    items = [_compile(a) for a in args]
    n = len(items)
    return lambda v: type(v) is list and len(v) == n and all(c(x) for c, x in zip(items, v, strict=True))


def _dataclass(cls: type) -> Check:
    hints = typing.get_type_hints(cls)
    fields = [(f.name, _compile(hints[f.name]),
               f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
              for f in dataclasses.fields(cls)]
    names = frozenset(name for name, _, _ in fields)

    def check(v: Any) -> bool:
        if type(v) is not dict or not names.issuperset(v.keys()):
            return False
        for name, field_check, required in fields:
            if name in v:
                if not field_check(v[name]):
                    return False
            elif required:
                return False
        return True

    return check
