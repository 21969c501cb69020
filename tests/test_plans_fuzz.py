"""Property-based tests (hypothesis): thousands of malformed plans, each answered with a clear error.

Locally, ``tasks.task_from_doc`` + ``tasks.validate`` must either accept a document or say what is
wrong (a ``TaskError`` or ``Issue`` s naming file, node and field), never raise anything else.  Over
Zenoh, the broker (its own process) gets a few hundred malformed submissions (mutated documents,
wrong inputs, bytes that are not JSON at all): every answer is an error, and a valid plan still runs.
"""

from __future__ import annotations

import copy
import json
import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common import keys, tasks
from common.messages import PlanSubmit, PlanSubmitReply
from common.service import Bus
from services.broker.plan_cli import local_vocabularies
from tests.test_broker_service import (  # noqa: F401 -- the fixture's pieces
    CELL,
    INPUTS,
    FakeExecutor,
    cell,  # noqa: F401 -- pytest fixture
    mp,
)

VOCABS = local_vocabularies()
LIBRARY = tasks.Library()
BASE = tasks.parse_yaml((tasks.PLANS_DIR / "pick_and_place.yaml").read_text())

json_leaf = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True),
    st.text(max_size=12),
    st.sampled_from(
        [
            "$inputs.object_approach",
            "$nodes.grasp.outputs.x",
            "$nodes.nope.outputs.pose",
            "$bad",
            "success",
            "failure",
            "default",
            "grasp",
            "transport",
        ]
    ),
)
json_value = st.recursive(
    json_leaf,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)


def _paths(doc, prefix=()):
    """Every (path) into a document, for mutation."""
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, (*prefix, i))


PATHS = [p for p in _paths(BASE) if p]


@st.composite
def mutated(draw):
    """The library's pick_and_place with 1-3 fields replaced, deleted or added."""
    doc = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(PATHS))
        node = doc
        try:
            for p in path[:-1]:
                node = node[p]
            action = draw(st.sampled_from(["set", "delete", "add"]))
            if action == "set":
                node[path[-1]] = draw(json_value)
            elif action == "delete" and isinstance(node, (dict, list)):
                del node[path[-1]]
            elif isinstance(node, dict):
                node[draw(st.text(min_size=1, max_size=8))] = draw(json_value)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier mutation removed the way there
    return doc


LEAVES = [
    None,
    True,
    -1,
    0,
    1e9,
    float("nan"),
    "",
    "x",
    "$inputs.object_approach",
    "$nodes.nope.outputs.pose",
    "success",
    "default",
    [],
    [1, 2],
    {},
    {"a": 1},
]


def _seeded_mutation(rng: random.Random) -> dict:
    """Like ``mutated()`` from a seeded generator (for the bus test, which hypothesis does not drive)."""
    doc = copy.deepcopy(BASE)
    for _ in range(rng.randint(1, 3)):
        path = rng.choice(PATHS)
        node = doc
        try:
            for p in path[:-1]:
                node = node[p]
            if rng.random() < 0.6:
                node[path[-1]] = copy.deepcopy(rng.choice(LEAVES))
            else:
                del node[path[-1]]
        except (KeyError, IndexError, TypeError):
            continue
    return doc


def _check(doc, inputs=None) -> list[str]:
    try:
        task = tasks.task_from_doc(doc, "fuzz.yaml")
    except tasks.TaskError as e:
        assert str(e).startswith("fuzz.yaml: ") and len(str(e)) > len("fuzz.yaml: ")
        return [str(e)]
    issues = tasks.validate(task, LIBRARY, VOCABS, inputs)
    for i in issues:
        assert i.file == "fuzz.yaml" and i.message, i
    return [str(i) for i in issues]


@pytest.mark.slow  # ~38 s of wall time here: `make test` kept under 15 min
@settings(max_examples=2500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_a_malformed_task_is_refused_with_a_reason_never_a_crash(doc):
    _check(doc)


@settings(max_examples=500, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(["object_approach", "place_approach", "carry_waypoints", "extra"]),
        json_value,
        max_size=4,
    )
)
def test_wrong_plan_inputs_are_named(inputs):
    found = _check(BASE, inputs)
    for name in ("object_approach", "place_approach"):
        if name not in inputs:
            assert f"fuzz.yaml:inputs.{name}: missing input {name!r} (pose)" in found


def test_the_broker_answers_hundreds_of_malformed_submissions_and_keeps_serving(cell):  # noqa: F811
    endpoint, session, fake, broker, _ = cell
    bus = Bus(session)
    docs = [_seeded_mutation(random.Random(k)) for k in range(150)]
    answered = 0
    for doc in docs:
        req = PlanSubmit(task_json=json.dumps(doc), embodiment="torso/right", inputs_json="{}")
        ans = bus.query(keys.broker_submit(CELL), req, PlanSubmitReply, timeout_s=10.0)
        assert not ans.accepted and ans.errors, doc  # no inputs given: never valid
        answered += 1
    for raw in (b"", b"{", b"[]", b"\xff\xfe", json.dumps({"task_json": 5}).encode()):
        replies = list(session.get(keys.broker_submit(CELL), payload=raw, timeout=10.0))
        assert replies and replies[0].err is not None, raw
        assert "malformed PlanSubmit" in replies[0].err.payload.to_string()
    assert answered == len(docs) and broker.proc.poll() is None
    good = mp(
        endpoint, "submit", "plans/pick_and_place.yaml", "--embodiment", "torso/right", *INPUTS, "--wait"
    )
    assert good.returncode == 0, good.stdout + good.stderr
