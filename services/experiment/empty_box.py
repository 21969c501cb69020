"""One run of the empty-the-box task (Sec. 3.4.3, Table 3.6) in process, judged by a supervisor.

``plans/empty_box.yaml`` walked by the broker's own runner (:class:`services.broker.runner.PlanRun`) on the
in-process cell (:class:`services.executor.harness.InProcessCell`), perception on its rendered head camera
(:class:`services.perception.local.LocalPerception`).  The chapter's random strategy never says the box is
empty: "the end of the whole process is determined by a human supervisor".  Here the supervisor reads the
sim's ground truth after every node and, once no object is left in the box, preempts the plan before its
next node (the strategies that end by themselves are stopped the same way, so every strategy's run ends
when the box is empty).  The truth reaches only the supervisor, never the plan.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

from common import tasks
from services.broker.runner import NodeResult, PlanRun
from services.executor import vocabulary
from services.executor.harness import InProcessCell
from services.experiment.box_truth import box_judge
from services.perception.local import LocalPerception
from services.tools.box_inputs import BELOW_FLOOR_M, box_inputs

#: The supervisor's word for a preempted plan.
EMPTY = "supervisor: the box is empty"
#: Attempts (looks) allowed per strategy by default: the chapter averaged 7.1 (vision) and 30.5 / 32.8
#: (random / exploration) attempts for five objects; vision as plans/empty_box.yaml's default (24: with 16,
#: seed 0 had 4 objects out by the 9th and spent the last 7 on the toy hammer, Dec. 2026).
MAX_ATTEMPTS = {"vision": 24, "random": 80, "exploration": 80}


@dataclasses.dataclass
class Attempt:
    """One grasp attempt: sim time at its start (s), objects in the box then, and whether one left."""
    sim_s: float
    objects_before: int
    removed: bool = False


class Supervisor:
    """The plan's executor, with the supervisor between its nodes: counts the grasp attempts (and whether
    each took an object out) and preempts the plan once the box is empty.

    Args:
        run_node: runs one primitive node ``(primitive, params, role) -> NodeResult`` (the in-process cell,
            or the cell's executor over the bus).
        left: the names of the objects still in the box (from the truth: the supervisor's eyes only).
        now_s: the sim time, s.
        on_node: called with (primitive, NodeResult) after every node.
    """

    def __init__(self, run_node, left, now_s, on_node=None):
        self.run_node, self.left, self.now_s = run_node, left, now_s
        self.attempts: list[Attempt] = []
        self.on_node = on_node or (lambda name, result: None)

    def run(self, primitive: str, params: dict[str, Any], role: str = "main") -> NodeResult:
        left = self.left()
        if not left:
            return NodeResult("preempted", EMPTY)
        if primitive == "grasp":
            self._judge_last(left)
            self.attempts.append(Attempt(self.now_s(), len(left)))
        result = self.run_node(primitive, params, role)
        self.on_node(primitive, result)
        return result

    def _judge_last(self, left: list[str]) -> None:
        if self.attempts and not self.attempts[-1].removed:
            self.attempts[-1].removed = len(left) < self.attempts[-1].objects_before

    def finish(self) -> list[str]:
        """The objects left at the end (the last attempt judged on them)."""
        left = self.left()
        self._judge_last(left)
        return left


def run_empty_box(seed: int, strategy: str = "vision", max_attempts: int | None = None, error: str = "none",
                  side: str = "right", on_node=None, prepare=None) -> dict[str, Any]:
    """Walk the empty_box plan once with one strategy; the supervisor's verdict.

    Args:
        seed: the scenario's seed (the objects' layout) and the plan's.
        strategy: ``vision``, ``random`` or ``exploration`` (Sec. 3.4.3).
        max_attempts: looks before the plan fails; None: :data:`MAX_ATTEMPTS` of the strategy.
        error: the chapter's approach error (``none``, ``sec_3_4_1``, ``sec_3_4_2``).
        side: the arm.
        on_node: called with (primitive, NodeResult) after every node, e.g. to print progress.
        prepare: called with the cell before the run (a test's change of the scene).

    Returns:
        ``strategy``, ``seed``, ``objects`` (in the box at the start), ``removed``, ``empty`` (bool),
        ``attempts`` (grasp nodes run), ``per_attempt`` (list of (objects before, removed)), ``outcome``
        and ``message`` of the plan, ``sim_s``, ``wall_s``.
    """
    t0 = time.monotonic()
    cell = InProcessCell("empty_box", seed=seed)
    if prepare is not None:
        prepare(cell)
    judge = box_judge(seed)
    port = LocalPerception(cell.world)
    try:
        emb = dataclasses.replace(cell.embodiment(side), queries=port)
        registry = vocabulary.build(emb).registry

        def run_node(primitive: str, params: dict[str, Any], role: str) -> NodeResult:
            o = cell.run(side, registry.create(primitive, params, emb)).outcome
            return NodeResult(o.event, o.message, dict(o.measurements), dict(o.outputs))

        ex = Supervisor(run_node, lambda: judge.inside(cell.world.truth()),
                        lambda: cell.world.stamp_ns * 1e-9, on_node)
        n = len(ex.left())
        walk = PlanRun(*plan_of(plan_inputs(seed, strategy, cell.tick_of(side).arm.ee_pose[3:], max_attempts,
                                            error)))
        outcome = walk.run(ex)
        left = ex.finish()
    finally:
        port.close()
    return {"strategy": strategy, "seed": seed, "objects": n, "removed": n - len(left), "empty": not left,
            "left": left, "attempts": len(ex.attempts),
            "per_attempt": [(a.objects_before, a.removed) for a in ex.attempts],
            "outcome": outcome, "message": walk.message, "sim_s": cell.world.stamp_ns * 1e-9,
            "wall_s": time.monotonic() - t0}


def plan_inputs(seed: int, strategy: str, hand_quat, max_attempts: int | None = None, error: str = "none"
                ) -> dict[str, Any]:
    """``plans/empty_box.yaml``'s inputs for the box of seed ``seed`` (its known geometry, not the truth) and
    the strategy; ``hand_quat`` (4,) the hand's orientation at home."""
    inputs = box_inputs(seed, hand_quat)
    inputs.update(strategy=strategy, error=error, floor_z=inputs["box_min"][2] + BELOW_FLOOR_M,
                  max_attempts=max_attempts or MAX_ATTEMPTS[strategy])
    return inputs


def plan_of(inputs: dict[str, Any]) -> tuple:
    """(task, library, inputs): :class:`PlanRun`'s arguments for the empty_box plan."""
    lib = tasks.Library()
    return lib.get("empty_box"), lib, inputs
