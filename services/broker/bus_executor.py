"""The plan walk's :class:`~services.broker.runner.Executor` over the bus: one embodiment's executor.

Each primitive node becomes a ``run`` query to ``mp/<cell>/executor/<side>/run`` and a wait for its
result; a refusal (a parameter out of range once its references resolved, a busy arm) ends the node
with the event ``failure`` and the refusal's reason, and so does an executor lost mid-primitive.
"""

from __future__ import annotations

import json
import queue
import uuid
from collections.abc import Callable, Mapping
from typing import Any

import zenoh

from common import codec, keys
from common.messages import PrimitiveFeedback, PrimitiveResult, RunReply, RunRequest
from common.service import Bus
from services.broker.runner import NodeResult
from services.executor.cli import side_of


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
    """

    def __init__(
        self,
        session: zenoh.Session,
        cell: str,
        embodiment: str,
        wall_timeout_s: float = 600.0,
        on_feedback: Callable[[PrimitiveFeedback], None] | None = None,
    ):
        self.session, self.cell, self.embodiment = session, cell, embodiment
        self.side = side_of(embodiment)
        self.wall_timeout_s = wall_timeout_s
        self.on_feedback = on_feedback
        self.last_execution_id = ""
        self.token = keys.alive(cell, f"executor-{self.side}")

    def run(self, primitive: str, params: Mapping[str, Any]) -> NodeResult:
        bus = Bus(self.session)
        ex_id = uuid.uuid4().hex[:12]
        self.last_execution_id = ex_id
        results: queue.Queue = queue.Queue()

        def on_result(msg: PrimitiveResult, _key: str) -> None:
            if msg.execution_id == ex_id:
                results.put(msg)

        def on_token(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.DELETE:
                results.put(LOST)

        subs = [
            bus.subscribe(keys.executor_result(self.cell, self.side), PrimitiveResult, on_result),
            self.session.liveliness().declare_subscriber(self.token, on_token),
        ]
        if self.on_feedback is not None:
            subs.append(
                bus.subscribe(
                    keys.executor_feedback(self.cell, self.side),
                    PrimitiveFeedback,
                    lambda m, _k: m.execution_id == ex_id and self.on_feedback(m),
                )
            )
        try:
            request = RunRequest(
                primitive=primitive, params_json=json.dumps(dict(params)), execution_id=ex_id
            )
            try:
                answer = bus.query(keys.executor_run(self.cell, self.side), request, RunReply, timeout_s=10.0)
            except (TimeoutError, RuntimeError, codec.CodecError) as e:
                return NodeResult("failure", f"executor-{self.side} did not take {primitive}: {e}")
            if not answer.accepted:
                return NodeResult("failure", f"{self.embodiment} refused {primitive}: {answer.reason}")
            try:
                result = results.get(timeout=self.wall_timeout_s)
            except queue.Empty:
                return NodeResult(
                    "failure",
                    f"{primitive} on {self.embodiment}: no result within "
                    f"{self.wall_timeout_s} s (execution {ex_id})",
                )
            if result is LOST:
                return NodeResult(
                    "failure",
                    f"executor-{self.side} was lost (its liveliness token went away) "
                    f"while it ran {primitive} (execution {ex_id})",
                    outputs={"lost_executor": f"executor-{self.side}"},
                )
            return NodeResult(
                result.event,
                result.message,
                dict(result.measurements),
                json.loads(result.outputs_json or "{}"),
            )
        finally:
            for sub in subs:
                sub.undeclare()


LOST = object()  # put on the result queue when the executor's liveliness token goes away
