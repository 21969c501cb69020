"""The plan walk's :class:`~services.broker.runner.Executor` over the bus: one embodiment's executor.

Each primitive node becomes a ``run`` query to ``mp/<cell>/executor/<side>/run`` and a wait for its
result; a refusal (a parameter out of range once its references resolved, a busy arm) ends the node
with the event ``failure`` and the refusal's reason, and so does an executor lost mid-primitive.

Before it sends a ``run`` the executor calls ``on_start(execution_id)`` (the broker persists the id
then); a broker restarted mid-primitive builds it with ``resume=execution_id``, and the first node it
runs waits for that execution's result (``execution`` query) instead of starting it again.
"""

from __future__ import annotations

import json
import threading
import uuid
from collections.abc import Callable, Mapping
from typing import Any

import zenoh

from common import codec, keys
from common.messages import PrimitiveFeedback
from common.tasks import DEFAULT_ROLE
from services.broker.runner import NodeResult
from services.executor.cli import attach_execution, run_primitive, side_of


class BusExecutor:
    """Runs primitives on ``embodiment`` (``torso/right``, ...) through its executor on the bus.

    While a primitive runs it watches the executor's liveliness token (``alive/executor-<side>``):
    an executor that dies mid-primitive ends the node at once with the event ``failure`` and a message
    naming it (the arm driver's watchdog stops the arm when its commands stop).

    Args:
        session: an open Zenoh session.
        cell: the cell name.
        embodiment: the embodiment's name.
        wall_timeout_s: wall seconds to wait for one primitive's result.
        on_feedback: called with the executor's feedback while a primitive runs.
        on_start: called with the execution id just before a primitive is sent.
        resume: the id of an execution already started: the first :meth:`run` waits for it.
    """

    def __init__(
        self,
        session: zenoh.Session,
        cell: str,
        embodiment: str,
        wall_timeout_s: float = 600.0,
        on_feedback: Callable[[PrimitiveFeedback], None] | None = None,
        on_start: Callable[[str], None] | None = None,
        resume: str = "",
    ):
        self.session, self.cell, self.embodiment = session, cell, embodiment
        self.side = side_of(embodiment)
        self.wall_timeout_s = wall_timeout_s
        self.on_feedback = on_feedback
        self.last_execution_id = ""
        self.on_start = on_start or (lambda _id: None)
        self.resume = resume
        self.name = keys.service("executor", self.side)
        self.token = keys.alive(cell, self.name)

    def run(self, primitive: str, params: Mapping[str, Any], role: str = DEFAULT_ROLE) -> NodeResult:
        lost = threading.Event()

        def on_token(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.DELETE:
                lost.set()

        ex_id, attach = (self.resume, True) if self.resume else (uuid.uuid4().hex[:12], False)
        self.resume, self.last_execution_id = "", ex_id
        watch = self.session.liveliness().declare_subscriber(self.token, on_token)
        try:
            if attach:
                answer, result = attach_execution(
                    self.session,
                    self.cell,
                    self.side,
                    ex_id,
                    self.wall_timeout_s,
                    on_feedback=self.on_feedback,
                    abort=lost,
                )
            else:
                self.on_start(ex_id)
                answer, result = run_primitive(
                    self.session,
                    self.cell,
                    self.side,
                    primitive,
                    dict(params),
                    self.wall_timeout_s,
                    on_feedback=self.on_feedback,
                    execution_id=ex_id,
                    abort=lost,
                )
        except (TimeoutError, RuntimeError, codec.CodecError) as e:
            return NodeResult("failure", f"{self.name} did not take {primitive}: {e}")
        finally:
            watch.undeclare()
        if not answer.accepted:
            return NodeResult("failure", f"{self.embodiment} refused {primitive}: {answer.reason}")
        if result is not None:
            return NodeResult(
                result.event,
                result.message,
                dict(result.measurements),
                json.loads(result.outputs_json or "{}"),
            )
        if lost.is_set():
            return NodeResult(
                "failure",
                f"{self.name} was lost (its liveliness token went away) "
                f"while it ran {primitive} (execution {ex_id})",
                outputs={"lost_executor": self.name},
            )
        return NodeResult(
            "failure",
            f"{primitive} on {self.embodiment}: no result within {self.wall_timeout_s} s (execution {ex_id})",
        )


class RoleExecutor:
    """A plan's executor over several embodiments: each node goes to the one bound to its role.

    Args:
        executors: plan role -> the :class:`BusExecutor` of the embodiment bound to it.
    """

    def __init__(self, executors: Mapping[str, BusExecutor]):
        self.executors = dict(executors)

    def run(self, primitive: str, params: Mapping[str, Any], role: str = DEFAULT_ROLE) -> NodeResult:
        executor = self.executors.get(role)
        if executor is None:
            return NodeResult(
                "failure", f"role {role!r} is bound to no embodiment; bound: {sorted(self.executors)}"
            )
        return executor.run(primitive, params, role)
