"""Tasks and plans (Sec. 3.2): event graphs of primitives and sub-tasks, loaded from ``plans/*.yaml``.

A *task* is a directed, labelled multigraph that may have cycles.  Its nodes run a primitive (by
abstract name, resolved against an embodiment's vocabulary) or another task of the plan library; its
edges are the events a node ends with, each leading to another node or to one of the task's declared
outcomes.  A sub-task's outcomes are the events its node emits in the parent.  File format (checked by
:data:`TASK_SCHEMA`, published as ``plans/task.schema.json``)::

    task: pick_and_place             # the file's stem
    description: Grasp an object, carry it, put it down (Fig. 3.1b).
    inputs:                          # bound by the plan (mp submit --input NAME=VALUE)
      object_approach: {type: pose, doc: hand pose above the object}
      carry_waypoints: {type: list, default: []}
    outcomes: [success, failure]     # the events this task emits as a sub-task
    start: to_object                 # default: the first node
    nodes:
      - id: to_object
        primitive: transport
        params: {target: $inputs.object_approach}
        on: {success: grasp, default: failure}
      - id: grasp
        primitive: grasp
        params: {approach: $nodes.to_object.outputs.pose}
        on: {success: success, default: failure}

Parameter values are literals, plan inputs (``$inputs.NAME``) or results of earlier nodes
(``$nodes.ID.outputs.KEY`` / ``$nodes.ID.measurements.KEY``), resolved at run time.  A node's result
that may not exist yet (a node not on every path to this one, or this node's own from its last visit)
needs a fallback, a JSON literal after ``|``: ``$nodes.back_off.outputs.start_position | null`` (in a
YAML flow mapping, a list fallback needs quotes).  ``on`` maps each event the node can emit to a node id
or an outcome; ``default`` catches the events not listed.
A primitive's ``preempted`` needs no edge: a cancel ends the whole plan ``preempted``.  A node in a
loop may bound its visits (``max_visits: 5``): entered a sixth time in one run of its task, it does
not run and emits ``max_visits`` instead, which needs an edge like any other event.

*Roles* let one plan use several embodiments (Fig. 3.18: one arm holds the bottle, the other turns
its cap).  A task declares ``roles: {holder: {doc: ...}, turner: {...}}`` and each node names the role
that runs it (``role: holder``); a node without one runs on the role ``main``, and a task that declares
no roles runs wholly on ``main``.  A sub-task's ``main`` is bound to its node's role; its other roles
keep their names.  A plan binds each role to an embodiment (``mp submit --embodiment holder=torso/left
--embodiment turner=torso/right``; a single ``--embodiment torso/right`` binds ``main``).

:func:`validate` checks a task before anything runs and returns every problem it finds as an
:class:`Issue` naming the file, the node and the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jsonschema
import yaml

PLANS_DIR = Path(__file__).resolve().parent.parent / "plans"
SCHEMA_PATH = PLANS_DIR / "task.schema.json"
ID_RE = r"^[a-z][a-z0-9_]*$"
DEFAULT_EVENT = "default"
#: The role of a node that names none (and of every node of a task that declares no roles).
DEFAULT_ROLE = "main"
#: Events no edge needs to name: a cancel ends the plan ``preempted``, whatever node is running.
IMPLICIT_EVENTS = ("preempted",)
#: The event of a node entered more than its ``max_visits`` times in one run of its task (it does not run).
MAX_VISITS_EVENT = "max_visits"
#: Input types, and what a value of each must be.
INPUT_TYPES = ("pose", "position", "number", "integer", "boolean", "string", "list", "any")
REF_RE = re.compile(
    r"^\$(inputs\.(?P<input>[a-z][a-z0-9_]*)"
    r"|nodes\.(?P<node>[a-z][a-z0-9_]*)\.(?P<part>outputs|measurements)\.(?P<key>[A-Za-z0-9_]+)"
    r"(\s*\|\s*(?P<fallback>\S.*))?)$"
)

TASK_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "https://github.com/manipulation-primitives/mp/plans/task.schema.json",
    "title": "Manipulation primitives task",
    "description": "A task of the plan library (Sec. 3.2): nodes (primitives or sub-tasks) and the events "
    "that link them. See common/tasks.py.",
    "type": "object",
    "additionalProperties": False,
    "required": ["task", "outcomes", "nodes"],
    "properties": {
        "task": {"type": "string", "pattern": ID_RE, "description": "the task's name (= the file's stem)"},
        "description": {"type": "string"},
        "inputs": {
            "type": "object",
            "description": "inputs the plan binds, by name",
            "propertyNames": {"pattern": ID_RE},
            "additionalProperties": {
                "type": "object",
                "additionalProperties": False,
                "required": ["type"],
                "properties": {
                    "type": {"enum": list(INPUT_TYPES)},
                    "default": {},
                    "doc": {"type": "string"},
                },
            },
        },
        "roles": {
            "type": "object",
            "description": "the embodiments a plan of this task binds, by role (a node's role: runs it)",
            "propertyNames": {"pattern": ID_RE},
            "additionalProperties": {
                "type": "object",
                "additionalProperties": False,
                "properties": {"doc": {"type": "string"}},
            },
        },
        "outcomes": {
            "type": "array",
            "minItems": 1,
            "uniqueItems": True,
            "items": {"type": "string", "pattern": ID_RE},
            "description": "the events the task emits when it ends (as a sub-task, its node's events)",
        },
        "start": {
            "type": "string",
            "pattern": ID_RE,
            "description": "first node (default: the first listed)",
        },
        "nodes": {
            "type": "array",
            "minItems": 1,
            "items": {
                "type": "object",
                "additionalProperties": False,
                "required": ["id", "on"],
                "oneOf": [{"required": ["primitive"]}, {"required": ["task"]}],
                "properties": {
                    "id": {"type": "string", "pattern": ID_RE},
                    "primitive": {
                        "type": "string",
                        "pattern": ID_RE,
                        "description": "abstract primitive name (grasp, transport, ...)",
                    },
                    "task": {"type": "string", "pattern": ID_RE, "description": "a task of the plan library"},
                    "role": {
                        "type": "string",
                        "pattern": ID_RE,
                        "description": "the role (embodiment) that runs the node; default 'main'",
                    },
                    "max_visits": {
                        "oneOf": [
                            {"type": "integer", "minimum": 1},
                            {"type": "string", "pattern": r"^\$inputs\.[a-z][a-z0-9_]*$"},
                        ],
                        "description": "entered more often than this (a loop), the node does not run and "
                        "emits 'max_visits' instead; a number, or $inputs.NAME (an integer input)",
                    },
                    "params": {
                        "type": "object",
                        "description": "literals, $inputs.NAME or "
                        "$nodes.ID.outputs.KEY / $nodes.ID.measurements.KEY (with | VALUE: a JSON fallback "
                        "while that node has no such result)",
                    },
                    "on": {
                        "type": "object",
                        "minProperties": 1,
                        "additionalProperties": {"type": "string", "pattern": ID_RE},
                        "description": "event -> next node id or outcome; 'default' for the rest",
                    },
                    "doc": {"type": "string"},
                },
            },
        },
    },
}


class TaskError(ValueError):
    """A task file that cannot be read or does not match the format."""


@dataclasses.dataclass(frozen=True)
class Issue:
    """One problem of a task: where (file, node, field) and what."""

    file: str
    node: str
    field: str
    message: str

    def __str__(self) -> str:
        where = ":".join(p for p in (self.file, self.node and f"node {self.node}", self.field) if p)
        return f"{where}: {self.message}"


@dataclasses.dataclass(frozen=True)
class Node:
    id: str
    primitive: str | None
    task: str | None
    params: Mapping[str, Any]
    on: Mapping[str, str]
    role: str | None = None
    max_visits: int | str | None = None  # a bound, or "$inputs.NAME"


@dataclasses.dataclass(frozen=True)
class Task:
    """A loaded task file."""

    name: str
    file: str
    description: str
    inputs: Mapping[str, Mapping[str, Any]]
    outcomes: tuple[str, ...]
    start: str
    nodes: tuple[Node, ...]
    roles: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=dict)

    def node(self, node_id: str) -> Node:
        return next(n for n in self.nodes if n.id == node_id)

    def role_names(self) -> set[str]:
        """The roles its nodes may name: the declared ones and ``main``."""
        return {DEFAULT_ROLE, *self.roles}


# ------------------------------------------------------------------ loading


def task_from_doc(doc: Any, file: str = "<plan>") -> Task:
    """A task from its parsed document (a YAML file's content).

    Raises:
        TaskError: the document does not match :data:`TASK_SCHEMA` (the path of the field named).
    """
    errors = sorted(jsonschema.Draft202012Validator(TASK_SCHEMA).iter_errors(doc), key=lambda e: list(e.path))
    if errors:
        e = errors[0]
        path = "/".join(str(p) for p in e.path) or "(top)"
        raise TaskError(f"{file}: {path}: {e.message}")
    nodes = tuple(
        Node(
            id=n["id"],
            primitive=n.get("primitive"),
            task=n.get("task"),
            params=dict(n.get("params") or {}),
            on=dict(n["on"]),
            role=n.get("role"),
            max_visits=n.get("max_visits"),
        )
        for n in doc["nodes"]
    )
    return Task(
        name=doc["task"],
        file=file,
        description=doc.get("description", ""),
        inputs=dict(doc.get("inputs") or {}),
        outcomes=tuple(doc["outcomes"]),
        start=doc.get("start", nodes[0].id),
        nodes=nodes,
        roles=dict(doc.get("roles") or {}),
    )


class _Yaml12Loader(yaml.SafeLoader):
    """YAML with 1.2's booleans: only true/false.  YAML 1.1 also reads on/off/yes/no as booleans, and
    every node's ``on:`` key would become ``True``."""


_Yaml12Loader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag != "tag:yaml.org,2002:bool"]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Yaml12Loader.add_implicit_resolver(
    "tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF")
)


def parse_yaml(text: str) -> Any:
    """Parse task YAML (1.2 booleans: ``on:`` stays a string key)."""
    return yaml.load(text, Loader=_Yaml12Loader)  # noqa: S506 -- a SafeLoader subclass


def load_task(path: str | Path) -> Task:
    """Read and parse a task file (format only; :func:`validate` checks the meaning)."""
    path = Path(path)
    try:
        doc = parse_yaml(path.read_text())
    except OSError as e:
        raise TaskError(f"{path}: cannot read: {e.strerror or e}") from e
    except yaml.YAMLError as e:
        raise TaskError(f"{path}: not YAML: {e}") from e
    return task_from_doc(doc, str(path))


class Library:
    """The tasks of a plan directory by name (``plans/<name>.yaml``); files that do not load are kept
    as errors, named when a task refers to them."""

    def __init__(self, directory: str | Path = PLANS_DIR, extra: Iterable[Task] = ()):
        self.tasks: dict[str, Task] = {}
        self.broken: dict[str, str] = {}
        for path in sorted(Path(directory).glob("*.yaml")):
            try:
                self.tasks[path.stem] = load_task(path)
            except TaskError as e:
                self.broken[path.stem] = str(e)
        for t in extra:
            self.tasks[t.name] = t

    def get(self, name: str) -> Task | None:
        return self.tasks.get(name)


# ------------------------------------------------------------------ values


def parse_ref(value: Any) -> re.Match | None:
    """The match of a ``$inputs...`` / ``$nodes...`` reference (its ``fallback`` group: the JSON text after
    ``|``, or None), or None for a literal."""
    return REF_RE.match(value) if isinstance(value, str) and value.startswith("$") else None


def ref_fallback(ref: re.Match) -> Any:
    """The value of a node reference's fallback (``$nodes... | VALUE``).

    Raises:
        ValueError: it is not JSON (the message names the text).
    """
    try:
        return json.loads(ref["fallback"])
    except json.JSONDecodeError as e:
        raise ValueError(f"fallback {ref['fallback']!r} is not a JSON value ({e.msg})") from None


def _finite_numbers(value: Any) -> bool:
    return isinstance(value, (list, tuple)) and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value
    )


def check_input_value(kind: str, value: Any) -> str:
    """'' if ``value`` is a valid value of input type ``kind``, else what is wrong."""
    if kind == "pose":
        if not (_finite_numbers(value) and len(value) == 7):
            return f"{value!r} is not a pose (7 finite numbers: x y z qw qx qy qz)"
        norm = math.sqrt(sum(v * v for v in value[3:]))
        return "" if abs(norm - 1.0) < 1e-3 else f"the quaternion of {value!r} has norm {norm:.4f}, not 1"
    if kind == "position":
        return (
            "" if _finite_numbers(value) and len(value) == 3 else f"{value!r} is not a position (3 numbers)"
        )
    if kind == "number":
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        return "" if ok else f"{value!r} is not a finite number"
    if kind == "integer":
        return (
            "" if isinstance(value, int) and not isinstance(value, bool) else f"{value!r} is not an integer"
        )
    if kind == "boolean":
        return "" if isinstance(value, bool) else f"{value!r} is not true or false"
    if kind == "string":
        return "" if isinstance(value, str) else f"{value!r} is not a string"
    if kind == "list":
        return "" if isinstance(value, (list, tuple)) else f"{value!r} is not a list"
    return ""


def check_param_value(spec: Mapping[str, Any], value: Any) -> str:
    """'' if a literal ``value`` fits a vocabulary parameter ``spec`` (type, range, choices), else why not.

    ``spec`` is one entry of a vocabulary document's ``params`` (``services.executor.vocabulary``):
    ``type`` one of ``float int bool str list[float] list[list[float]] list[Any]``, ``?`` when None is
    allowed.
    """
    kind = str(spec.get("type", "Any"))
    if kind.endswith("?"):
        if value is None:
            return ""
        kind = kind[:-1]
    lo, hi, unit = spec.get("min"), spec.get("max"), f" {spec['unit']}" if spec.get("unit") else ""

    def number(v: Any, what: str) -> str:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            return f"{what}{v!r} is not a finite number"
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            return f"{what}{v!r}{unit} is out of range [{lo}, {hi}]{unit}"
        return ""

    if kind == "float":
        return number(value, "")
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            return f"{value!r} is not an integer"
        return number(value, "")
    if kind == "bool":
        return "" if isinstance(value, bool) else f"{value!r} is not true or false"
    if kind == "str":
        if not isinstance(value, str):
            return f"{value!r} is not a string"
        choices = spec.get("choices") or []
        return "" if not choices or value in choices else f"{value!r} is not one of {choices}"
    if kind.startswith("list"):
        return _list_value(kind, value, number)
    return ""


def _list_value(kind: str, value: Any, number: Callable[[Any, str], str], path: str = "") -> str:
    """'' if ``value`` is a list of ``kind`` (``list[float]``, ``list[list[float]]``, ``list[Any]``), else
    why not, naming the item (``[1][2] = nan is not a finite number``)."""
    if not isinstance(value, (list, tuple)):
        return f"{path + ' = ' if path else ''}{value!r} is not a list"
    inner = kind[len("list["):-1]
    for i, v in enumerate(value):
        at = f"{path}[{i}]"
        why = (number(v, f"{at} = ") if inner == "float" else
               _list_value(inner, v, number, at) if inner.startswith("list") else "")
        if why:
            return why
    return ""


# ------------------------------------------------------------------ validation


def _entry_index(vocabularies: Sequence[Sequence[Mapping[str, Any]]]) -> dict[str, Mapping[str, Any]]:
    """Abstract name -> vocabulary entry (the first embodiment offering it)."""
    out: dict[str, Mapping[str, Any]] = {}
    for doc in vocabularies:
        for entry in doc:
            out.setdefault(entry["name"], entry)
    return out


def node_events(node: Node, entries: Mapping[str, Mapping[str, Any]], library: Library) -> list[str] | None:
    """The events a node can emit (None when its primitive or task is unknown)."""
    extra = [MAX_VISITS_EVENT] if node.max_visits is not None else []
    if node.primitive is not None:
        entry = entries.get(node.primitive)
        return None if entry is None else [e for e in entry["events"] if e not in IMPLICIT_EVENTS] + extra
    sub = library.get(node.task or "")
    return None if sub is None else list(sub.outcomes) + extra


def _successors(task: Task) -> dict[str, set[str]]:
    ids = {n.id for n in task.nodes}
    return {n.id: {t for t in n.on.values() if t in ids} for n in task.nodes}


def _reachable(start: str, succ: Mapping[str, set[str]]) -> set[str]:
    seen, stack = {start}, [start]
    while stack:
        for nxt in succ.get(stack.pop(), ()):
            if nxt not in seen:
                seen.add(nxt)
                stack.append(nxt)
    return seen


def dominators(task: Task) -> dict[str, set[str]]:
    """For each node reachable from the start, the nodes on every path from the start to it (itself too)."""
    succ = _successors(task)
    nodes = _reachable(task.start, succ)
    preds = {n: {p for p in nodes if n in succ[p]} for n in nodes}
    dom = {n: set(nodes) for n in nodes}
    dom[task.start] = {task.start}
    changed = True
    while changed:
        changed = False
        for n in nodes - {task.start}:
            new = {n} | (set.intersection(*(dom[p] for p in preds[n])) if preds[n] else set())
            if new != dom[n]:
                dom[n], changed = new, True
    return dom


def _includes(task: Task, library: Library, seen: tuple[str, ...] = ()) -> set[str]:
    """The tasks ``task`` includes, directly or through its sub-tasks."""
    out: set[str] = set()
    for n in task.nodes:
        if n.task and n.task not in seen:
            out.add(n.task)
            sub = library.get(n.task)
            if sub is not None:
                out |= _includes(sub, library, (*seen, n.task))
    return out


def validate(
    task: Task,
    library: Library,
    vocabularies: Sequence[Sequence[Mapping[str, Any]]],
    inputs: Mapping[str, Any] | None = None,
) -> list[Issue]:
    """Every problem of ``task`` before it runs, as :class:`Issue` s (empty: it may run).

    Args:
        task: the task.
        library: the plan library (its sub-tasks).
        vocabularies: the vocabulary documents of the embodiments it may run on (one list of entries
            each, as ``mp primitives --json`` gives them); a primitive is known if one of them has it.
        inputs: the plan's bound inputs, or None to check the task alone (no missing-input check).
    """
    issues: list[Issue] = []
    entries = _entry_index(vocabularies)

    def issue(node: str, fld: str, msg: str) -> None:
        issues.append(Issue(task.file, node, fld, msg))

    ids = [n.id for n in task.nodes]
    for dup in sorted({i for i in ids if ids.count(i) > 1}):
        issue(dup, "id", f"node id {dup!r} is used {ids.count(dup)} times")
    clash = sorted(set(ids) & set(task.outcomes))
    for c in clash:
        issue(c, "id", f"{c!r} is both a node and an outcome")
    if task.start not in ids:
        issue("", "start", f"start node {task.start!r} is not a node; nodes: {ids}")
        return issues
    doms = dominators(task)
    for node in task.nodes:
        _check_node(task, node, entries, library, doms, issue)
    _check_graph(task, issue)
    _check_recursion(task, library, issue)
    if inputs is not None:
        _check_inputs(task, inputs, issue)
    for name, spec in task.inputs.items():
        if "default" in spec:
            why = check_input_value(spec["type"], spec["default"])
            if why:
                issue("", f"inputs.{name}.default", why)
    return issues


def _check_node(task: Task, node: Node, entries, library: Library, doms, issue) -> None:
    ids = {n.id for n in task.nodes}
    if node.role is not None and node.role not in task.role_names():
        issue(node.id, "role", f"unknown role {node.role!r}; the task's roles: {sorted(task.role_names())}")
    events = node_events(node, entries, library)
    if node.primitive is not None and events is None:
        issue(node.id, "primitive", f"unknown primitive {node.primitive!r}; known: {sorted(entries)}")
    if node.task is not None and events is None:
        why = library.broken.get(node.task)
        issue(
            node.id,
            "task",
            f"task {node.task!r} does not load: {why}"
            if why
            else f"unknown task {node.task!r}; the library has: {sorted(library.tasks)}",
        )
    for event, target in node.on.items():
        if target not in ids and target not in task.outcomes:
            issue(
                node.id, f"on.{event}", f"{target!r} is neither a node nor an outcome {list(task.outcomes)}"
            )
        if events is not None and event != DEFAULT_EVENT and event not in events:
            issue(
                node.id,
                f"on.{event}",
                f"{node.primitive or node.task!r} cannot emit {event!r}; it emits {events}",
            )
    if events is not None and DEFAULT_EVENT not in node.on:
        missing = [e for e in events if e not in node.on]
        if missing:
            issue(node.id, "on", f"events {missing} go nowhere: give each a next node, or add 'default'")
    _check_max_visits(task, node, issue)
    spec = _param_specs(node, entries, library)
    for name, value in node.params.items():
        fld = f"params.{name}"
        if spec is not None and name not in spec:
            issue(node.id, fld, f"unknown parameter {name!r}; valid: {sorted(spec)}")
            continue
        ref = parse_ref(value)
        if isinstance(value, str) and value.startswith("$") and ref is None:
            issue(
                node.id,
                fld,
                f"{value!r} is not a reference: $inputs.NAME or $nodes.ID.outputs.KEY (or .measurements.KEY)",
            )
        elif ref is not None and ref["input"] and ref["input"] not in task.inputs:
            issue(node.id, fld, f"{value!r}: no input {ref['input']!r}; inputs: {sorted(task.inputs)}")
        elif ref is not None and ref["node"]:
            src = ref["node"]
            if src not in ids:
                issue(node.id, fld, f"{value!r}: no node {src!r}")
            elif ref["fallback"] is not None:
                try:
                    ref_fallback(ref)
                except ValueError as e:
                    issue(node.id, fld, f"{value!r}: {e}")
            elif src == node.id or src not in doms.get(node.id, {src}):
                issue(node.id, fld, f"{value!r}: node {src!r} has not run on every path to {node.id!r}; "
                      "give a fallback for the runs where it has not (`| VALUE`)")
        elif ref is None and spec is not None:
            why = (
                check_param_value(spec[name], value)
                if node.primitive
                else check_input_value(spec[name]["type"], value)
            )
            if why:
                issue(node.id, fld, why)
    if node.task is not None and spec is not None:
        for name, sub_spec in spec.items():
            if name not in node.params and "default" not in sub_spec:
                issue(node.id, "params", f"sub-task {node.task!r} needs input {name!r} ({sub_spec['type']})")


def _check_max_visits(task: Task, node: Node, issue) -> None:
    """A ``max_visits`` from an input needs an integer input of the task (the schema checks its form)."""
    ref = parse_ref(node.max_visits)
    if ref is None or not ref["input"]:
        return
    spec = task.inputs.get(ref["input"])
    if spec is None:
        issue(node.id, "max_visits",
              f"{node.max_visits!r}: no input {ref['input']!r}; inputs: {sorted(task.inputs)}")
    elif spec.get("type") != "integer":
        issue(node.id, "max_visits", f"{node.max_visits!r}: input {ref['input']!r} is a {spec.get('type')}, "
              "not an integer")
    elif "default" in spec and not (isinstance(spec["default"], int) and spec["default"] >= 1):
        issue(node.id, "max_visits", f"{node.max_visits!r}: the default {spec['default']!r} is not >= 1")


def _param_specs(node: Node, entries, library: Library) -> dict[str, Any] | None:
    """Parameter name -> vocabulary spec (primitive) or input spec (sub-task); None if unknown."""
    if node.primitive is not None:
        entry = entries.get(node.primitive)
        if entry is None:
            return None
        return {p["name"]: p for p in [*entry["params"], *entry.get("common_params", [])]}
    sub = library.get(node.task or "")
    return None if sub is None else dict(sub.inputs)


def _check_graph(task: Task, issue) -> None:
    succ = _successors(task)
    reach = _reachable(task.start, succ)
    for n in task.nodes:
        if n.id not in reach:
            issue(n.id, "", f"unreachable from the start node {task.start!r}")
    ends = {n.id for n in task.nodes if any(t in task.outcomes for t in n.on.values())}
    for n in task.nodes:
        if n.id in reach and not (_reachable(n.id, succ) & ends):
            issue(n.id, "on", f"no path from {n.id!r} to an outcome {list(task.outcomes)}: it can only loop")


def _check_recursion(task: Task, library: Library, issue) -> None:
    """A task that includes itself needs a way to its outcomes that does not go through that inclusion."""
    recursive = {
        n.id
        for n in task.nodes
        if n.task and (n.task == task.name or task.name in _includes(library.get(n.task) or task, library))
    }
    if not recursive:
        return
    succ = {k: v - recursive for k, v in _successors(task).items() if k not in recursive}
    if task.start in recursive:
        issue(task.start, "task", f"{task.name!r} starts by including itself: infinite recursion")
        return
    reach = _reachable(task.start, succ)
    exits = [n for n in task.nodes if n.id in reach and any(t in task.outcomes for t in n.on.values())]
    if not exits:
        issue(
            sorted(recursive)[0],
            "task",
            f"{task.name!r} includes itself with no path to an outcome that avoids the recursion",
        )


def _check_inputs(task: Task, inputs: Mapping[str, Any], issue) -> None:
    for name in sorted(set(inputs) - set(task.inputs)):
        issue("", f"inputs.{name}", f"unknown input {name!r}; the task takes {sorted(task.inputs)}")
    for name, spec in task.inputs.items():
        if name not in inputs:
            if "default" not in spec:
                issue("", f"inputs.{name}", f"missing input {name!r} ({spec['type']})")
            continue
        why = check_input_value(spec["type"], inputs[name])
        if why:
            issue("", f"inputs.{name}", why)


def sub_roles(sub: Task, node: Node, roles: Mapping[str, str]) -> dict[str, str]:
    """The role binding of sub-task ``sub`` included by ``node`` under the parent's binding ``roles``
    (task role -> plan role): its ``main`` is the node's role, its other roles keep their names."""
    def plan_role(r: str) -> str:
        return roles.get(r, r)

    return {**{r: plan_role(r) for r in sub.roles}, DEFAULT_ROLE: plan_role(node.role or DEFAULT_ROLE)}


def role_primitives(task: Task, library: Library, roles: Mapping[str, str] | None = None,
                    seen: tuple[str, ...] = ()) -> dict[str, set[str]]:
    """Plan role -> the abstract primitives run on it, through the sub-tasks too."""
    roles = dict(roles or {})
    out: dict[str, set[str]] = {}
    for n in task.nodes:
        if n.primitive:
            out.setdefault(roles.get(n.role or DEFAULT_ROLE, n.role or DEFAULT_ROLE), set()).add(n.primitive)
        sub = library.get(n.task or "")
        if sub is not None and sub.name not in seen:
            inner = role_primitives(sub, library, sub_roles(sub, n, roles), (*seen, task.name))
            for r, prims in inner.items():
                out.setdefault(r, set()).update(prims)
    return out


def parse_bindings(text: str) -> dict[str, str]:
    """``torso/right`` -> {main: torso/right}; ``holder=torso/left,turner=torso/right`` -> by role.

    Raises:
        ValueError: an empty entry, a role that is not an id, or a role bound twice.
    """
    out: dict[str, str] = {}
    for part in (p.strip() for p in text.split(",")):
        role, sep, emb = part.rpartition("=") if "=" in part else ("", "", part)
        role = role.strip() or DEFAULT_ROLE
        if not emb.strip():
            raise ValueError(f"embodiment binding {part!r}: no embodiment (ROLE=ROBOT/SIDE or ROBOT/SIDE)")
        if not re.match(ID_RE, role):
            raise ValueError(f"embodiment binding {part!r}: role {role!r} is not a lower-case id")
        if role in out:
            raise ValueError(f"embodiment binding: role {role!r} is bound twice ({out[role]}, {emb.strip()})")
        out[role] = emb.strip()
    return out


def check_bindings(task: Task, library: Library, bindings: Mapping[str, str],
                   vocabularies: Mapping[str, Sequence[Mapping[str, Any]]]) -> list[Issue]:
    """Every role the plan runs on is bound, no binding is left over, and each bound embodiment's
    vocabulary (``vocabularies``: embodiment -> document) has every primitive run on its role."""
    issues = []
    needs = role_primitives(task, library)
    for role in sorted(set(needs) - set(bindings)):
        issues.append(Issue(task.file, "", f"roles.{role}", f"role {role!r} is not bound to an embodiment "
                                                         f"(runs {sorted(needs[role])})"))
    for role in sorted(set(bindings) - set(needs)):
        issues.append(Issue(task.file, "", f"roles.{role}",
                            f"role {role!r} is bound to {bindings[role]} but no node runs on it; "
                            f"roles: {sorted(needs)}"))
    for role, prims in sorted(needs.items()):
        emb = bindings.get(role)
        if emb is None or emb not in vocabularies:
            continue
        have = {e["name"] for e in vocabularies[emb]}
        missing = sorted(prims - have)
        if missing:
            issues.append(Issue(task.file, "", f"roles.{role}",
                                f"{emb} cannot run {missing} (role {role!r}): "
                                f"its vocabulary has {sorted(have)}"))
    return issues


def needed_primitives(task: Task, library: Library, seen: tuple[str, ...] = ()) -> set[str]:
    """Every abstract primitive the task runs, through its sub-tasks too."""
    out = {n.primitive for n in task.nodes if n.primitive}
    for n in task.nodes:
        sub = library.get(n.task or "")
        if sub is not None and sub.name not in seen:
            out |= needed_primitives(sub, library, (*seen, task.name))
    return out


def schema_text() -> str:
    """The published JSON Schema, as written to :data:`SCHEMA_PATH`."""
    return json.dumps(TASK_SCHEMA, indent=2) + "\n"
