"""What the hand touched, rebuilt from a trace: ``mp trace contacts``.

A trace holds the arm's and the hand's joints at the control rate and the objects' true poses, but not
which geoms touched: a sweep's contact on a finger's outside (no taxels) shows only as a wrist wrench, and
a grasp that closed on nothing shows no contact at all.  This module builds the trace's cell again in
MuJoCo (its scenario and seed, from the recorder's ``run`` metadata), poses it at an instant from the
recorded joints and truth, and lists the contacts of the hand's geoms there, with a small margin so that a
near miss shows as a positive distance.  Evaluation only: the primitives never see the truth.

Examples::

    mp trace contacts runs/t.mcap --at 812.4                # the hand's contacts 812.4 s into the sim
    mp trace contacts runs/t.mcap --primitive grasp          # each grasp's first touch (or its end)
"""

from __future__ import annotations

import bisect
import json
from dataclasses import asdict, dataclass

import mujoco
import numpy as np

from common import keys
from services.recorder.reading import Trace

NS_PER_S = 1e9
#: Geoms of the hand this near another are listed (m): a fingertip landing on an object's top is often
#: 1-2 mm off it at the recorded instant (the states are 7 ms apart, the truth 70 ms).
DEFAULT_MARGIN_M = 0.003


@dataclass(frozen=True)
class Contact:
    """Where a hand geom meets another (MuJoCo's contact points between the two, merged).

    Attributes:
        hand_geom: the hand's geom (``right_f3_dist_geom``).
        other_geom: the other geom (``sponge/sponge``, ``box_wall_xp``).
        other_body: its body (``obj_sponge``, ``box``).
        distance_m: the least signed distance of its points, m: negative when they overlap.
        position: the middle of its points, (3,) m, world frame.
        points: how many contact points MuJoCo found between the two (a box on a box: up to 4 or more).
    """
    hand_geom: str
    other_geom: str
    other_body: str
    distance_m: float
    position: tuple[float, float, float]
    points: int = 1


@dataclass(frozen=True)
class Snapshot:
    """The cell rebuilt at one instant.

    Attributes:
        stamp_ns: the instant, sim time (the messages' ``stamp_ns``).
        hand_position: the hand frame's origin, (3,) m, from the arm state.
        nearest: the object whose middle (its geoms' bounding box) is nearest the hand's axis, in x, y.
        nearest_m: that distance, m.
        contacts: the hand's contacts, nearest first.
    """
    stamp_ns: int
    hand_position: tuple[float, float, float]
    nearest: str
    nearest_m: float
    contacts: tuple[Contact, ...]


class _Series:
    """Messages of one topic by stamp: the last one at or before an instant."""

    def __init__(self, trace: Trace, topic: str):
        self.msgs = [json.loads(r.data) for r in trace.messages(topic)]
        self.msgs.sort(key=lambda m: m["stamp_ns"])
        self.stamps = [m["stamp_ns"] for m in self.msgs]

    def at(self, stamp_ns: int) -> dict | None:
        i = bisect.bisect_right(self.stamps, stamp_ns) - 1
        return self.msgs[max(i, 0)] if self.msgs else None


def run_metadata(trace: Trace) -> dict[str, str]:
    """The recorder's ``run`` metadata (cell, scenario, seed, ...); ValueError when the trace has none."""
    run = dict(trace.metadata()).get("run")
    if not run or "scenario" not in run or "seed" not in run or "cell" not in run:
        raise ValueError(f"{trace.path}: no recorder 'run' metadata with cell, scenario and seed")
    return run


class Rebuild:
    """A trace's cell, built again, to be posed at any instant of it.

    Args:
        trace: the recorded file.
        side: the arm and hand whose contacts are listed.
        model: the cell's model (``torso``, ``panda``; the trace does not record it).
        margin_m: contacts this far apart are listed too, m.
    """

    def __init__(self, trace: Trace, side: str = "right", model: str = "torso",
                 margin_m: float = DEFAULT_MARGIN_M):
        from services.sim.world import World  # builds the scenario: MuJoCo and the models

        run = run_metadata(trace)
        self.cell, self.side = run["cell"], side
        self.world = World(cell=model, scenario=run["scenario"], seed=int(run["seed"]))
        m = self.world.model
        self.arm = _Series(trace, keys.arm_state(self.cell, side))
        self.hand = _Series(trace, keys.hand_state(self.cell, side))
        self.truth = _Series(trace, keys.truth(self.cell, "state"))
        if not self.arm.msgs:
            raise ValueError(f"{trace.path}: no {keys.arm_state(self.cell, side)} messages")
        self.results = _Series(trace, keys.executor_result(self.cell, side)).msgs
        self._hand_geoms = set(_subtree_geoms(m, self.world.hand_io(side)))
        m.geom_margin[list(self._hand_geoms)] = margin_m  # collisions this near count
        free = mujoco.mjtJoint.mjJNT_FREE
        self._objects = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b): b for b in range(m.nbody)
                         if m.body_jntnum[b] == 1 and m.jnt_type[m.body_jntadr[b]] == free}

    def at(self, stamp_ns: int) -> Snapshot:
        """The cell at ``stamp_ns`` (the last arm, hand and truth messages at or before it)."""
        m, d = self.world.model, self.world.data
        arm = self.arm.at(stamp_ns)
        d.qpos[self.world.arm_io(self.side).qpos_adr] = arm["q"]
        hand = self.hand.at(stamp_ns)
        for name, q in zip(hand["joint_names"], hand["q"], strict=True) if hand else ():
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            if j >= 0:
                d.qpos[m.jnt_qposadr[j]] = q
        truth = self.truth.at(stamp_ns)
        for o in truth["objects"] if truth else ():
            b = self._objects.get(o["name"])
            if b is not None:
                adr = m.jnt_qposadr[m.body_jntadr[b]]
                d.qpos[adr:adr + 7] = o["pose"]
        mujoco.mj_forward(m, d)
        hand_xyz = np.asarray(arm["ee_pose"][:3], dtype=float)
        nearest, nearest_m = self._nearest(hand_xyz)
        return Snapshot(stamp_ns=int(stamp_ns), hand_position=tuple(hand_xyz.tolist()), nearest=nearest,
                        nearest_m=nearest_m, contacts=self._contacts())

    def first_touches(self, primitive: str) -> list[tuple[dict, Snapshot]]:
        """Each run of ``primitive`` (its result message) and the cell at its first touch: the first hand
        state in its span with a finger in contact, or its end when none was."""
        out = []
        for res in (r for r in self.results if r["primitive"] == primitive):
            end = int(res["stamp_ns"])
            start = end - int(round(res["duration_s"] * NS_PER_S))
            i0, i1 = bisect.bisect_left(self.hand.stamps, start), bisect.bisect_right(self.hand.stamps, end)
            touch = next((h["stamp_ns"] for h in self.hand.msgs[i0:i1]
                          if any(f["in_contact"] for f in h["fingers"])), end)
            out.append((res, self.at(touch)))
        return out

    def _contacts(self) -> tuple[Contact, ...]:
        m, d = self.world.model, self.world.data
        pairs: dict[tuple[int, int], list] = {}
        for c in d.contact[:d.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if (g1 in self._hand_geoms) == (g2 in self._hand_geoms):
                continue  # neither is the hand's, or both are
            pair = (g1, g2) if g1 in self._hand_geoms else (g2, g1)
            pairs.setdefault(pair, []).append((float(c.dist), np.array(c.pos, dtype=float)))
        found = [Contact(hand_geom=_geom_name(m, hand), other_geom=_geom_name(m, other),
                         other_body=mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[other]),
                         distance_m=min(dist for dist, _ in pts),
                         position=tuple(np.mean([p for _, p in pts], axis=0).tolist()), points=len(pts))
                 for (hand, other), pts in pairs.items()]
        return tuple(sorted(found, key=lambda c: c.distance_m))

    def _nearest(self, hand_xyz: np.ndarray) -> tuple[str, float]:
        best = ("", float("inf"))
        for name, b in self._objects.items():
            middle = _body_box_middle(self.world.model, self.world.data, b)
            dist = float(np.linalg.norm(middle[:2] - hand_xyz[:2]))
            if dist < best[1]:
                best = (name, dist)
        return best


def _subtree_geoms(m: mujoco.MjModel, hand) -> list[int]:
    """The geoms of the bodies at and under the body of the hand's first joint's parent (the hand base)."""
    first = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, hand.joint_names[0])
    root = int(m.body_parentid[m.jnt_bodyid[first]])  # the palm's body: the fingers hang from it
    bodies = {root}
    for b in range(root + 1, m.nbody):  # a body's parent comes before it
        if int(m.body_parentid[b]) in bodies:
            bodies.add(b)
    return [g for g in range(m.ngeom) if int(m.geom_bodyid[g]) in bodies]


def _geom_name(m: mujoco.MjModel, g: int) -> str:
    return mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom {g}"


def _body_box_middle(m: mujoco.MjModel, d: mujoco.MjData, body: int) -> np.ndarray:
    """The middle of the world-axis box around ``body``'s geoms' bounding boxes, (3,) m."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for g in np.flatnonzero(m.geom_bodyid == body):
        centre, half = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
        rot = d.geom_xmat[g].reshape(3, 3)
        mid = d.geom_xpos[g] + rot @ centre
        ext = np.abs(rot) @ half
        lo, hi = np.minimum(lo, mid - ext), np.maximum(hi, mid + ext)
    return (lo + hi) / 2 if np.isfinite(lo).all() else d.xpos[body].copy()


def snapshot_json(snap: Snapshot) -> dict:
    """``snap`` as JSON-ready data, the stamp also in seconds."""
    return {**asdict(snap), "t_s": snap.stamp_ns / NS_PER_S}


def format_snapshot(snap: Snapshot) -> list[str]:
    """Lines of text for ``snap``: the hand, the nearest object, one line per contact."""
    x, y, z = snap.hand_position
    lines = [f"  hand at ({x:.3f}, {y:.3f}, {z:.3f}) m; nearest object {snap.nearest}, its middle "
             f"{snap.nearest_m * 100:.1f} cm from the hand's axis"]
    if not snap.contacts:
        lines.append("  no contact")
    for c in snap.contacts:
        px, py, pz = c.position
        lines.append(f"  {c.hand_geom:20s} {c.other_geom:22s} {c.distance_m * 1000:+6.1f} mm at "
                     f"({px:.3f}, {py:.3f}, {pz:.3f})" + (f", {c.points} points" if c.points > 1 else ""))
    return lines
