"""The one codec of the bus: JSON, with a JSON Schema per message type.

Every message type is a frozen dataclass registered with :func:`message`.  On the
wire a message is UTF-8 JSON of its fields (bytes as base64 strings, float
tuples as arrays); the Zenoh encoding is ``application/json;<type name>`` so
that a subscriber, or the recorder, knows the type without guessing.  JSON was
chosen over a binary codec because every recorded message then decodes with
the standard ``mcap`` reader and a JSON Schema, with no code of this project.

Non-finite floats are refused at encode time and at decode time: a NaN never
travels on the bus silently (``allow_nan=False``).

The bytes are made and parsed by ``orjson`` (about 15x faster than the standard ``json`` here, and every
process of a cell encodes or decodes a few messages a control tick), and by ``json`` on the rare paths where
the two differ: orjson writes NaN as ``null`` and refuses the ``NaN`` token, so a message whose bytes hold
``null``, or a payload orjson refuses, goes through ``json`` to be refused there with the field named.
"""

from __future__ import annotations

import base64
import binascii
import contextlib
import dataclasses
import json
import math
import types
import typing
from typing import Any, TypeVar

import orjson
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


_SCALARS = (float, int, str, bool, type(None))


def _field_names(cls) -> tuple[str, ...]:
    names = cls.__dict__.get("_FIELD_NAMES")
    if names is None:
        names = tuple(f.name for f in dataclasses.fields(cls))
        type.__setattr__(cls, "_FIELD_NAMES", names)
    return names


def _to_json(value: Any) -> Any:
    tv = type(value)
    if tv in _SCALARS:
        return value
    if dataclasses.is_dataclass(value):
        return {n: _to_json(getattr(value, n)) for n in _field_names(tv)}
    if isinstance(value, (bytes, bytearray, memoryview)):
        return base64.b64encode(bytes(value)).decode("ascii")
    if isinstance(value, (tuple, list)):
        # fast path: a flat array of plain numbers goes to json as it is (NaN is refused there)
        if all(type(v) is float or type(v) is int for v in value):
            return list(value)
        return [_to_json(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _to_json(v) for k, v in value.items()}
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return value.tolist()
    return value


def to_dict(msg) -> dict:
    """The JSON-ready dict of a message."""
    return _to_json(msg)


def _orjson_default(value: Any) -> Any:
    """What orjson cannot write itself: bytes (as base64) and numpy values it does not take."""
    if isinstance(value, (bytes, bytearray, memoryview)):
        return base64.b64encode(bytes(value)).decode("ascii")
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"cannot encode {type(value).__name__}")


_ORJSON_OPTS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS


def encode(msg) -> bytes:
    """Message -> UTF-8 JSON bytes.

    Raises:
        CodecError: a float field is NaN or infinite.
    """
    try:
        data = orjson.dumps(msg, default=_orjson_default, option=_ORJSON_OPTS)
        if b"null" not in data:  # orjson writes NaN and infinity as null: those go the checked way
            return data
    except TypeError:  # e.g. an int past 64 bits: json writes it
        pass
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


Decoder = typing.Callable[[Any, str], Any]
_DECODERS: dict[Any, Decoder] = {}


def _decoder(tp: Any) -> Decoder:
    """The decoding function of a field type, built once per type (decoding runs at the control rate)."""
    dec = _DECODERS.get(tp)
    if dec is None:
        dec = _DECODERS[tp] = _make_decoder(tp)
    return dec


def _dec_float(value: Any, where: str) -> float:
    t = type(value)
    if t is not float and t is not int:
        raise CodecError(f"{where}: expected a number, got {value!r}")
    try:
        value = float(value)
    except OverflowError:  # an integer past a float's range
        raise CodecError(f"{where}: {value} is out of a float's range") from None
    if not math.isfinite(value):
        raise CodecError(f"{where}: {value!r} is not finite")
    return value


def _dec_floats(value: Any, where: str) -> tuple[float, ...]:
    if type(value) is not list:
        raise CodecError(f"{where}: expected an array, got {type(value).__name__}")
    if all(type(v) is float or type(v) is int for v in value):
        with contextlib.suppress(OverflowError):  # the item-wise decode names the item
            out = tuple(map(float, value))
            if all(map(math.isfinite, out)):
                return out
    return tuple(_dec_float(v, f"{where}[{i}]") for i, v in enumerate(value))  # names the bad item


def _dec_int(value: Any, where: str) -> int:
    if type(value) is not int:
        raise CodecError(f"{where}: expected an integer, got {value!r}")
    return value


def _dec_bool(value: Any, where: str) -> bool:
    if type(value) is not bool:
        raise CodecError(f"{where}: expected true/false, got {value!r}")
    return value


def _dec_str(value: Any, where: str) -> str:
    if type(value) is not str:
        raise CodecError(f"{where}: expected a string, got {value!r}")
    return value


def _dec_bytes(value: Any, where: str) -> bytes:
    if type(value) is not str:
        raise CodecError(f"{where}: expected base64 text")
    try:
        return base64.b64decode(value, validate=True)
    except (binascii.Error, ValueError) as e:
        raise CodecError(f"{where}: not base64: {e}") from e


def _make_decoder(tp: Any) -> Decoder:
    simple = {float: _dec_float, int: _dec_int, bool: _dec_bool, str: _dec_str, bytes: _dec_bytes}
    if tp in simple:
        return simple[tp]
    if tp is Any:
        return lambda value, where: value
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        optional = type(None) in args
        decs = [_decoder(a) for a in args if a is not type(None)]

        def dec_union(value, where):
            if value is None and optional:
                return None
            for d in decs:
                try:
                    return d(value, where)
                except CodecError:
                    continue
            raise CodecError(f"{where}: {value!r} fits none of {args}")
        return dec_union
    if dataclasses.is_dataclass(tp):
        return lambda value, where: _build(tp, value, where)
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            if args[0] is float:
                return _dec_floats
            item = _decoder(args[0])

            def dec_var(value, where):
                if type(value) is not list:
                    raise CodecError(f"{where}: expected an array, got {type(value).__name__}")
                return tuple(item(v, f"{where}[{i}]") for i, v in enumerate(value))
            return dec_var
        items = [_decoder(a) for a in args]

        def dec_fixed(value, where):
            if type(value) is not list:
                raise CodecError(f"{where}: expected an array, got {type(value).__name__}")
            if len(items) != len(value):
                raise CodecError(f"{where}: expected {len(items)} items, got {len(value)}")
            return tuple(d(v, f"{where}[{i}]") for i, (d, v) in enumerate(zip(items, value, strict=True)))
        return dec_fixed
    if origin is dict:
        vdec = _decoder(typing.get_args(tp)[1])

        def dec_dict(value, where):
            if type(value) is not dict:
                raise CodecError(f"{where}: expected an object")
            return {k: vdec(v, f"{where}.{k}") for k, v in value.items()}
        return dec_dict

    def unsupported(value, where):
        raise CodecError(f"{where}: unsupported field type {tp!r}")
    return unsupported


def _fields_spec(cls) -> tuple[tuple[str, Decoder, bool], ...]:
    spec = cls.__dict__.get("_FIELDS_SPEC")
    if spec is None:
        hints = _hints(cls)
        spec = tuple((f.name, _decoder(hints[f.name]),
                      f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
                     for f in dataclasses.fields(cls))
        type.__setattr__(cls, "_FIELDS_SPEC", spec)
    return spec


def _from_json(tp: Any, value: Any, where: str) -> Any:
    return _decoder(tp)(value, where)


def _build(cls, obj: Any, where: str):
    if type(obj) is not dict:
        raise CodecError(f"{where}: expected an object, got {type(obj).__name__}")
    kwargs = {}
    for name, dec, required in _fields_spec(cls):
        if name in obj:
            kwargs[name] = dec(obj[name], f"{where}.{name}")
        elif required:
            raise CodecError(f"{where}: missing field {name!r}")
    if len(kwargs) != len(obj):
        unknown = set(obj) - set(_field_names(cls))
        raise CodecError(f"{where}: unknown field(s) {sorted(unknown)}")
    return cls(**kwargs)


# The fast path.  ``_build`` checks each value and names the field of a bad one, but at the control rate
# its per-field calls and the names it formats cost about ten times the JSON parse of a hand state.  For
# each message type a function is generated, once, that makes the same checks inline with C-level
# tests (``type(v) is int``, ``set(map(type, v)) <= _NUMS``) and builds no name;
# at the first doubt it gives up, and ``_build`` decodes the payload again: the result, and the error
# of a bad payload, are ``_build``'s.


class _Doubt(Exception):
    """The fast path cannot decide; ``_build`` decides."""


_NUMS = frozenset((float, int))
_FLOAT = frozenset((float,))
_FAST: dict[type, typing.Callable[[Any], Any]] = {}


def _fast(cls) -> typing.Callable[[Any], Any]:
    fn = _FAST.get(cls)
    if fn is None:
        fn = _FAST[cls] = _compile_fast(cls)
    return fn


def _fast_checks(tp: Any, v: str, env: dict[str, Any]) -> list[str]:
    """Source lines that check (and convert) the JSON value in variable ``v`` into field type ``tp``.

    A line raises ``_Doubt`` at anything ``_build`` might refuse; a type without an inline check goes
    through its ``_build`` decoder, a refusal of which is a doubt too.
    """
    simple = {int: "int", bool: "bool", str: "str"}
    if tp in simple:
        return [f"if type({v}) is not {simple[tp]}: raise _Doubt"]
    if tp is float:
        return [f"if type({v}) is not float:",
                f"    if type({v}) is not int: raise _Doubt",
                f"    {v} = float({v})",
                f"if not _isfinite({v}): raise _Doubt"]
    if tp is Any:
        return []
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        return [f"{v} = {_env_name(env, _fast(tp))}({v})"]
    if origin is tuple:
        var = len(args) == 2 and args[1] is Ellipsis
        items = {args[0]} if var else set(args)
        head = [f"if type({v}) is not list: raise _Doubt"]
        if not var:
            head.append(f"if len({v}) != {len(args)}: raise _Doubt")
        if items == {float}:
            # a NaN or an infinity makes the sum's difference with itself NaN; so does an overflow of
            # finite values, which then goes to _build
            return head + [f"_t = set(map(type, {v}))",
                           f"if _t == _FLOAT: {v} = tuple({v})",
                           f"elif _t <= _NUMS: {v} = tuple(map(float, {v}))",
                           "else: raise _Doubt",
                           f"_s = sum({v})",
                           "if _s - _s != 0.0: raise _Doubt"]
        if len(items) == 1 and next(iter(items)) in (int, bool, str):
            types_ = _env_name(env, frozenset(items))
            return head + [f"if not {types_}.issuperset(map(type, {v})): raise _Doubt",
                           f"{v} = tuple({v})"]
        if var:
            return head + [f"{v} = tuple([{_env_name(env, _value_fn(args[0]))}(x) for x in {v}])"]
        fns = [_env_name(env, _value_fn(a)) for a in args]
        return head + [f"{v} = ({''.join(f'{fn}({v}[{i}]), ' for i, fn in enumerate(fns))})"]
    if origin in (typing.Union, types.UnionType) and len(args) == 2 and type(None) in args:
        inner = _fast_checks(next(a for a in args if a is not type(None)), v, env)
        return [f"if {v} is not None:"] + ["    " + line for line in inner] if inner else []
    return [f"{v} = _slow({_env_name(env, _decoder(tp))}, {v})"]


def _env_name(env: dict[str, Any], value: Any) -> str:
    """A new global name of the generated source, bound to ``value``."""
    name = f"_g{len(env)}"
    env[name] = value
    return name


def _value_fn(tp: Any) -> typing.Callable[[Any], Any]:
    """``g(v)``: the JSON value ``v`` checked and converted into type ``tp``, or ``_Doubt``."""
    if dataclasses.is_dataclass(tp):
        return _fast(tp)
    env: dict[str, Any] = dict(_FAST_ENV)
    lines = ["def g(v):", *("    " + line for line in _fast_checks(tp, "v", env)), "    return v"]
    exec("\n".join(lines), env)  # noqa: S102  (our own source, from a field's type hint)
    return env["g"]


def _slow(dec: Decoder, value: Any) -> Any:
    try:
        return dec(value, "")
    except CodecError:
        raise _Doubt from None


_FAST_ENV = {"_Doubt": _Doubt, "_NUMS": _NUMS, "_FLOAT": _FLOAT, "_isfinite": math.isfinite, "_slow": _slow}


def _compile_fast(cls) -> typing.Callable[[Any], Any]:
    """``f(obj)``: the message of JSON object ``obj`` holding every field of ``cls``, or ``_Doubt``."""
    hints = _hints(cls)
    names = _field_names(cls)
    env: dict[str, Any] = {**_FAST_ENV, "_cls": cls}
    lines = ["def fast(obj):",
             "    if type(obj) is not dict: raise _Doubt",
             f"    if len(obj) != {len(names)}: raise _Doubt  # an absent field takes its default: _build"]
    for i, name in enumerate(names):
        lines.append(f"    v{i} = obj[{name!r}]")
        lines += ["    " + line for line in _fast_checks(hints[name], f"v{i}", env)]
    lines.append(f"    return _cls({', '.join(f'v{i}' for i in range(len(names)))})")
    exec("\n".join(lines), env)  # noqa: S102  (our own source, from the dataclass's type hints)
    return env["fast"]


def decode(payload: bytes | bytearray | memoryview | str | Any, cls: type[T]) -> T:
    """UTF-8 JSON bytes (or a ``zenoh.ZBytes``) -> message of type ``cls``.

    Raises:
        CodecError: malformed JSON, a missing or unknown field, a wrong type,
            or a non-finite number; the text names the field.
    """
    if hasattr(payload, "to_bytes"):
        payload = payload.to_bytes()
    try:
        obj = orjson.loads(payload)
    except orjson.JSONDecodeError:
        obj = _loads_slow(payload, cls)
    return from_json(obj, cls)


def from_json(obj: Any, cls: type[T]) -> T:
    """A parsed JSON value (``loads``'s) -> message of type ``cls``; raises :class:`CodecError` as decode."""
    if not isinstance(obj, dict):
        raise CodecError(f"{type_name(cls)}: expected a JSON object")
    try:
        return _fast(cls)(obj)
    except (_Doubt, KeyError, TypeError, ValueError, OverflowError):  # a missing field, a huge int, ...
        return _build(cls, obj, type_name(cls))


def _loads_slow(payload, cls) -> Any:
    """``json``'s parse of what orjson refused: it reads NaN (which the fields' check then names) and says
    where the text is broken."""
    try:
        return json.loads(payload)
    except (ValueError, UnicodeDecodeError) as e:
        raise CodecError(f"{type_name(cls)}: not JSON: {e}") from e


def loads(payload: bytes | bytearray | memoryview | str) -> Any:
    """Any JSON text -> its value, fast (orjson), or as ``json.loads`` reads it when orjson refuses it
    (e.g. ``NaN``); raises ``ValueError`` when neither reads it."""
    try:
        return orjson.loads(payload)
    except orjson.JSONDecodeError:
        return json.loads(payload)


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
