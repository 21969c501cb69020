"""Motion planning for the transport primitive (Sec. 3.3.2): obstacles, IK, and a joint-space planner.

* :func:`parse_obstacles` turns the primitive's OBSTACLES parameter (spheres, boxes, point clouds) into
  :class:`Sphere`, :class:`Box` and :class:`PointCloud`; each gives the signed distance of a point to
  its surface and the outward direction, for the Khatib potential field of the on-line controller.
* :class:`CollisionModel` is a private ``MjModel``/``MjData`` copy of ``common.cell.build_cell()`` with
  the declared obstacles added as static geoms; :meth:`CollisionModel.in_collision` sets one arm's
  joints, runs ``mj_kinematics`` + ``mj_collision`` and reports any contact (closer than a clearance)
  between that arm or its hand and anything else.  It never sees the simulation's data or truth.
* :func:`solve_ik` finds a collision-free joint configuration for a hand pose (damped least squares
  from the current configuration, then from random restarts).
* :class:`JointPlanner` plans a collision-free joint path with OMPL's BKPIECE1 (PyPI ``ompl``; the
  bidirectional member of the chapter's KPIECE family: unidirectional KPIECE1 toward a single goal
  state needed seconds where BKPIECE1 needs a fraction of one here) when the package is importable,
  else with the RRT-Connect of this module; the path is shortcut and returned as waypoints for the
  arm driver's joint trajectories.

Conventions: ``q`` is (7,) rad ordered ``{side}_j1..7``; positions (3,) m and rotations (3, 3) in the
base frame (= the MuJoCo world frame).
"""

from __future__ import annotations

import collections
import dataclasses
import math
import os
import threading
from collections.abc import Mapping, Sequence
from typing import Any

import mujoco
import numpy as np

from common.cell import KNOWN_SIDES, cell_spec
from common.geometry import quat_to_rot, rot_to_quat, rotation_error
from services.arm.kinematics import LIMIT_MARGIN_RAD, N_JOINTS, ArmKinematics

#: Joint-space step between collision checks along a path segment (rad, max-norm).
CHECK_STEP_RAD = 0.02
#: m, the least clearance of this arm's hand from the other arm and its hand, whatever the primitive asks:
#: the planner models that arm at home, where it may not be, and the driver tracks a path within about
#: 0.01 rad, which moved a fingertip 1.5 cm off a path planned 1.2 cm clear of the left wrist (89 N, a
#: speaker grasp, Dec. 22).  The links nearer the base, which the tracking error moves less, keep the
#: clearance asked: 2 cm from the left shoulder left the right elbow no IK over the speaker.
OTHER_ARM_CLEARANCE_M = 0.03
#: Joints are planned this far inside the driver's limit margin (rad), so the driver never refuses them.
PLAN_LIMIT_SLACK_RAD = 0.01
#: Longest tree edge of the samplers (rad): OMPL's default (a fifth of the space's extent, ~3.4 rad
#: here) made BKPIECE1 miss paths around a box that 0.3 rad finds in a fraction of a second.
PLANNER_RANGE_RAD = 0.3
#: Edge length (rad, max-norm) of this module's RRT-Connect.
RRT_STEP_RAD = 0.4
#: IK convergence: position (m) and orientation (rad) errors below these.
IK_POS_TOL_M = 2e-4
IK_ROT_TOL_RAD = 2e-3
#: Most points of a point-cloud obstacle added to the collision model (the rest subsampled away).
MAX_CLOUD_GEOMS = 400


class PlanningError(RuntimeError):
    """The planner (or the IK before it) found no path; the text says why."""


class UnreachableError(PlanningError):
    """The goal pose has no collision-free IK solution inside the joint bounds: no path can reach it,
    however long the planner searches (a caller may try a nearer goal instead)."""


# ------------------------------------------------------------------ obstacles


@dataclasses.dataclass(frozen=True)
class Sphere:
    """A sphere: centre (3,) m, radius m."""
    center: np.ndarray
    radius: float

    def distance(self, p: np.ndarray) -> tuple[float, np.ndarray]:
        """Signed distance (m) of point ``p`` (3,) to the surface and the outward unit direction (3,)."""
        d = p - self.center
        n = float(np.linalg.norm(d))
        direction = d / n if n > 1e-12 else np.array([0.0, 0.0, 1.0])
        return n - self.radius, direction


@dataclasses.dataclass(frozen=True)
class Box:
    """An oriented box: centre (3,) m, half sizes (3,) m, rotation (3, 3) (columns: box axes in base)."""
    center: np.ndarray
    half: np.ndarray
    rot: np.ndarray

    def distance(self, p: np.ndarray) -> tuple[float, np.ndarray]:
        """Signed distance (m) of ``p`` (3,) to the surface (< 0 inside) and the outward direction (3,)."""
        local = self.rot.T @ (p - self.center)
        excess = np.abs(local) - self.half
        if np.any(excess > 0):
            closest = np.clip(local, -self.half, self.half)
            d = local - closest
            n = float(np.linalg.norm(d))
            return n, self.rot @ (d / n)
        axis = int(np.argmax(excess))  # inside: leave through the nearest face
        direction = np.zeros(3)
        direction[axis] = 1.0 if local[axis] >= 0 else -1.0
        return float(excess[axis]), self.rot @ direction


@dataclasses.dataclass(frozen=True)
class PointCloud:
    """Obstacle points (n, 3) m, each the centre of a ball of ``radius`` m."""
    points: np.ndarray
    radius: float

    def distance(self, p: np.ndarray) -> tuple[float, np.ndarray]:
        """Signed distance (m) of ``p`` (3,) to the nearest ball's surface and the outward direction (3,)."""
        d = p - self.points
        n = np.linalg.norm(d, axis=1)
        i = int(np.argmin(n))
        direction = d[i] / n[i] if n[i] > 1e-12 else np.array([0.0, 0.0, 1.0])
        return float(n[i]) - self.radius, direction


Obstacle = Sphere | Box | PointCloud
OBSTACLE_TYPES = ("sphere", "box", "points")


def _vector(spec: Mapping[str, Any], key: str, n: int | None, where: str) -> np.ndarray:
    if key not in spec:
        raise ValueError(f"{where}: missing {key!r}")
    try:
        arr = np.asarray(spec[key], dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{where}.{key} = {spec[key]!r}: not numbers") from None
    if n is not None and arr.shape != (n,):
        raise ValueError(f"{where}.{key} = {spec[key]!r}: expected {n} numbers")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{where}.{key} = {spec[key]!r}: not finite")
    return arr


def _positive(spec: Mapping[str, Any], key: str, where: str, default: float | None = None) -> float:
    value = spec.get(key, default)
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not number or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{where}.{key} = {value!r}: expected a positive number (m)")
    return float(value)


def parse_obstacle(spec: Any, where: str) -> Obstacle:
    """One obstacle from its parameter form.

    Forms (lengths in m, base frame)::

        {"type": "sphere", "center": [x, y, z], "radius": r}
        {"type": "box", "center": [x, y, z], "half_size": [hx, hy, hz], "quat": [w, x, y, z]}  # quat optional
        {"type": "points", "points": [[x, y, z], ...], "radius": r}  # radius optional, default 0.01

    Raises:
        ValueError: naming the obstacle, the field and the value.
    """
    if not isinstance(spec, Mapping):
        raise ValueError(f"{where} = {spec!r}: expected a mapping with a 'type' in {list(OBSTACLE_TYPES)}")
    kind = spec.get("type")
    if kind == "sphere":
        return Sphere(_vector(spec, "center", 3, where), _positive(spec, "radius", where))
    if kind == "box":
        half = _vector(spec, "half_size", 3, where)
        if np.any(half <= 0):
            raise ValueError(f"{where}.half_size = {half.tolist()}: every half size must be > 0 m")
        quat = _vector(spec, "quat", 4, where) if "quat" in spec else np.array([1.0, 0, 0, 0])
        if np.linalg.norm(quat) < 1e-9:
            raise ValueError(f"{where}.quat = {quat.tolist()}: a zero quaternion")
        return Box(_vector(spec, "center", 3, where), half, quat_to_rot(quat))
    if kind == "points":
        pts = _vector(spec, "points", None, where)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise ValueError(f"{where}.points: expected a non-empty list of [x, y, z], got shape {pts.shape}")
        return PointCloud(pts, _positive(spec, "radius", where, default=0.01))
    raise ValueError(f"{where}.type = {kind!r}: not one of {list(OBSTACLE_TYPES)}")


def parse_obstacles(specs: Sequence[Any], where: str = "obstacles") -> tuple[Obstacle, ...]:
    """Every obstacle of the OBSTACLES parameter (see :func:`parse_obstacle`)."""
    return tuple(parse_obstacle(s, f"{where}[{i}]") for i, s in enumerate(specs))


# ------------------------------------------------------------------ collision model


def _subtree(model: mujoco.MjModel, root: int) -> set[int]:
    out = set()
    for b in range(model.nbody):
        a = b
        while a > 0 and a != root:
            a = int(model.body_parentid[a])
        if a == root:
            out.add(b)
    return out


def _add_obstacle_geoms(spec: mujoco.MjSpec, obstacles: Sequence[Obstacle]) -> None:
    world = spec.worldbody
    for i, ob in enumerate(obstacles):
        if isinstance(ob, Sphere):
            world.add_geom(name=f"plan_obstacle_{i}", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                           size=[ob.radius, 0, 0], pos=ob.center.tolist())
        elif isinstance(ob, Box):
            world.add_geom(name=f"plan_obstacle_{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=ob.half.tolist(),
                           pos=ob.center.tolist(), quat=rot_to_quat(ob.rot).tolist())
        else:
            step = max(1, math.ceil(len(ob.points) / MAX_CLOUD_GEOMS))
            for k, p in enumerate(ob.points[::step]):
                world.add_geom(name=f"plan_obstacle_{i}_{k}", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                               size=[ob.radius, 0, 0], pos=p.tolist())


class CollisionModel:
    """Collision checks of one arm against the cell model and declared obstacles.

    Args:
        side: ``"right"`` or ``"left"``.
        obstacles: extra static obstacles (the primitive's parameters, never the sim's truth).
        clearance_m: a contact closer than this (m) counts as a collision (geom margin of everything
            that is not this arm; between this hand and the other arm, at least
            :data:`OTHER_ARM_CLEARANCE_M`).
        cell: cell model name.

    The other arm stays at its home configuration (``{side}_home_q``) and both hands' fingers at the
    model's ``qpos0``: their state is not the primitive's to know.
    """

    def __init__(self, side: str, obstacles: Sequence[Obstacle] = (), clearance_m: float = 0.01,
                 cell: str = "torso"):
        spec = cell_spec(cell)
        _add_obstacle_geoms(spec, obstacles)
        m = spec.compile()
        mount = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{side}_mount")
        if mount < 0:
            raise ValueError(f"cell {cell!r} has no body {side}_mount")
        bodies = _subtree(m, mount)
        hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{side}_hand_base")
        hand_bodies = _subtree(m, hand) if hand >= 0 else set()
        others = set()
        for s in KNOWN_SIDES:
            other = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{s}_mount")
            if s != side and other >= 0:
                others |= _subtree(m, other)
        self.other_arm_geoms = np.array([m.geom_bodyid[g] in others for g in range(m.ngeom)])
        self.arm_geoms = np.array([m.geom_bodyid[g] in bodies for g in range(m.ngeom)])
        # self-collision counts between arm links, not among the hand's own parts (fingers on the palm)
        self.hand_geoms = np.array([m.geom_bodyid[g] in hand_bodies for g in range(m.ngeom)])
        # the clearance goes into the spec and is compiled in: MuJoCo prunes pairs by bounding volumes
        # built at compile time, so a margin set on the compiled model is missed by many pairs (a finger
        # 0.2 mm from the other arm's wrist passed a 3 cm clearance)
        for g in spec.geoms:
            g.gap = 0.0
            if self.other_arm_geoms[g.id]:
                g.margin = max(clearance_m, OTHER_ARM_CLEARANCE_M)
            elif not self.arm_geoms[g.id]:
                g.margin = clearance_m
        self.model = m = spec.compile()
        self.data = mujoco.MjData(m)
        self.clearance_m = clearance_m
        #: (arm geom, other geom) pairs where only a touch counts, not the clearance: those the plan's
        #: start is already within the clearance of (see :meth:`relax_at`)
        self.relaxed: frozenset[tuple[int, int]] = frozenset()
        #: the geoms (names) of the last collision found, for the error that names it
        self.last_hit: tuple[str, str] = ("", "")
        names = [f"{side}_j{i}" for i in range(1, N_JOINTS + 1)]
        jids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in names]
        self.qpos_adr = np.array([m.jnt_qposadr[j] for j in jids])
        self._put_arms_home()
        self.checks = 0
        #: Set to abandon a planning under way: every state then counts as colliding.
        self.cancel = threading.Event()

    def _put_arms_home(self) -> None:
        """Every arm at its ``{side}_home_q`` (the other arm's pose is not the primitive's to know)."""
        m = self.model
        for s in KNOWN_SIDES:
            nid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, f"{s}_home_q")
            if nid < 0:
                continue
            home = m.numeric_data[m.numeric_adr[nid]:m.numeric_adr[nid] + m.numeric_size[nid]]
            for k, value in enumerate(home[:N_JOINTS]):
                jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{s}_j{k + 1}")
                if jid >= 0:
                    self.data.qpos[m.jnt_qposadr[jid]] = value

    def _contacts(self, q: Sequence[float]):
        d = self.data
        d.qpos[self.qpos_adr] = q
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_collision(self.model, d)
        return d.contact[:d.ncon]

    def relax_at(self, q: Sequence[float]) -> None:
        """Only a touch counts, for the pairs the arm at ``q`` (7,) rad is within the clearance of.

        A path from a hand just over the table (a grasp, a place) would otherwise have no way out; the
        other pairs keep the clearance.  ``in_collision(q)`` is then the start's own check.
        """
        arm = self.arm_geoms
        self.relaxed = frozenset((c.geom1, c.geom2) if arm[c.geom1] else (c.geom2, c.geom1)
                                 for c in self._contacts(q) if arm[c.geom1] != arm[c.geom2] and c.dist >= 0)

    def in_collision(self, q: Sequence[float]) -> bool:
        """True if the arm at ``q`` (7,) rad touches anything else (within the clearance) or itself."""
        self.checks += 1
        if self.cancel.is_set():
            return True
        arm, hand, others, relaxed = self.arm_geoms, self.hand_geoms, self.other_arm_geoms, self.relaxed
        for c in self._contacts(q):
            g1, g2 = c.geom1, c.geom2
            if arm[g1] != arm[g2]:
                mine, other = (g1, g2) if arm[g1] else (g2, g1)
                if relaxed and c.dist >= 0 and (mine, other) in relaxed:
                    continue
                if others[other] and not hand[mine] and c.dist >= self.clearance_m:
                    continue  # the wider clearance is the hand's, which the tracking error moves most
                return self._hit(g1, g2)
            if arm[g1] and not (hand[g1] and hand[g2]) and c.dist < 0:  # arm self-contact (MuJoCo
                return self._hit(g1, g2)  # already leaves out parent-child pairs)
        return False

    def _hit(self, g1: int, g2: int) -> bool:
        self.last_hit = tuple(mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom {g}"
                              for g in (g1, g2))
        return True

    def segment_free(self, qa: np.ndarray, qb: np.ndarray) -> bool:
        """True if the straight joint segment qa -> qb is free (checked every CHECK_STEP_RAD)."""
        n = max(1, math.ceil(float(np.max(np.abs(qb - qa))) / CHECK_STEP_RAD))
        return not any(self.in_collision(qa + (qb - qa) * (k / n)) for k in range(1, n + 1))


# ------------------------------------------------------------------ inverse kinematics


def plan_bounds(kin: ArmKinematics) -> tuple[np.ndarray, np.ndarray]:
    """Joint bounds (lo, hi) (7,) rad the planner keeps to: inside the driver's refusal margin."""
    slack = LIMIT_MARGIN_RAD + PLAN_LIMIT_SLACK_RAD
    return kin.lower + slack, kin.upper - slack


def _ik_descent(kin: ArmKinematics, pos: np.ndarray, rot: np.ndarray, q: np.ndarray,
                lo: np.ndarray, hi: np.ndarray, iterations: int = 150) -> np.ndarray | None:
    for _ in range(iterations):
        f = kin.frames(q)
        err = np.concatenate([pos - f.hand_pos, rotation_error(rot, f.hand_rot)])
        if np.linalg.norm(err[:3]) < IK_POS_TOL_M and np.linalg.norm(err[3:]) < IK_ROT_TOL_RAD:
            return q
        jac = f.jacobian
        step = jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), err)
        norm = float(np.max(np.abs(step)))
        if norm > 0.3:  # keep the linearisation valid
            step *= 0.3 / norm
        q = np.clip(q + step, lo, hi)
    return None


#: Seeds near the current configuration the IK tries after it (normal, rad): the redundant arm has
#: many solutions, and the one the descent from the current configuration finds may just touch
#: itself (link 5 on link 7) where a neighbour of it is free.
NEAR_SEEDS = 8
NEAR_SEED_SIGMA_RAD = 0.3
#: How much more a solution's distance to the rest posture counts than its distance to the start.  Without
#: it the arm kept any configuration it had wandered into, every IK choosing the nearest: in an empty_box
#: run its joints ended 1-2 rad from home, and the planner refused every start as touching (Dec. 2026).
REST_WEIGHT = 2.0


def solve_ik(kin: ArmKinematics, pos: np.ndarray, rot: np.ndarray, q_seed: np.ndarray,
             collision: CollisionModel | None = None, restarts: int = 12,
             rng: np.random.Generator | None = None, rest: np.ndarray | None = None) -> np.ndarray:
    """A joint configuration (7,) rad putting the hand frame at (``pos`` (3,) m, ``rot`` (3, 3)).

    Tries from ``q_seed`` (and ``rest``, the arm's rest posture (7,) rad, if given) first, then from
    :data:`NEAR_SEEDS` seeds around it, then from random configurations; of the collision-free solutions
    of the first of these rounds that has any, the nearest to ``q_seed`` (max-norm) is returned: a far
    one would make the planner cross the workspace.  With ``rest``, the distance to it counts
    :data:`REST_WEIGHT` times as much: each planned move brings the redundant arm back toward its rest
    posture, where nearest-to-the-start alone kept whatever configuration the arm had wandered into.

    Raises:
        UnreachableError: no collision-free solution inside the joint bounds.
    """
    rng = rng or np.random.default_rng(0)
    lo, hi = plan_bounds(kin)
    seed0 = np.clip(np.asarray(q_seed, float), lo, hi)
    home = None if rest is None else np.clip(np.asarray(rest, float), lo, hi)

    def cost(q: np.ndarray) -> float:
        far = float(np.max(np.abs(q - seed0)))
        return far if home is None else far + REST_WEIGHT * float(np.max(np.abs(q - home)))

    rounds = [[seed0] + ([] if home is None else [home]),
              [np.clip(seed0 + rng.normal(0.0, NEAR_SEED_SIGMA_RAD, seed0.shape), lo, hi)
               for _ in range(NEAR_SEEDS)],
              [rng.uniform(lo, hi) for _ in range(restarts)]]
    hits: list[tuple[str, str]] = []  # the pair that touches, for each solution found in collision
    for seeds in rounds:
        free = []
        for seed in seeds:
            q = _ik_descent(kin, pos, rot, seed, lo, hi)
            if q is None:
                continue
            if collision is None or not collision.in_collision(q):
                free.append(q)
            else:
                hits.append(collision.last_hit)
        if free:
            return min(free, key=cost)
    why = "no solution within the joint limits"
    if hits:  # the commonest pair says what is in the way (the other arm, the table, an obstacle)
        (a, b), n = collections.Counter(hits).most_common(1)[0]
        why = f"every solution found collides ({n} of {len(hits)}: {a} on {b})"
    raise UnreachableError(f"inverse kinematics for the hand at {np.round(pos, 4).tolist()} m: {why}")


# ------------------------------------------------------------------ Cartesian limits on a joint path


#: The acceleration bound leaves this share of the limit to the term J' qd it does not bound.
ACC_SHARE = 0.8
#: The velocity bound aims at this share of the limit: the driver's tracking feedback (5/s on the
#: position error) adds joint speed off the segment's direction, up to a tenth of the bound, and the
#: hand went 30 % over a 0.04 m/s limit with the full bound (the share was measured, not derived).
VEL_SHARE = 0.7


def joint_bounds_for_cartesian_limits(kin: ArmKinematics, path: Sequence[Sequence[float]],
                                      velocity_limits: np.ndarray | None,
                                      acceleration_limits: np.ndarray | None) -> tuple[float, float]:
    """Uniform joint speed and acceleration bounds that keep the hand within per-axis Cartesian limits.

    The driver times each segment of the path from rest to rest with phase synchronisation: the joints
    move along the segment's direction ``u = dq / max|dq|`` and the leading joint's speed is at most the
    bound ``w``, so the hand's velocity along base axis ``i`` is at most ``w * |J_i u|`` (``J`` the
    (6, 7) hand Jacobian, linear rows first).  ``w = min limit_i / |J_i u|`` over configurations
    sampled along every segment (each :data:`CHECK_STEP_RAD`) keeps every limited axis within its limit
    on the whole path, less what the driver's tracking adds (hence :data:`VEL_SHARE`); the same bound
    on the acceleration keeps ``J qdd`` within :data:`ACC_SHARE` of the acceleration limits.

    Args:
        kin: the arm's kinematics.
        path: (k, 7) joint waypoints, rad, the start first.
        velocity_limits: (6,) m/s and rad/s per base axis (0: none), or None.
        acceleration_limits: (6,) m/s^2 and rad/s^2 (0: none), or None.

    Returns:
        (w_velocity rad/s, w_acceleration rad/s^2); ``inf`` where no limit applies.
    """
    gain = np.zeros(6)  # largest |J_i u| met along the path, per axis
    for a, b in zip(path, path[1:], strict=False):
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        span = float(np.max(np.abs(b - a)))
        if span == 0.0:
            continue
        u = (b - a) / span
        n = max(1, math.ceil(span / CHECK_STEP_RAD))
        for k in range(n + 1):
            gain = np.maximum(gain, np.abs(kin.frames(a + (b - a) * (k / n)).jacobian @ u))

    def bound(limits: np.ndarray | None, share: float) -> float:
        if limits is None:
            return math.inf
        lim = np.asarray(limits, dtype=float)
        on = (lim > 0) & (gain > 1e-9)
        return float(np.min(share * lim[on] / gain[on])) if on.any() else math.inf

    return bound(velocity_limits, VEL_SHARE), bound(acceleration_limits, ACC_SHARE)


# ------------------------------------------------------------------ planners


def _ompl():
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError:
        return None
    ou.setLogLevel(ou.LogLevel.LOG_WARN)
    return ob, og


def planner_backend() -> str:
    """The default backend: the seeded RRT-Connect, or OMPL's BKPIECE1 with ``MP_PLANNER=ompl-bkpiece1``.

    RRT-Connect is the default because it is deterministic (seeded, no wall-clock budget), so lockstep
    runs repeat.  OMPL's BKPIECE1 is wall-clock bounded and randomly seeded, and in
    ``test_local_minimum_at_a_box_is_recovered_by_the_planner`` its executed path met the box in
    about one run of three (a 122 N collision stop): opt-in until that is understood.
    """
    if os.environ.get("MP_PLANNER") == "ompl-bkpiece1" and _ompl() is not None:
        return "ompl-bkpiece1"
    return "rrt-connect"


def _plan_ompl(collision: CollisionModel, q0: np.ndarray, q1: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               time_s: float) -> list[np.ndarray] | None:
    ob, og = _ompl()
    space = ob.RealVectorStateSpace(N_JOINTS)
    bounds = ob.RealVectorBounds(N_JOINTS)
    for i in range(N_JOINTS):
        bounds.setLow(i, float(lo[i]))
        bounds.setHigh(i, float(hi[i]))
    space.setBounds(bounds)
    extent = float(np.linalg.norm(hi - lo))
    space.setLongestValidSegmentFraction(CHECK_STEP_RAD / extent)
    setup = og.SimpleSetup(space)
    setup.setStateValidityChecker(
        lambda s: not collision.in_collision([s[i] for i in range(N_JOINTS)]))
    start, goal = space.allocState(), space.allocState()
    for i in range(N_JOINTS):
        start[i], goal[i] = float(q0[i]), float(q1[i])
    setup.setStartAndGoalStates(start, goal)
    planner = og.BKPIECE1(setup.getSpaceInformation())
    planner.setRange(PLANNER_RANGE_RAD)
    setup.setPlanner(planner)
    # the time budget, or the cancel flag, whichever comes first
    stop = ob.plannerOrTerminationCondition(ob.timedPlannerTerminationCondition(time_s),
                                            ob.PlannerTerminationCondition(collision.cancel.is_set))
    solved = setup.solve(stop)
    if not solved or not setup.haveExactSolutionPath():
        return None
    setup.simplifySolution()
    path = setup.getSolutionPath()
    return [np.array([path.getState(k)[i] for i in range(N_JOINTS)]) for k in range(path.getStateCount())]


def _extend(tree: list[tuple[np.ndarray, int]], q: np.ndarray, collision: CollisionModel,
            step: float) -> tuple[int, bool]:
    """Grow ``tree`` from its nearest node toward ``q`` by at most ``step``: (new index or -1, reached)."""
    nodes = np.array([n for n, _ in tree])
    i = int(np.argmin(np.max(np.abs(nodes - q), axis=1)))
    near = tree[i][0]
    delta = q - near
    dist = float(np.max(np.abs(delta)))
    reached = dist <= step
    new = q if reached else near + delta * (step / dist)
    if not collision.segment_free(near, new):
        return -1, False
    tree.append((new, i))
    return len(tree) - 1, reached


def _branch(tree: list[tuple[np.ndarray, int]], i: int) -> list[np.ndarray]:
    out = []
    while i >= 0:
        out.append(tree[i][0])
        i = tree[i][1]
    return out


#: Share of RRT-Connect's samples drawn near the straight segment start-goal (normal, this sigma, rad):
#: uniform samples alone find paths that swing the arm through the whole workspace around a box
#: a short detour clears; the rest stay uniform, so that far detours remain possible.
LOCAL_SAMPLE_SHARE = 0.7
LOCAL_SAMPLE_SIGMA_RAD = 0.5


def _sample(q0: np.ndarray, q1: np.ndarray, lo: np.ndarray, hi: np.ndarray,
            rng: np.random.Generator) -> np.ndarray:
    if rng.random() < LOCAL_SAMPLE_SHARE:
        near = q0 + (q1 - q0) * rng.random() + rng.normal(0.0, LOCAL_SAMPLE_SIGMA_RAD, q0.shape)
        return np.clip(near, lo, hi)
    return rng.uniform(lo, hi)


def rrt_connect(collision: CollisionModel, q0: np.ndarray, q1: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                rng: np.random.Generator, max_samples: int = 3000,
                step: float = RRT_STEP_RAD) -> list[np.ndarray] | None:
    """RRT-Connect in joint space: the path q0 .. q1 as a list of (7,) rad, or None after ``max_samples``."""
    start_tree, goal_tree = [(q0, -1)], [(q1, -1)]
    a, b = start_tree, goal_tree
    for _ in range(max_samples):
        if collision.cancel.is_set():
            return None
        i, _ = _extend(a, _sample(q0, q1, lo, hi, rng), collision, step)
        if i >= 0:
            while True:  # connect: grow b toward the new node until it gets there or is blocked
                j, reached = _extend(b, a[i][0], collision, step)
                if j < 0:
                    break
                if reached:
                    path = _branch(a, i)[::-1] + _branch(b, j)[1:]  # root of a .. root of b
                    return path if a is start_tree else path[::-1]
        a, b = b, a
    return None


#: Spacing (rad, max-norm) of the points the shortcutting may join: a sampler's vertices alone
#: (0.3-0.4 rad apart) leave detours between them that no vertex-to-vertex shortcut removes.
SHORTCUT_SPACING_RAD = 0.15


def _densify(path: list[np.ndarray], spacing: float = SHORTCUT_SPACING_RAD) -> list[np.ndarray]:
    out = [path[0]]
    for a, b in zip(path, path[1:], strict=False):
        n = max(1, math.ceil(float(np.max(np.abs(b - a))) / spacing))
        out += [a + (b - a) * (k / n) for k in range(1, n + 1)]
    return out


def shortcut(path: list[np.ndarray], collision: CollisionModel, rng: np.random.Generator,
             tries: int = 120) -> list[np.ndarray]:
    """Remove detours: join random points of the (densified) path by free straight segments, then keep
    only the vertices a greedy walk needs (from each kept one, the farthest it sees directly)."""
    path = _densify(list(path))
    for _ in range(tries):
        if len(path) <= 2:
            break
        i, j = sorted(rng.choice(len(path), size=2, replace=False))
        if j - i >= 2 and collision.segment_free(path[i], path[j]):
            path = path[:i + 1] + _densify([path[i], path[j]])[1:-1] + path[j:]
    kept, i = [path[0]], 0
    while i < len(path) - 1:
        j = len(path) - 1
        while j > i + 1 and not collision.segment_free(path[i], path[j]):
            j -= 1
        kept.append(path[j])
        i = j
    return kept


@dataclasses.dataclass(frozen=True)
class Plan:
    """A planned joint path.

    Attributes:
        waypoints: (k, 7) rad, the start excluded, the goal configuration last.
        backend: ``"direct"`` (the straight segment was free), ``"ompl-bkpiece1"`` or ``"rrt-connect"``.
        checks: collision checks spent.
    """
    waypoints: tuple[tuple[float, ...], ...]
    backend: str
    checks: int


class JointPlanner:
    """Collision-free joint paths of one arm to a hand pose.

    Args:
        kin: the arm's kinematics (IK).
        obstacles: declared obstacles (added to the collision model).
        clearance_m: the path keeps the arm and hand this far (m) from everything else.
        time_s: planning time budget for OMPL (wall-clock seconds).
        seed: seed of the IK restarts, RRT-Connect and the shortcuts.
        backend: ``"auto"`` (OMPL's BKPIECE1 if installed, else RRT-Connect), or one of the two; when
            BKPIECE1 finds nothing within ``time_s``, RRT-Connect is tried before giving up.
        cancel: set it (from any thread) to abandon a planning under way.
    """

    def __init__(self, kin: ArmKinematics, obstacles: Sequence[Obstacle] = (), clearance_m: float = 0.01,
                 time_s: float = 2.0, seed: int = 0, backend: str = "auto",
                 cancel: threading.Event | None = None):
        self.kin = kin
        self.collision = CollisionModel(kin.side, obstacles, clearance_m, cell=kin.cell)
        if cancel is not None:
            self.collision.cancel = cancel
        self.time_s = time_s
        self.rng = np.random.default_rng(seed)
        self.backend = planner_backend() if backend == "auto" else backend

    def plan(self, q_start: Sequence[float], pos: np.ndarray, rot: np.ndarray) -> Plan:
        """A path from ``q_start`` (7,) rad to the hand at ``pos`` (3,) m, ``rot`` (3, 3).

        Raises:
            PlanningError: the start collides, no IK solution, or no path within the budget.
        """
        q0 = np.asarray(q_start, dtype=float)
        lo, hi = plan_bounds(self.kin)
        q0 = np.clip(q0, lo, hi)
        if self.collision.cancel.is_set():
            raise PlanningError("planning cancelled")
        self.collision.relax_at(q0)
        if self.collision.in_collision(q0):
            a, b = self.collision.last_hit
            raise PlanningError(f"the start configuration already touches: {a} on {b}")
        q1 = solve_ik(self.kin, pos, rot, q0, self.collision, rng=self.rng, rest=self.kin.rest_q)
        if self.collision.segment_free(q0, q1):
            return Plan((tuple(q1.tolist()),), "direct", self.collision.checks)
        backend, path = self.backend, None
        if backend == "ompl-bkpiece1":
            path = _plan_ompl(self.collision, q0, q1, lo, hi, self.time_s)
        if path is None and not self.collision.cancel.is_set():  # the backend, or a second opinion
            backend = "rrt-connect"
            path = rrt_connect(self.collision, q0, q1, lo, hi, self.rng)
        if self.collision.cancel.is_set():
            raise PlanningError("planning cancelled")
        if path is None:
            tried = "ompl-bkpiece1 then rrt-connect" if self.backend == "ompl-bkpiece1" else backend
            raise PlanningError(f"{tried}: no collision-free path found "
                                f"({self.collision.checks} collision checks)")
        path = shortcut(path, self.collision, self.rng)
        return Plan(tuple(tuple(p.tolist()) for p in path[1:]), backend, self.collision.checks)
