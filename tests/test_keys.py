"""The key space's groups: every key a service uses lies in one, and the trace records what it should."""

from __future__ import annotations

import inspect

import pytest
import zenoh

from common import keys
from services.experiment.cells import COMPOSE_FILE
from services.experiment.trial import TRACE_LEFT_OUT, trace_topics
from services.launcher import compose

CELL = "c0"
#: A value for each parameter name of the key builders.
ARGS = {"c": CELL, "side": "right", "kind": "twist", "cam": "head", "what": "objects", "service": "arm-right",
        "scope": "sim", "member": "arm-right"}


#: Builders of more than one group: the cell's prefix, all of it, one group.
WHOLE = ("cell", "everything", "group")


def _built_keys() -> dict[str, str]:
    """Every public key builder of :mod:`common.keys` that takes a cell, called with :data:`ARGS`."""
    out = {}
    for name, fn in inspect.getmembers(keys, inspect.isfunction):
        params = inspect.signature(fn).parameters
        if fn.__module__ != keys.__name__ or name.startswith("_") or "c" not in params or name in WHOLE:
            continue
        out[name] = fn(**{p: ARGS[p] for p in params})
    return out


def _under(key: str, expr: str) -> bool:
    return zenoh.KeyExpr(expr).includes(zenoh.KeyExpr(key))


def test_every_key_of_a_cell_lies_in_one_of_its_groups():
    built = _built_keys()
    assert len(built) > 30  # the builders were found
    for name, key in built.items():
        homes = [g for g in keys.GROUPS if _under(key, keys.group(CELL, g))]
        assert len(homes) == 1, f"keys.{name}() = {key!r} lies in the groups {homes}"


def test_a_group_names_its_subtree_and_an_unknown_one_lists_the_groups():
    assert keys.group(CELL, "arm") == "mp/c0/arm/**"
    assert _under(keys.clock(CELL), keys.group(CELL, "clock"))  # ** matches no chunk too
    with pytest.raises(ValueError, match="no key group 'motors'.*hw"):
        keys.group(CELL, "motors")


def test_the_trace_records_the_driver_level_and_leaves_out_the_device_level():
    topics = trace_topics(CELL)

    def recorded(key: str) -> bool:
        return any(_under(key, t) for t in topics)

    for key in (keys.arm_state(CELL, "left"), keys.hand_state(CELL, "right"),
                keys.arm_cmd(CELL, "right", "twist"), keys.executor_result(CELL, "right"),
                keys.truth(CELL, "state"), keys.sim_event(CELL),
                keys.perception_annotated(CELL), keys.broker_event(CELL)):
        assert recorded(key), key
    for key in (keys.hw_arm_state(CELL, "right"), keys.hw_hand_cmd(CELL, "left"), keys.clock(CELL),
                keys.lockstep_ack(CELL, "sim", "arm-right")):
        assert not recorded(key), key
    assert not any(_under(t.replace("**", "x"), keys.group("other", "arm")) for t in topics)  # its own cell
    assert set(TRACE_LEFT_OUT) <= set(keys.GROUPS)


def test_a_side_service_is_named_as_the_compose_file_names_it_and_an_unknown_kind_lists_the_kinds():
    names = {s.name for s in compose.load(COMPOSE_FILE, {}).services}
    for kind in keys.SIDE_SERVICES:
        for side in keys.SIDES:
            assert keys.service(kind, side) in names
    assert keys.service("arm", "arm") == "arm-arm"  # a one-arm cell's side
    with pytest.raises(ValueError, match="no side service 'gripper'.*arm, hand, executor"):
        keys.service("gripper", "right")
