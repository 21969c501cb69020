"""Taxel geometry in the hand frame, from a private MjModel used for kinematics only.

The driver never reads the sim's MjData: it sets the hand joints it received in
a :class:`~common.messages.HandHwState` into its own MjData, runs
``mj_kinematics`` and reads the taxel sites relative to the ``{side}_hand_frame``
site.  Arm joints stay at their defaults, which does not matter because the
hand frame and the taxels both ride on the same flange.
"""

from __future__ import annotations

import mujoco
import numpy as np

from services.hand.hands import HandLayout


class TactileKinematics:
    """Hand-frame positions of the taxels at a given hand joint configuration.

    Args:
        model: an MjModel holding the hand (the cell); only its kinematics is used.
        layout: the hand bound to ``model``.
    """

    def __init__(self, model: mujoco.MjModel, layout: HandLayout):
        self.model, self.layout = model, layout
        self.data = mujoco.MjData(model)
        self._qpos_of = {n: a for n, a in zip(layout.joint_names, layout.joint_qpos, strict=True)}
        self._names_seen: tuple[str, ...] | None = None
        self._from = self._to = np.zeros(0, int)
        mujoco.mj_kinematics(model, self.data)

    def set_joints(self, names: tuple[str, ...], q: np.ndarray) -> None:
        """Set hand joints by name (rad) and run the kinematics; unknown names are ignored."""
        if names != self._names_seen:  # the same names every tick: their addresses once
            pairs = [(i, self._qpos_of[n]) for i, n in enumerate(names) if n in self._qpos_of]
            self._names_seen = names
            self._from, self._to = np.array([i for i, _ in pairs], int), np.array([a for _, a in pairs], int)
        if len(q) != len(names):
            raise ValueError(f"{len(q)} joint values for {len(names)} names")
        self.data.qpos[self._to] = np.asarray(q, dtype=float)[self._from]
        mujoco.mj_kinematics(self.model, self.data)

    def _to_hand(self, world: np.ndarray) -> np.ndarray:
        """(n, 3) world points -> (n, 3) hand-frame points, m."""
        site = self.layout.hand_site
        origin = self.data.site_xpos[site]
        rot = self.data.site_xmat[site].reshape(3, 3)
        return (np.asarray(world) - origin) @ rot

    def taxels_in_hand(self, finger: str, count: int | None = None) -> np.ndarray:
        """(count, 3) taxel centres of ``finger``'s grid in the hand frame (m), row-major.

        Args:
            finger: the finger.
            count: the first ``count`` taxels (a state carrying the fingertip rows only); None = all.
        """
        ids = list(self.layout.pads[finger].site_ids)[:count]
        return self._to_hand(self.data.site_xpos[ids])

    def pad_lever(self, finger: str, act: int) -> float:
        """Distance (m) from the axis of actuated joint ``act`` to the centre of ``finger``'s fingertip pad.

        A prismatic joint's force reaches the pad unchanged: its lever is 1 (the effort is in N,
        not N m), so that ``effort = lever * force`` holds for both joint types.
        """
        jid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, self.layout.act_joints[act])
        if self.model.jnt_type[jid] == mujoco.mjtJoint.mjJNT_SLIDE:
            return 1.0
        anchor, axis = self.data.xanchor[jid], self.data.xaxis[jid]
        pad = self.layout.pads[finger]
        centre = self.data.site_xpos[list(pad.site_ids[:pad.tip_taxels])].mean(axis=0)
        r = centre - anchor
        return float(np.linalg.norm(r - np.dot(r, axis) * axis))


def centroid(positions: np.ndarray, pressures: np.ndarray) -> np.ndarray | None:
    """Pressure-weighted mean (3,) of (n, 3) taxel positions; None when nothing presses."""
    w = np.maximum(np.asarray(pressures, dtype=float), 0.0)  # np.clip(.., 0, None), without its wrapper
    total = w.sum()
    if total <= 0.0:
        return None
    return (w @ np.asarray(positions, dtype=float)) / total
