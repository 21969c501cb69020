"""The inputs of ``plans/empty_box.yaml`` from the box a person knows: where it is, how big, how high.

The box is the scenario's fixture (``common.scenario``: it is fixed to the table, as a person setting up
the task would measure it); the objects in it are not read.  Both the in-process test
(``tests/test_empty_box.py``) and ``make demo`` (``services.tools.demo``) compute the plan's inputs here.
"""

from __future__ import annotations

from collections.abc import Sequence

from common.geometry import down_rotation, rot_to_quat, yaw_of
from common.scenario import load_scenario

SCENARIO = "empty_box"
#: The pass-through box stays this far inside the box's walls, m (their inner faces would be clusters).
BOX_INSET_M = 0.015
#: The pass-through box reaches this far below the floor and above it, m.
BELOW_FLOOR_M, ABOVE_FLOOR_M = 0.02, 0.3
#: The approach's fingertips this far over the walls' top, m (the planner's clearance is 1 cm).
OVER_WALLS_M = 0.02
#: Where the objects go: this far beyond the box's -y wall, the hand at this height (base z), m.
PLACE_BESIDE_M, PLACE_Z_M = 0.15, 1.0
#: Where the hand waits while the camera looks: this far over the place approach, m.  At the place
#: approach itself the fingertips stand 10 cm over the table, where the objects put down pile up: an empty
#: hand sent there met a soup can's top 6 times running and the run ended (over the bus, Dec. 2026).
PARK_ABOVE_M = 0.15


def box_inputs(seed: int, hand_quat: Sequence[float]) -> dict:
    """The plan's inputs for the box of scenario ``empty_box`` drawn with ``seed``.

    Args:
        seed: the scenario's seed (also the seed of the plan's random pick).
        hand_quat: (4,) w, x, y, z: the hand's orientation in the base frame (e.g. at home); the place
            approach keeps its yaw, pointing down.

    Returns:
        ``box_min``, ``box_max`` (m, base frame), ``place_approach`` (7,), ``park`` (7,, over it by
        :data:`PARK_ABOVE_M`), ``walls`` (four transport
        obstacles), ``over_z`` and ``floor_z`` (m) and ``seed``: the inputs of ``plans/empty_box.yaml``.
    """
    box = load_scenario(SCENARIO, seed).box
    if box is None:
        raise ValueError(f"scenario {SCENARIO!r} seed {seed} has no box")
    x, y, z = box.pose[:3]
    ix, iy, h = box.inner_size
    w = box.wall
    floor = z + w
    rot = down_rotation(yaw_of(hand_quat))
    zc = z + (h + w) / 2
    y_place = y - iy / 2 - w - PLACE_BESIDE_M
    walls = [{"type": "box", "center": [x + sx * (ix / 2 + w / 2), y, zc],
              "half_size": [w / 2, iy / 2 + w, (h + w) / 2]} for sx in (-1, 1)] + \
            [{"type": "box", "center": [x, y + sy * (iy / 2 + w / 2), zc],
              "half_size": [ix / 2 + w, w / 2, (h + w) / 2]} for sy in (-1, 1)]
    return {"box_min": [x - ix / 2 + BOX_INSET_M, y - iy / 2 + BOX_INSET_M, floor - BELOW_FLOOR_M],
            "box_max": [x + ix / 2 - BOX_INSET_M, y + iy / 2 - BOX_INSET_M, floor + ABOVE_FLOOR_M],
            "place_approach": [x, y_place, PLACE_Z_M, *rot_to_quat(rot).tolist()],
            "park": [x, y_place, PLACE_Z_M + PARK_ABOVE_M, *rot_to_quat(rot).tolist()],
            "walls": walls, "over_z": z + h + w + OVER_WALLS_M, "floor_z": floor, "seed": seed}
