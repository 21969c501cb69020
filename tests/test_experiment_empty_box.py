"""The in-process empty_box run of the experiments and benches (``services/experiment/empty_box.py``): the
real plan, perception and sim, with a supervisor that reads the truth between nodes."""

from __future__ import annotations

import mujoco
import pytest

from services.experiment.empty_box import EMPTY, run_empty_box

SEED = 1


def _empty_the_box(cell) -> None:
    """Take every object out of the box by hand (the test's, onto the table beside it)."""
    m, d = cell.world.model, cell.world.data
    for i, ob in enumerate(cell.world.truth().objects):
        adr = m.jnt_qposadr[m.body_jntadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, ob.name)]]
        d.qpos[adr:adr + 3] = [0.3 + 0.1 * i, -0.45, 0.8]
    mujoco.mj_forward(m, d)
    cell.settle(0.5)


def assert_attempts_judged(per_attempt, objects: int, left: list, removed: int) -> None:
    """The supervisor's count: each attempt's objects before it never rise, an attempt took something out
    when the next (or the end) found fewer in the box (one grasp may take two: 5 out in 4 attempts over the
    bus, Dec. 2026), and the objects out are those no longer in the box."""
    befores = [b for b, _ in per_attempt] + [len(left)]
    assert not per_attempt or per_attempt[0][0] == objects, per_attempt
    pairs = list(zip(befores, befores[1:], strict=False))
    assert all(a >= b for a, b in pairs), per_attempt
    assert [bool(r) for _, r in per_attempt] == [a > b for a, b in pairs], per_attempt
    assert removed == objects - len(left)


def test_the_supervisor_stops_a_plan_once_the_box_is_empty():
    r = run_empty_box(SEED, "random", prepare=_empty_the_box)
    assert (r["outcome"], r["objects"], r["attempts"], r["empty"]) == ("preempted", 0, 0, True), r
    assert EMPTY in r["message"]


@pytest.mark.slow
def test_a_random_run_bounded_by_its_attempts_counts_each():
    nodes = []
    r = run_empty_box(SEED, "random", max_attempts=2,
                      on_node=lambda name, res: nodes.append((name, res.event)))
    assert r["objects"] == 5 and r["attempts"] == len(r["per_attempt"]) <= 2, r
    assert [n for n, _ in nodes].count("approach_vector") == 2  # the third look is max_visits: not run
    assert_attempts_judged(r["per_attempt"], r["objects"], r["left"], r["removed"])
    assert r["outcome"] == ("preempted" if r["empty"] else "failure"), r
    assert r["sim_s"] > 0 and r["wall_s"] > 0
