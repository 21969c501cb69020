"""The one codec of the bus: JSON, with a JSON Schema per message type.

Every message type is a frozen dataclass registered with :func:`message`.  On the
wire a message is UTF-8 JSON of its fields (bytes as base64 strings, float
tuples as arrays); the Zenoh encoding is ``application/json;<type name>`` so
that a subscriber, or the recorder, knows the type without guessing.  JSON was
chosen over a binary codec because every recorded message then decodes with
the standard ``mcap`` reader and a JSON Schema, with no code of this project.

Non-finite floats are refused at encode time and at decode time: a NaN never
travels on the bus silently (``allow_nan=False``).
"""

from __future__ import annotations

import base64
import binascii
import dataclasses
import json
import math
import types
import typing
from typing import Any, TypeVar

import zenoh

T = TypeVar("T")

#: type name -> dataclass
REGISTRY: dict[str, type] = {}


class CodecError(ValueError):
    """A payload that does not decode into the expected message type."""


def message(name: str):
    """Class decorator: make ``cls`` a frozen message type registered as ``name``."""

    def wrap(cls):
        cls = dataclasses.dataclass(frozen=True, slots=True)(cls)
        if name in REGISTRY and REGISTRY[name] is not cls:
            raise ValueError(f"message type {name!r} registered twice")
        cls.TYPE_NAME = name
        REGISTRY[name] = cls
        return cls

    return wrap


def type_name(cls_or_msg) -> str:
    return cls_or_msg.TYPE_NAME


def encoding(cls_or_msg) -> zenoh.Encoding:
    """Zenoh encoding of a message type: JSON with the type name as schema."""
    return zenoh.Encoding.APPLICATION_JSON.with_schema(type_name(cls_or_msg))


def type_from_encoding(enc: zenoh.Encoding | str) -> type | None:
    """The registered type named by a sample's encoding, or None."""
    text = str(enc)
    if ";" not in text:
        return None
    return REGISTRY.get(text.split(";", 1)[1])


# ---------------------------------------------------------------- encode


def _to_json(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return {f.name: _to_json(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (bytes, bytearray, memoryview)):
        return base64.b64encode(bytes(value)).decode("ascii")
    if isinstance(value, (tuple, list)):
        return [_to_json(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _to_json(v) for k, v in value.items()}
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return value.tolist()
    return value


def to_dict(msg) -> dict:
    """The JSON-ready dict of a message."""
    return _to_json(msg)


def encode(msg) -> bytes:
    """Message -> UTF-8 JSON bytes.

    Raises:
        CodecError: a float field is NaN or infinite.
    """
    try:
        return json.dumps(_to_json(msg), separators=(",", ":"), allow_nan=False).encode()
    except ValueError as e:
        raise CodecError(f"{type_name(msg)}: {e} (NaN or infinity in a field)") from e


# ---------------------------------------------------------------- decode


def _hints(cls) -> dict[str, Any]:
    cache = cls.__dict__.get("_HINTS")
    if cache is None:
        cache = typing.get_type_hints(cls)
        type.__setattr__(cls, "_HINTS", cache)
    return cache


def _from_json(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _from_json(arg, value, where)
            except CodecError:
                continue
        raise CodecError(f"{where}: {value!r} fits none of {args}")
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise CodecError(f"{where}: expected an object, got {type(value).__name__}")
        return _build(tp, value, where)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list):
            raise CodecError(f"{where}: expected an array, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_from_json(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise CodecError(f"{where}: expected {len(args)} items, got {len(value)}")
        pairs = enumerate(zip(args, value, strict=True))
        return tuple(_from_json(a, v, f"{where}[{i}]") for i, (a, v) in pairs)
    if origin is dict:
        if not isinstance(value, dict):
            raise CodecError(f"{where}: expected an object")
        vt = typing.get_args(tp)[1]
        return {k: _from_json(vt, v, f"{where}.{k}") for k, v in value.items()}
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise CodecError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise CodecError(f"{where}: {value!r} is not finite")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise CodecError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise CodecError(f"{where}: expected true/false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise CodecError(f"{where}: expected a string, got {value!r}")
        return value
    if tp is bytes:
        if not isinstance(value, str):
            raise CodecError(f"{where}: expected base64 text")
        try:
            return base64.b64decode(value, validate=True)
        except (binascii.Error, ValueError) as e:
            raise CodecError(f"{where}: not base64: {e}") from e
    if tp is Any:
        return value
    raise CodecError(f"{where}: unsupported field type {tp!r}")


def _build(cls, obj: dict, where: str):
    hints = _hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in obj:
            kwargs[f.name] = _from_json(hints[f.name], obj[f.name], f"{where}.{f.name}")
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise CodecError(f"{where}: missing field {f.name!r}")
    unknown = set(obj) - {f.name for f in dataclasses.fields(cls)}
    if unknown:
        raise CodecError(f"{where}: unknown field(s) {sorted(unknown)}")
    return cls(**kwargs)


def decode(payload: bytes | bytearray | memoryview | str | Any, cls: type[T]) -> T:
    """UTF-8 JSON bytes (or a ``zenoh.ZBytes``) -> message of type ``cls``.

    Raises:
        CodecError: malformed JSON, a missing or unknown field, a wrong type,
            or a non-finite number; the text names the field.
    """
    if hasattr(payload, "to_bytes"):
        payload = payload.to_bytes()
    try:
        obj = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as e:
        raise CodecError(f"{type_name(cls)}: not JSON: {e}") from e
    if not isinstance(obj, dict):
        raise CodecError(f"{type_name(cls)}: expected a JSON object")
    return _build(cls, obj, type_name(cls))


def decode_sample(sample, cls: type[T]) -> T:
    return decode(sample.payload, cls)


# ---------------------------------------------------------------- schema


def _schema(tp: Any) -> dict:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return {"anyOf": [_schema(a) for a in typing.get_args(tp)]}
    if tp is type(None):
        return {"type": "null"}
    if dataclasses.is_dataclass(tp):
        return _object_schema(tp)
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return {"type": "array", "items": _schema(args[0])}
        return {"type": "array", "prefixItems": [_schema(a) for a in args],
                "minItems": len(args), "maxItems": len(args)}
    if origin is dict:
        return {"type": "object", "additionalProperties": _schema(typing.get_args(tp)[1])}
    simple = {float: {"type": "number"}, int: {"type": "integer"}, bool: {"type": "boolean"},
              str: {"type": "string"}, bytes: {"type": "string", "contentEncoding": "base64"}}
    if tp in simple:
        return dict(simple[tp])
    return {}


def _object_schema(cls) -> dict:
    hints = _hints(cls)
    props = {f.name: _schema(hints[f.name]) for f in dataclasses.fields(cls)}
    required = [f.name for f in dataclasses.fields(cls)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    doc = (cls.__doc__ or "").strip().split("\n")[0]
    if doc.startswith(cls.__name__ + "("):  # dataclass's generated signature, not a description
        doc = ""
    return {"type": "object", "title": getattr(cls, "TYPE_NAME", cls.__name__), "description": doc,
            "properties": props, "required": required, "additionalProperties": False}


def json_schema(cls) -> dict:
    """JSON Schema (draft 2020-12) of a message type."""
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **_object_schema(cls)}
