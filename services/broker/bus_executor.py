"""The plan walk's :class:`~services.broker.runner.Executor` over the bus: one embodiment's executor.

Each primitive node becomes a ``run`` query to ``mp/<cell>/executor/<side>/run`` and a wait for its
result (``services.executor.cli.run_primitive``); a refusal (a parameter out of range once its
references resolved, a busy arm) ends the node with the event ``failure`` and the refusal's reason.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from typing import Any

import zenoh

from common.messages import PrimitiveFeedback
from services.broker.runner import NodeResult
from services.executor.cli import run_primitive, side_of


class BusExecutor:
    """Runs primitives on ``embodiment`` (``torso/right``, ...) through its executor on the bus.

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

    def run(self, primitive: str, params: Mapping[str, Any]) -> NodeResult:
        answer, result = run_primitive(
            self.session,
            self.cell,
            self.side,
            primitive,
            dict(params),
            self.wall_timeout_s,
            on_feedback=self.on_feedback,
        )
        self.last_execution_id = answer.execution_id
        if not answer.accepted:
            return NodeResult("failure", f"{self.embodiment} refused {primitive}: {answer.reason}")
        if result is None:
            return NodeResult(
                "failure",
                f"{primitive} on {self.embodiment}: no result within "
                f"{self.wall_timeout_s} s (execution {answer.execution_id})",
            )
        return NodeResult(
            result.event, result.message, dict(result.measurements), json.loads(result.outputs_json or "{}")
        )
