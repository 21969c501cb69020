"""common/: codec round trips for every message type, schemas, keys, config, the lockstep barrier."""

from __future__ import annotations

import dataclasses
import math
import threading
import time
import types
import typing

import jsonschema
import pytest
import zenoh

from common import codec, keys
from common import messages as m  # noqa: F401  (registers the types)
from common.clock import LockstepMember, TickBarrier
from common.config import zenoh_config
from tests.zenoh_helpers import peer


def sample_value(tp, i: int = 0):
    """A non-trivial value of a field type, for round trips."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return sample_value(next(a for a in typing.get_args(tp) if a is not type(None)), i)
    if dataclasses.is_dataclass(tp):
        hints = typing.get_type_hints(tp)
        fields = dataclasses.fields(tp)
        return tp(**{f.name: sample_value(hints[f.name], i + k) for k, f in enumerate(fields)})
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(sample_value(args[0], i + k) for k in range(3))
        return tuple(sample_value(a, i + k) for k, a in enumerate(args))
    if origin is dict:
        vt = typing.get_args(tp)[1]
        return {f"k{i}": sample_value(vt, i), "other": sample_value(vt, i + 1)}
    values = {float: 0.1 + i / 7, int: 10**12 + i, bool: i % 2 == 0, str: f"s{i}",
              bytes: bytes([i % 256, 0, 255])}
    return values[tp]


ALL_TYPES = sorted(codec.REGISTRY.items())


@pytest.mark.parametrize("name,cls", ALL_TYPES, ids=[n for n, _ in ALL_TYPES])
def test_round_trip_and_schema(name, cls):
    msg = sample_value(cls)
    data = codec.encode(msg)
    assert codec.decode(data, cls) == msg
    import json

    jsonschema.validate(json.loads(data), codec.json_schema(cls))
    assert codec.to_dict(msg) == json.loads(data)  # JSON-ready: lists, not tuples
    assert str(codec.encoding(cls)).endswith(name)
    assert codec.type_from_encoding(codec.encoding(cls)) is cls


@pytest.mark.parametrize("name,cls", ALL_TYPES, ids=[n for n, _ in ALL_TYPES])
def test_fast_encoder_writes_what_json_writes(name, cls):
    """orjson (the fast path) and json (the checked path) give the same JSON value for every type."""
    import json
    msg = sample_value(cls)
    checked = json.dumps(codec.to_dict(msg), separators=(",", ":"), allow_nan=False)
    assert json.loads(codec.encode(msg)) == json.loads(checked)


def test_numpy_values_and_none_encode_as_json_does():
    import numpy as np
    msg = m.ArmHwCommand(stamp_ns=1, tick=2, side="right", qd=np.arange(7, dtype=float)[::1])
    assert codec.decode(codec.encode(msg), m.ArmHwCommand).qd == tuple(float(i) for i in range(7))
    strided = m.ArmHwCommand(stamp_ns=1, tick=2, side="right", qd=np.arange(14, dtype=float)[::2])
    assert codec.decode(codec.encode(strided), m.ArmHwCommand).qd == tuple(float(i) for i in range(0, 14, 2))
    status = dataclasses.replace(sample_value(m.ExecutionStatus), result=None)  # null: the checked path
    assert b'"result":null' in codec.encode(status)
    assert codec.decode(codec.encode(status), m.ExecutionStatus) == status


def test_infinity_and_nan_in_nested_fields_are_refused():
    finger = sample_value(m.FingerState)
    bad = dataclasses.replace(finger, force_n=math.inf)
    with pytest.raises(codec.CodecError, match="NaN or infinity"):
        codec.encode(bad)


def test_loads_reads_what_orjson_refuses():
    assert codec.loads(b'{"a":[1,2.5]}') == {"a": [1, 2.5]}
    assert math.isnan(codec.loads(b'{"a":NaN}')["a"])
    with pytest.raises(ValueError):
        codec.loads(b'{"a":')


def test_nan_is_refused_both_ways():
    with pytest.raises(codec.CodecError, match="NaN"):
        codec.encode(m.ArmHwCommand(stamp_ns=0, tick=0, side="right", qd=(math.nan,) * 7))
    bad = b'{"stamp_ns":0,"tick":0,"side":"right","qd":[NaN,0,0,0,0,0,0]}'
    with pytest.raises(codec.CodecError, match=r"qd\[0\]"):
        codec.decode(bad, m.ArmHwCommand)


def test_decode_errors_name_the_field():
    with pytest.raises(codec.CodecError, match="missing field 'qd'"):
        codec.decode(b'{"stamp_ns":0,"tick":0,"side":"right"}', m.ArmHwCommand)
    with pytest.raises(codec.CodecError, match="unknown field"):
        codec.decode(b'{"stamp_ns":0,"tick":0,"side":"r","qd":[],"extra":1}', m.ArmHwCommand)
    with pytest.raises(codec.CodecError, match="tick: expected an integer"):
        codec.decode(b'{"stamp_ns":0,"tick":"x","side":"r","qd":[]}', m.ArmHwCommand)
    with pytest.raises(codec.CodecError, match="rgb: not base64"):
        codec.decode(b'{"stamp_ns":0,"camera":"c","width":1,"height":1,"fx":1,"fy":1,"cx":0,"cy":0,'
                     b'"pose":[0,0,0,1,0,0,0],"rgb":"!!","depth":"","renderer":"egl"}', m.CameraSnapshot)
    with pytest.raises(codec.CodecError, match="not JSON"):
        codec.decode(b"\xff{", m.ArmHwCommand)


def test_keys_are_scoped_by_cell():
    assert keys.arm_state("c1", "right") == "mp/c1/arm/right/state"
    assert keys.truth("c1", "state").startswith("mp/c1/truth/")
    assert zenoh.KeyExpr(keys.everything("c1")).intersects(zenoh.KeyExpr(keys.hw_arm_cmd("c1", "left")))
    assert not zenoh.KeyExpr(keys.everything("c1")).intersects(zenoh.KeyExpr(keys.hw_arm_cmd("c2", "left")))
    with pytest.raises(ValueError, match="arm command kind"):
        keys.arm_cmd("c1", "right", "torque")


def test_config_rejects_unknown_mode():
    with pytest.raises(ValueError, match="zenoh mode 'server'"):
        zenoh_config("server")


def _acks_reach(barrier: TickBarrier, member: LockstepMember, deadline_s: float = 10.0) -> None:
    """Ack tick 0 until the barrier has it.

    The barrier seeing a member's token does not mean the member's session knows the barrier's
    ack subscriber yet (that declaration travels the other way), and a put made before it does is
    dropped: a first ack sent right after ``wait_members`` is lost on a loaded machine.  (In the
    real protocol a member acks only a tick it received from the owner, which declared first.)
    """
    poll_s, barrier.timeout_s = barrier.timeout_s, 0.2
    try:
        deadline = time.monotonic() + deadline_s
        while True:
            member.ack(0, 0)
            if barrier.wait(0, {member.name}) == []:
                return
            assert time.monotonic() < deadline, f"no ack of {member.name} reached the barrier"
    finally:
        barrier.timeout_s = poll_s


def test_barrier_waits_for_members_and_forgets_dead_ones(router_endpoint):
    with peer(router_endpoint) as owner_s, peer(router_endpoint) as member_s:
        barrier = TickBarrier(owner_s, "t", "sim", timeout_s=0.5)
        member = LockstepMember(member_s, "t", "sim", "drv")
        assert barrier.wait_members(1, 5.0)
        _acks_reach(barrier, member)
        # Not acked: wait() times out and names the member.
        assert barrier.wait(1) == ["drv"]
        # Acked from another thread while we wait.
        threading.Timer(0.1, member.ack, args=(2, 0)).start()
        barrier.timeout_s = 5.0
        t0 = time.monotonic()
        assert barrier.wait(2) == []
        assert time.monotonic() - t0 < 5.0
        # A dead member no longer holds the barrier.
        member.close()
        deadline = time.monotonic() + 5
        while barrier.members and time.monotonic() < deadline:
            time.sleep(0.05)
        assert barrier.members == set()
        assert barrier.wait(3) == []
        barrier.close()


def test_barrier_waits_only_for_the_members_it_is_told(router_endpoint):
    """A member that joined after the tick was published is not waited for on that tick."""
    with peer(router_endpoint) as owner_s, peer(router_endpoint) as member_s:
        barrier = TickBarrier(owner_s, "t", "arm/right", timeout_s=3.0)
        early = LockstepMember(member_s, "t", "arm/right", "early")
        assert barrier.wait_members(1, 5.0)
        _acks_reach(barrier, early)
        before = barrier.members
        late = LockstepMember(member_s, "t", "arm/right", "late")
        assert barrier.wait_members(2, 5.0)
        early.ack(5, 0)
        t0 = time.monotonic()
        assert barrier.wait(5, before) == []
        assert time.monotonic() - t0 < 2.0  # did not sit out the 3 s timeout for "late"
        barrier.timeout_s = 0.2
        assert barrier.wait(5) == ["late"]
        early.close()
        late.close()
        barrier.close()


def test_barrier_waits_for_the_commands_an_ack_announces(router_endpoint):
    """An ack that overtakes its command does not release the tick until the command is noted."""
    with peer(router_endpoint) as owner_s, peer(router_endpoint) as member_s:
        barrier = TickBarrier(owner_s, "t", "hand/left", timeout_s=0.3)
        member = LockstepMember(member_s, "t", "hand/left", "cmdr")
        assert barrier.wait_members(1, 5.0)
        _acks_reach(barrier, member)
        member.ack(9, 0, sent=1)
        assert barrier.wait(9) == ["cmdr"]  # acked, but its command has not arrived
        barrier.timeout_s = 5.0
        threading.Timer(0.1, barrier.note, args=("cmdr", 9)).start()
        assert barrier.wait(9) == []
        member.ack(10, 0)  # nothing sent this tick: the ack alone suffices
        assert barrier.wait(10) == []
        member.close()
        barrier.close()
