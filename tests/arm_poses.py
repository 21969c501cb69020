"""Arm configurations for the arm tests, found in the current cell model rather than hard-coded.

The cell's geometry (mounts, table, home pose) belongs to the models; a test that needs "a bent,
well-conditioned pose the arm can reach from home without touching anything" searches for one, with
a fixed seed, in the model it runs against.
"""

from __future__ import annotations

import mujoco
import numpy as np

from common.cell import arm_device
from services.arm.kinematics import ArmKinematics

#: The pose's Jacobian has no singular value below this (m/s per rad/s): the DLS is undamped there.
MIN_SINGULAR_VALUE = 0.1
PATH_CHECKS = 25  # collision checks along the joint-space line from home...
PATH_FREE_FROM = 0.25  # ... from this fraction of the way on


def arm_bodies(model: mujoco.MjModel, side: str) -> np.ndarray:
    """(nbody,) bool: the bodies of one arm, its mount's subtree (links, FT body, hand)."""
    mount = arm_device(model, side).mount_body
    inside = np.zeros(model.nbody, dtype=bool)
    for b in range(model.nbody):
        a = b
        while a > 0 and a != mount:
            a = int(model.body_parentid[a])
        inside[b] = a == mount
    return inside


def arm_contacts(model: mujoco.MjModel, data: mujoco.MjData, bodies: np.ndarray) -> int:
    """How many of ``data``'s contacts involve one of ``bodies`` (bool mask)."""
    geoms = [(data.contact[i].geom1, data.contact[i].geom2) for i in range(data.ncon)]
    return sum(1 for g1, g2 in geoms if bodies[model.geom_bodyid[g1]] or bodies[model.geom_bodyid[g2]])


def _touches(model: mujoco.MjModel, data: mujoco.MjData, qpos_adr, bodies, q) -> bool:
    data.qpos[:] = model.qpos0
    data.qpos[qpos_adr] = q
    mujoco.mj_forward(model, data)
    return arm_contacts(model, data, bodies) > 0


def reachable_pose(model: mujoco.MjModel, kin: ArmKinematics, seed: int = 0, spread_rad: float = 0.8,
                   tries: int = 2000) -> np.ndarray:
    """A well-conditioned configuration reached from home along a straight joint line without contact.

    Only contacts of this arm (its links and hand) count.

    Args:
        model: the cell as the sim runs it.
        kin: the arm's kinematics.
        seed: the search's seed (same seed, same model -> same pose).
        spread_rad: how far from home each joint may be.

    Returns:
        (7,) rad.
    """
    dev = arm_device(model, kin.side)
    data = mujoco.MjData(model)
    adr = list(dev.qpos_adr)
    bodies = arm_bodies(model, kin.side)
    home = np.array(dev.home_q, dtype=float)
    rng = np.random.default_rng(seed)
    lo, hi = kin.lower + 0.2, kin.upper - 0.2
    for _ in range(tries):
        q = np.clip(home + rng.uniform(-spread_rad, spread_rad, 7), lo, hi)
        if np.linalg.svd(kin.jacobian(q), compute_uv=False)[-1] < MIN_SINGULAR_VALUE:
            continue
        # the start is where the sim puts the arm (touching or not): the rest of the way must be free
        path = np.linspace(PATH_FREE_FROM, 1.0, PATH_CHECKS)
        if not any(_touches(model, data, adr, bodies, home + s * (q - home)) for s in path):
            return q
    raise AssertionError(f"no reachable well-conditioned pose of the {kin.side} arm in {tries} tries")


def best_direction(kin: ArmKinematics, q) -> np.ndarray:
    """(3,) unit linear direction the hand moves most easily at ``q`` (upward-leaning sign)."""
    u, _, _ = np.linalg.svd(kin.jacobian(q)[:3])
    d = u[:, 0]
    return d if d[2] >= 0 else -d
