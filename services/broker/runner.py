"""Walk a plan's event graph: run each node, follow the event it ends with, bind its results.

The walk is a state machine over a stack of frames (the task being run, the node it is at, the
results of its nodes so far, its inputs): a sub-task node pushes a frame, a task's outcome pops it
and becomes the event of the node that included it.  :meth:`PlanRun.step` runs one primitive node
through an :class:`Executor` (the broker's is the bus; tests script one), so the broker can persist
the state between steps (:meth:`PlanRun.state` is JSON) and resume a plan from its last node.

References resolve at the moment a node starts: ``$inputs.NAME`` from the frame's inputs (or the
declared default), ``$nodes.ID.outputs.KEY`` / ``.measurements.KEY`` from the latest run of node
``ID`` in the same frame (in a cycle, the latest pass), or the reference's fallback (``| VALUE``) while
there is none.

Roles: each frame binds its task's roles to the plan's (``common.tasks.sub_roles``); a primitive node
runs on the plan role its own role maps to, passed to :meth:`Executor.run`.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable, Mapping
from typing import Any, Protocol

from common.tasks import (
    DEFAULT_EVENT,
    DEFAULT_ROLE,
    MAX_VISITS_EVENT,
    Library,
    Task,
    parse_ref,
    ref_fallback,
    sub_roles,
)

#: Node visits after which a plan is stopped as a runaway loop.
MAX_STEPS = 10_000


@dataclasses.dataclass(frozen=True)
class NodeResult:
    """How one primitive node ended."""

    event: str
    message: str = ""
    measurements: Mapping[str, float] = dataclasses.field(default_factory=dict)
    outputs: Mapping[str, Any] = dataclasses.field(default_factory=dict)


class Executor(Protocol):
    def run(self, primitive: str, params: Mapping[str, Any], role: str = DEFAULT_ROLE) -> NodeResult:
        """Run one primitive to its end (blocking) on the embodiment bound to the plan role ``role``."""


class PlanError(RuntimeError):
    """A plan that cannot go on: a reference with nothing behind it, an event with no edge."""


@dataclasses.dataclass(frozen=True)
class PlanEvent:
    """What the walk reports: kind ``entered`` (a node), ``event`` (a node's) or ``outcome`` (a task's)."""

    kind: str
    path: tuple[str, ...]  # task/node ids from the plan's task down
    name: str  # the node id, the event, or the outcome
    detail: str = ""


class PlanRun:
    """One plan's walk.

    Args:
        task: the plan's task.
        library: the plan library (sub-tasks).
        inputs: the plan's bound inputs.
        on_event: called with every :class:`PlanEvent`.
        state: a :meth:`state` to resume from (else the walk starts at the task's start node).
    """

    def __init__(
        self,
        task: Task,
        library: Library,
        inputs: Mapping[str, Any],
        on_event: Callable[[PlanEvent], None] | None = None,
        state: Mapping[str, Any] | None = None,
    ):
        self.library = library
        self.root = task
        self.on_event = on_event or (lambda e: None)
        if state is not None:
            self.frames = copy.deepcopy(list(state["frames"]))
            self.steps = int(state["steps"])
            self.outcome: str | None = state.get("outcome")
            self.message: str = state.get("message", "")
        else:
            self.frames = [self._frame(task, dict(inputs), {})]
            self.steps, self.outcome, self.message = 0, None, ""
            self._emit("entered", task.start)

    # -------------------------------------------------------------- state

    @staticmethod
    def _frame(task: Task, inputs: dict[str, Any], roles: dict[str, str]) -> dict[str, Any]:
        return {"task": task.name, "node": task.start, "inputs": inputs, "results": {}, "roles": roles}

    def state(self) -> dict[str, Any]:
        """The walk as JSON-ready data (to persist, and to resume with ``PlanRun(..., state=)``)."""
        return {
            "frames": copy.deepcopy(self.frames),
            "steps": self.steps,
            "outcome": self.outcome,
            "message": self.message,
        }

    def _task(self, frame: Mapping[str, Any]) -> Task:
        if frame["task"] == self.root.name:
            return self.root
        task = self.library.get(frame["task"])
        if task is None:
            raise PlanError(f"task {frame['task']!r} is not in the library")
        return task

    def _path(self) -> tuple[str, ...]:
        return tuple(f"{f['task']}/{f['node']}" for f in self.frames)

    def _emit(self, kind: str, name: str, detail: str = "") -> None:
        self.on_event(PlanEvent(kind, self._path(), name, detail))

    @property
    def current(self) -> tuple[str, str]:
        """(task, node) the walk is at."""
        return self.frames[-1]["task"], self.frames[-1]["node"]

    @property
    def done(self) -> bool:
        return self.outcome is not None

    # -------------------------------------------------------------- values

    def _max_visits(self, node, frame: Mapping[str, Any], task: Task) -> int | None:
        """The node's visit bound, its input resolved.

        Raises:
            PlanError: the input's value is not an integer >= 1.
        """
        if not isinstance(node.max_visits, str):
            return node.max_visits
        value = self.resolve({"max_visits": node.max_visits}, frame, task)["max_visits"]
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise PlanError(f"{task.name}: node {node.id!r}: max_visits = {node.max_visits} = {value!r}: "
                            "not an integer >= 1")
        return value

    def resolve(self, params: Mapping[str, Any], frame: Mapping[str, Any], task: Task) -> dict[str, Any]:
        """The node's parameters with every reference replaced by its value.

        Raises:
            PlanError: an input not bound and without default, or a node result that does not exist.
        """
        out = {}
        for name, value in params.items():
            ref = parse_ref(value)
            if ref is None:
                out[name] = value
            elif ref["input"]:
                key = ref["input"]
                if key in frame["inputs"]:
                    out[name] = frame["inputs"][key]
                elif "default" in task.inputs.get(key, {}):
                    out[name] = task.inputs[key]["default"]
                else:
                    raise PlanError(f"{task.name}: node {frame['node']!r}: {name} = {value}: input not bound")
            else:
                result = frame["results"].get(ref["node"])
                part = (result or {}).get(ref["part"], {})
                if (result is None or ref["key"] not in part) and ref["fallback"] is not None:
                    out[name] = ref_fallback(ref)
                elif result is None or ref["key"] not in part:
                    raise PlanError(
                        f"{task.name}: node {frame['node']!r}: {name} = {value}: node "
                        f"{ref['node']!r} has no {ref['part']} {ref['key']!r}"
                        + ("" if result is None else f" (it has {sorted(part)})")
                    )
                else:
                    out[name] = part[ref["key"]]
        return out

    # -------------------------------------------------------------- walking

    def step(self, executor: Executor) -> str | None:
        """Run the next primitive node (descending into sub-tasks first); the plan's outcome once it ends.

        Raises:
            PlanError: the plan cannot go on (the walk then stands at the failing node).
        """
        if self.done:
            return self.outcome
        self.steps += 1
        if self.steps > MAX_STEPS:
            return self._finish("failure", f"stopped after {MAX_STEPS} node visits: a runaway loop")
        frame = self.frames[-1]
        task = self._task(frame)
        node = task.node(frame["node"])
        visits = frame.setdefault("visits", {})
        visits[node.id] = visits.get(node.id, 0) + 1
        limit = self._max_visits(node, frame, task)
        if limit is not None and visits[node.id] > limit:
            self._emit("event", MAX_VISITS_EVENT, f"{node.id} entered {visits[node.id]} times (max {limit})")
            return self._follow(MAX_VISITS_EVENT)
        params = self.resolve(node.params, frame, task)
        if node.task is not None:
            sub = self.library.get(node.task)
            if sub is None:
                raise PlanError(f"{task.name}: node {node.id!r}: task {node.task!r} is not in the library")
            self.frames.append(self._frame(sub, params, sub_roles(sub, node, frame.get("roles") or {})))
            self._emit("entered", sub.start)
            return self.step(executor)
        role = node.role or DEFAULT_ROLE
        result = executor.run(node.primitive or "", params, (frame.get("roles") or {}).get(role, role))
        frame["results"][node.id] = {
            "event": result.event,
            "outputs": dict(result.outputs),
            "measurements": dict(result.measurements),
        }
        self._emit("event", result.event, result.message)
        if result.event == "preempted":
            return self._finish("preempted", result.message or "cancelled")
        return self._follow(result.event)

    def _follow(self, event: str) -> str | None:
        """Take the edge of ``event`` out of the current node; pop finished frames."""
        while True:
            frame = self.frames[-1]
            task = self._task(frame)
            node = task.node(frame["node"])
            target = node.on.get(event, node.on.get(DEFAULT_EVENT))
            if target is None:
                raise PlanError(f"{task.name}: node {node.id!r} ended with {event!r}, which has no edge")
            if target not in task.outcomes:
                frame["node"] = target
                self._emit("entered", target)
                return None
            self._emit("outcome", target)
            if len(self.frames) == 1:
                return self._finish(target, f"{task.name} ended {target!r}")
            self.frames.pop()
            event = target  # the sub-task's outcome is its node's event in the parent
            self._emit("event", event, f"sub-task {task.name}")

    def _finish(self, outcome: str, message: str) -> str:
        self.outcome, self.message = outcome, message
        return outcome

    def run(self, executor: Executor) -> str:
        """Step until the plan ends; its outcome."""
        while not self.done:
            self.step(executor)
        return self.outcome or ""
