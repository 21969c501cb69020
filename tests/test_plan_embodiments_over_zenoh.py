"""One unchanged plan on three embodiments over real Zenoh: ``plans/pick_and_place.yaml`` on panda/arm and
torso/left, as on torso/right (``tests/test_primitives_over_zenoh.py``).

Each test starts its own cell (router, lockstep sim, the side's arm and hand drivers, its executor and a
recorder, each a subprocess) and runs the plan with ``mp plan run``; the cylinder must end standing at B.
A file of its own so that the slow suite's two workers share the bus suites evenly (``--dist loadfile``).
"""

from __future__ import annotations

import pytest

from tests.test_primitives_over_zenoh import pick_and_place_a_to_b, running_cell

pytestmark = pytest.mark.slow  # about 10 minutes of wall time on a shared 2-core machine


def test_the_same_pick_and_place_plan_moves_the_cylinder_on_the_panda(tmp_path):
    """The unchanged plans/pick_and_place.yaml on a second, different embodiment: panda/arm."""
    (tmp_path / "logs").mkdir()
    (tmp_path / "runs").mkdir()
    with running_cell("arm", tmp_path / "logs", tmp_path / "runs", robot="panda") as c:
        pick_and_place_a_to_b(c)


def test_the_same_pick_and_place_plan_moves_the_cylinder_on_the_left_arm(tmp_path):
    """The unchanged plans/pick_and_place.yaml on torso/left, the SDH2-like hand, with its pinch preshape."""
    (tmp_path / "logs").mkdir()
    (tmp_path / "runs").mkdir()
    with running_cell("left", tmp_path / "logs", tmp_path / "runs") as c:
        pick_and_place_a_to_b(c)
