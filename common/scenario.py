"""Scenarios: which objects stand where in the cell, drawn from a seed under constraints.

A scenario file ``models/scenarios/<name>.yaml`` says *what* is in the cell and *where it may
be*; :func:`load_scenario` draws the poses from a seed (same name and seed -> the same scenario)
and :func:`add_objects` adds the bodies to a cell's ``MjSpec`` (``common.cell.build_cell`` calls
it).  File format (validated by :data:`FILE_SCHEMA`)::

    description: One cylinder on the table (Sec. 3.4.1).
    clearance: 0.01              # m between bounding circles on the table, and to the box walls
    box:                         # optional: an open box, fixed on the table (Fig. 3.26)
      inner_size: [0.30, 0.22, 0.10]   # m, x y z inside
      wall: 0.01                       # m
      offset: [0.0, 0.0]               # m, from the centre of the table reach (default 0 0)
      yaw: 0.0                         # rad (default 0)
    target_area:                 # optional: a free area of the table, e.g. where to place
      size: [0.16, 0.16]               # m
      region: table
    objects:
      - kind: cylinder           # a file models/objects/<kind>.xml
        name: cylinder           # instance name (default: the kind); bodies obj_<name>, cap_<name>
        region: table            # table | table_left | table_right | box (default table)
        yaw: 0.5                 # rad, fixed; default: drawn uniformly
        held: false              # true: welded where it stands, as in a holder (default false)

Regions come from the cell's custom numerics ``table_top`` = [x_min, x_max, y_min, y_max, z_top]
and ``table_reach`` = [x_min, x_max, y_min, y_max] (:class:`Table`): ``table`` is the reach,
``table_left``/``table_right`` its half with y above/below its middle (the robot's left is +y).
An object on the table stands in its resting pose (every object file has its origin at the
bottom centre of a stable pose), its bounding circle inside the region, clear of the others, of
the box and of the target area.  Objects in the ``box`` are drawn with their footprints
``clearance`` from the walls and clear of each other while the floor has room, else stacked
(dropped from just above the objects below them); then they are dropped in a simulation of the box
alone, with the cell's physics options, and the scenario holds their poses *at rest* (possibly
tilted, leaning, stacked).  Poses are (x, y, z, qw, qx, qy, qz) in the cell's world (= robot
base) frame, m.
"""

from __future__ import annotations

import copy
import functools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import jsonschema
import mujoco
import numpy as np
import yaml

from common.geometry import yaw_quat
from common.messages import Pose

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
OBJECTS_DIR = MODELS_DIR / "objects"
SCENARIOS_DIR = MODELS_DIR / "scenarios"

OBJECT_PREFIX = "obj_"
CAP_PREFIX = "cap_"
#: Cell body-name prefix -> name of that body in an object file.
FILE_BODIES = {OBJECT_PREFIX: "obj", CAP_PREFIX: "cap"}
BOX_BODY = "box"
TARGET_BODY = "target_area"
REGIONS = ("table", "table_left", "table_right", "box")
#: Height above its support from which an object is released, m (no initial penetration).
DROP_GAP_M = 0.002
#: Rejection-sampling attempts per object before the scenario is declared infeasible.
MAX_TRIES = 2000
#: Gap between objects in the box, m (the scenario's clearance is kept from the box walls).
BOX_GAP_M = 0.005
#: Physics options of the cell copied into the box-settling simulation.
SETTLE_OPTIONS = ("timestep", "integrator", "cone", "impratio", "noslip_iterations", "gravity", "o_solimp",
                  "o_solref", "o_margin", "o_friction", "disableflags", "enableflags", "solver", "iterations",
                  "tolerance", "ls_iterations")
#: Settling objects dropped into the box: at rest when, for SETTLE_CALM_S, no centre of mass
#: moves faster than SETTLE_SPEED_MPS counting SETTLE_REACH_M times its angular speed.
SETTLE_SPEED_MPS = 2e-4
SETTLE_REACH_M = 0.1
SETTLE_CALM_S = 0.2
SETTLE_MIN_S = 0.3
SETTLE_MAX_S = 3.0
#: Draws of the box's objects before the calmest is accepted.
BOX_DRAWS = 6
#: Attempts (for one object) to find a free spot on the box floor before it is stacked.
STACK_TRIES = 500
INSTANCE_RE = re.compile(r"^[a-z][a-z0-9_]*$")

BOX_RGBA = (0.62, 0.47, 0.3, 1.0)
BOX_FRICTION = (0.6, 0.005, 0.0001)
#: The box floor's own friction (sliding, torsional, rolling) and contact dimension, used for everything on it
#: (``BOX_FLOOR_PRIORITY`` over every other geom's 0): MuJoCo takes a contact's friction as the larger of its
#: two geoms', so a sponge (1.0) or a duck (0.9) held the floor as hard as the fingertip pads (1.0) held its
#: top, and the slide could not move a sponge by a wall (2-3 cm a push, the finger sliding on its top, over
#: the bus on Dec. 25).  Cardboard under a sponge is 0.6; condim 6 and the rolling friction keep a tennis
#: ball from rolling on for ever (its own, 0.001).
BOX_FLOOR_FRICTION = (0.6, 0.005, 0.001)
BOX_FLOOR_CONDIM = 6
BOX_FLOOR_PRIORITY = 1
#: Contact impedance of every object geom (the files' defaults) and of the box: stiffer than
#: MuJoCo's default (0.9, 0.95) so that objects resting on each other do not creep.
OBJECT_SOLIMP = (0.99, 0.999, 0.001, 0.5, 2.0)
TARGET_RGBA = (0.2, 0.7, 0.3, 0.5)

_NUM = {"type": "number"}
_POS = {"type": "number", "exclusiveMinimum": 0}
FILE_SCHEMA: dict = {
    "type": "object",
    "additionalProperties": False,
    "required": ["description", "objects"],
    "properties": {
        "description": {"type": "string"},
        "clearance": {"type": "number", "minimum": 0},
        "box": {
            "type": "object",
            "additionalProperties": False,
            "required": ["inner_size", "wall"],
            "properties": {
                "inner_size": {"type": "array", "items": _POS, "minItems": 3, "maxItems": 3},
                "wall": _POS,
                "offset": {"type": "array", "items": _NUM, "minItems": 2, "maxItems": 2},
                "yaw": _NUM,
            },
        },
        "target_area": {
            "type": "object",
            "additionalProperties": False,
            "required": ["size"],
            "properties": {
                "size": {"type": "array", "items": _POS, "minItems": 2, "maxItems": 2},
                "region": {"enum": list(REGIONS[:3])},
            },
        },
        "objects": {
            "type": "array",
            "items": {
                "type": "object",
                "additionalProperties": False,
                "required": ["kind"],
                "properties": {
                    "kind": {"type": "string"},
                    "name": {"type": "string", "pattern": INSTANCE_RE.pattern},
                    "region": {"enum": list(REGIONS)},
                    "yaw": _NUM,
                    "held": {"type": "boolean"},
                },
            },
        },
    },
}


# ------------------------------------------------------------------ types


class Placement(NamedTuple):
    """One object of a scenario: instance name, object kind (file stem) and its initial pose."""
    instance: str
    kind: str
    pose: Pose


@dataclass(frozen=True)
class BoxFixture:
    """The open box: fixed to the world, its origin at the bottom centre of its outside.

    Attributes:
        pose: (7,) box frame in the world, z up; the floor's top is at ``wall`` above it.
        inner_size: (3,) inside dimensions x, y, z, m.
        wall: wall and floor thickness, m.
    """
    pose: Pose
    inner_size: tuple[float, float, float]
    wall: float


@dataclass(frozen=True)
class TargetArea:
    """A free rectangle of the table top (e.g. where pick-and-place puts the object).

    Attributes:
        center: (3,) m, on the table top.
        size: (2,) m, x and y extent (axis-aligned with the world).
    """
    center: tuple[float, float, float]
    size: tuple[float, float]


@dataclass(frozen=True)
class Scenario:
    """A drawn scenario: everything needed to build it again, bit for bit.

    Attributes:
        name: scenario file stem.
        seed: the seed the poses were drawn from.
        placements: the objects, in file order.
        box: the box, if the scenario has one.
        target_area: the free target area, if any.
        regions: (instance, region) of every placement: the constraint it was drawn under.
        clearance: m, the clearance the poses respect.
        description: the file's description.
        held: instances welded to the world where they stand (``held: true``): a fixture in place
            of the hand that holds a bottle in Sec. 3.4.2, so that one arm can unscrew alone.
    """
    name: str
    seed: int
    placements: tuple[Placement, ...]
    box: BoxFixture | None = None
    target_area: TargetArea | None = None
    regions: tuple[tuple[str, str], ...] = ()
    clearance: float = 0.01
    description: str = ""
    held: tuple[str, ...] = ()

    def region(self, instance: str) -> str:
        """The region ``instance`` was drawn in (``table``, ``table_left``, ``table_right``, ``box``)."""
        for inst, reg in self.regions:
            if inst == instance:
                return reg
        raise ValueError(f"scenario {self.name!r} has no object {instance!r}; "
                         f"objects: {[p.instance for p in self.placements]}")


@dataclass(frozen=True)
class Table:
    """The table as the cell describes it (custom numerics ``table_top`` and ``table_reach``).

    Attributes:
        top: (x_min, x_max, y_min, y_max, z_top), m.
        reach: (x_min, x_max, y_min, y_max), m: where both hands reach with a top grasp.
    """
    top: tuple[float, float, float, float, float]
    reach: tuple[float, float, float, float]

    @property
    def z(self) -> float:
        return self.top[4]

    def region(self, name: str) -> tuple[float, float, float, float]:
        """Rectangle (x_min, x_max, y_min, y_max) of a table region, m."""
        x0, x1, y0, y1 = self.reach
        ym = 0.5 * (y0 + y1)
        rects = {"table": (x0, x1, y0, y1), "table_left": (x0, x1, ym, y1), "table_right": (x0, x1, y0, ym)}
        if name not in rects:
            raise ValueError(f"{name!r} is not a table region; regions: {sorted(rects)}")
        return rects[name]


class Rect(NamedTuple):
    """An oriented rectangle in plan: centre (2,) m, half sizes (2,) m, yaw rad."""
    center: tuple[float, float]
    half: tuple[float, float]
    yaw: float

    def corners(self) -> np.ndarray:
        """(4, 2) corners, m."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        local = np.array([[sx * self.half[0], sy * self.half[1]] for sx in (-1, 1) for sy in (-1, 1)])
        return np.asarray(self.center) + local @ np.array([[c, s], [-s, c]])

    def gap_exceeds(self, other: Rect, gap: float) -> bool:
        """Whether the rectangles are more than ``gap`` (m) apart along an axis of either.

        Separating-axis test: True proves them more than ``gap`` apart; False is also returned for
        rectangles a little more than ``gap`` apart corner to corner (conservative).
        """
        d = np.subtract(other.center, self.center)
        axes = [(math.cos(r.yaw), math.sin(r.yaw)) for r in (self, other)]
        axes += [(-uy, ux) for ux, uy in axes]
        for ux, uy in axes:
            reach = 0.0
            for r in (self, other):
                c, s = math.cos(r.yaw), math.sin(r.yaw)
                reach += r.half[0] * abs(ux * c + uy * s) + r.half[1] * abs(-ux * s + uy * c)
            if abs(d[0] * ux + d[1] * uy) > reach + gap:
                return True
        return False


@dataclass(frozen=True)
class ObjectInfo:
    """Static facts about an object kind, from its model in its resting pose.

    Attributes:
        kind: file stem.
        radius: m, bounding radius in plan about the body origin (any yaw fits in it).
        height: m, top of its bounding box above the origin.
        bottom: m, bottom of its bounding box (0 for a well-made object file).
        mass: kg, all bodies of the file (bottle and cap).
        has_cap: the file is a bottle with a screw cap.
        footprint_center: (2,) m, centre of its plan's bounding rectangle in the body frame.
        footprint_half: (2,) m, half sizes of that rectangle along the body's x and y.
    """
    kind: str
    radius: float
    height: float
    bottom: float
    mass: float
    has_cap: bool = field(default=False)
    footprint_center: tuple[float, float] = (0.0, 0.0)
    footprint_half: tuple[float, float] = (0.0, 0.0)

    def footprint(self, x: float, y: float, yaw: float) -> Rect:
        """Its plan's bounding rectangle when its origin is at (x, y) with yaw ``yaw`` (rad)."""
        c, s = math.cos(yaw), math.sin(yaw)
        fx, fy = self.footprint_center
        return Rect((x + c * fx - s * fy, y + s * fx + c * fy), self.footprint_half, yaw)


# ------------------------------------------------------------------ objects


def object_kinds() -> list[str]:
    """Every object kind: the stems of ``models/objects/*.xml``."""
    return sorted(p.stem for p in OBJECTS_DIR.glob("*.xml"))


def _object_path(kind: str) -> Path:
    path = OBJECTS_DIR / f"{kind}.xml"
    if not path.is_file():
        raise ValueError(f"unknown object kind {kind!r}; kinds: {object_kinds()}")
    return path


_CIRCLE = np.linspace(0.0, 2.0 * np.pi, 96, endpoint=False)
_UNIT_CIRCLE = np.stack([np.cos(_CIRCLE), np.sin(_CIRCLE)], axis=1)


def _fibonacci_sphere(n: int = 400) -> np.ndarray:
    i = np.arange(n) + 0.5
    phi = np.arccos(1.0 - 2.0 * i / n)
    theta = np.pi * (1.0 + 5.0 ** 0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)


_UNIT_SPHERE = _fibonacci_sphere()
_UNIT_CUBE = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


def geom_hull(model: mujoco.MjModel, data: mujoco.MjData, g: int) -> tuple[np.ndarray, float]:
    """Points (k, 3) in the world whose hull, grown by the returned radius (m), is geom ``g``.

    Spheres and capsules are their centre or axis grown by their radius (exact); boxes their
    corners (exact); cylinders their two rim circles and ellipsoids their surface, sampled
    finely (under-estimating the extent by < 0.1 %).
    """
    size, typ = model.geom_size[g], model.geom_type[g]
    if typ == mujoco.mjtGeom.mjGEOM_SPHERE:
        local, grow = np.zeros((1, 3)), size[0]
    elif typ == mujoco.mjtGeom.mjGEOM_CAPSULE:
        local, grow = np.array([[0, 0, -size[1]], [0, 0, size[1]]]), size[0]
    elif typ == mujoco.mjtGeom.mjGEOM_BOX:
        local, grow = _UNIT_CUBE * size, 0.0
    elif typ == mujoco.mjtGeom.mjGEOM_CYLINDER:
        rim = _UNIT_CIRCLE * size[0]
        local = np.vstack([np.column_stack([rim, np.full(len(rim), z)]) for z in (-size[1], size[1])])
        grow = 0.0
    elif typ == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        local, grow = _UNIT_SPHERE * size[:3], 0.0
    else:  # meshes and the rest: their axis-aligned bounding box in the geom frame
        centre, half = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
        local = centre + _UNIT_CUBE * half
        grow = 0.0
    return data.geom_xpos[g] + local @ data.geom_xmat[g].reshape(3, 3).T, float(grow)


@functools.cache
def object_info(kind: str) -> ObjectInfo:
    """Bounding circle, height and mass of an object kind (compiled alone, at its file pose).

    Raises:
        ValueError: no such kind (the message lists the kinds).
    """
    model = mujoco.MjSpec.from_file(str(_object_path(kind))).compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    radius = 0.0
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for g in range(model.ngeom):
        pts, grow = geom_hull(model, data, g)
        radius = max(radius, float(np.hypot(pts[:, 0], pts[:, 1]).max()) + grow)
        lo, hi = np.minimum(lo, pts.min(axis=0) - grow), np.maximum(hi, pts.max(axis=0) + grow)
    return ObjectInfo(
        kind=kind, radius=radius, height=float(hi[2]), bottom=float(lo[2]), mass=float(model.body_mass.sum()),
        has_cap=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, FILE_BODIES[CAP_PREFIX]) >= 0,
        footprint_center=(float(lo[0] + hi[0]) / 2, float(lo[1] + hi[1]) / 2),
        footprint_half=(float(hi[0] - lo[0]) / 2, float(hi[1] - lo[1]) / 2),
    )


# ------------------------------------------------------------------ the table


def table_from_numerics(numerics: dict[str, list[float]]) -> Table:
    """A :class:`Table` from custom numerics by name (``table_top``, ``table_reach``).

    Raises:
        ValueError: a numeric is missing, of the wrong size, or the reach is not on the table.
    """
    for name, size in (("table_top", 5), ("table_reach", 4)):
        if name not in numerics:
            raise ValueError(f"the cell has no custom numeric {name!r}")
        if len(numerics[name]) != size:
            raise ValueError(f"custom numeric {name!r} has {len(numerics[name])} values, expected {size}")
    top = tuple(float(v) for v in numerics["table_top"])
    reach = tuple(float(v) for v in numerics["table_reach"])
    if not (top[0] <= reach[0] < reach[1] <= top[1] and top[2] <= reach[2] < reach[3] <= top[3]):
        raise ValueError(f"table_reach {reach} is not a rectangle inside table_top {top[:4]}")
    return Table(top=top, reach=reach)


def table_of_spec(spec: mujoco.MjSpec) -> Table:
    """The table of a cell spec, from its custom numerics."""
    return table_from_numerics({n.name: list(n.data) for n in spec.numerics})


def table_of_model(model: mujoco.MjModel) -> Table:
    """The table of a compiled cell, from its custom numerics."""
    nums = {}
    for i in range(model.nnumeric):
        adr, n = model.numeric_adr[i], model.numeric_size[i]
        nums[mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_NUMERIC, i)] = list(model.numeric_data[adr:adr + n])
    return table_from_numerics(nums)


@functools.lru_cache(maxsize=8)
def cell_table(cell: str = "torso") -> Table:
    """The table of ``models/<cell>.xml`` (read from the spec, nothing compiled).

    Raises:
        FileNotFoundError: no such cell model.
    """
    path = MODELS_DIR / f"{cell}.xml"
    if not path.is_file():
        raise FileNotFoundError(f"no cell model {path}")
    return table_of_spec(mujoco.MjSpec.from_file(str(path)))


# ------------------------------------------------------------------ scenario files


def list_scenarios() -> list[str]:
    """Names of every scenario: the stems of ``models/scenarios/*.yaml``."""
    return sorted(p.stem for p in SCENARIOS_DIR.glob("*.yaml"))


def read_scenario_file(name: str) -> dict:
    """The validated content of ``models/scenarios/<name>.yaml``.

    Raises:
        ValueError: unknown name (listing the valid ones), or a malformed file (naming the field).
    """
    if not isinstance(name, str) or name not in list_scenarios():
        raise ValueError(f"unknown scenario {name!r}; scenarios: {list_scenarios()}")
    path = SCENARIOS_DIR / f"{name}.yaml"
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"scenario file {path}: not YAML: {e}") from e
    return validate_scenario_doc(doc, str(path))


def _check_finite(value: object, where: str, path: str = "") -> None:
    """JSON Schema's "number" admits NaN and infinity (YAML .nan, .inf); a pose may not."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{where}: {path or '(top)'}: {value} is not a finite number")
    if isinstance(value, dict):
        for k, v in value.items():
            _check_finite(v, where, f"{path}/{k}" if path else str(k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _check_finite(v, where, f"{path}/{i}" if path else str(i))


def validate_scenario_doc(doc: object, where: str = "scenario") -> dict:
    """Check a scenario document against :data:`FILE_SCHEMA`, kinds and instance names.

    Raises:
        ValueError: naming the offending field.
    """
    try:
        jsonschema.validate(doc, FILE_SCHEMA)
    except jsonschema.ValidationError as e:
        path = "/".join(str(p) for p in e.absolute_path) or "(top)"
        raise ValueError(f"{where}: {path}: {e.message}") from None
    _check_finite(doc, where)
    seen = set()
    for i, obj in enumerate(doc["objects"]):
        _object_path(obj["kind"])
        inst = obj.get("name", obj["kind"])
        if not INSTANCE_RE.match(inst):
            raise ValueError(f"{where}: objects/{i}: instance name {inst!r} must match {INSTANCE_RE.pattern}")
        if inst in seen:
            raise ValueError(f"{where}: objects/{i}: instance name {inst!r} used twice (give a 'name')")
        seen.add(inst)
        if obj.get("region") == "box" and "box" not in doc:
            raise ValueError(f"{where}: objects/{i}: region 'box' but the scenario has no box")
    return doc


# ------------------------------------------------------------------ drawing poses


def _pose(x: float, y: float, z: float, yaw: float) -> Pose:
    """A pose from a position and a yaw about z; the yaw wrapped to [-pi, pi] so that qw >= 0."""
    return (float(x), float(y), float(z), *(float(q) for q in yaw_quat(math.remainder(yaw, 2.0 * math.pi))))


def _rect_gap(px: float, py: float, centre: tuple[float, float], half: tuple[float, float],
              yaw: float) -> float:
    """Distance (m) from a point to a rectangle (centre, half sizes, yaw); 0 inside."""
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = px - centre[0], py - centre[1]
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    return math.hypot(max(abs(lx) - half[0], 0.0), max(abs(ly) - half[1], 0.0))


class _Drawer:
    """Rejection sampling of poses, in file order, from one numpy Generator."""

    def __init__(self, table: Table, clearance: float, rng: np.random.Generator, where: str):
        self.table, self.clearance, self.rng, self.where = table, clearance, rng, where
        self.discs: list[tuple[float, float, float]] = []  # x, y, r of things on the table
        self.rects: list[tuple[tuple[float, float], tuple[float, float], float]] = []  # centre, half, yaw
        self.stack: list[tuple[Rect, float]] = []  # footprint (box frame) and top z of box objects

    def _free(self, x: float, y: float, r: float) -> bool:
        c = self.clearance
        if any(math.hypot(x - dx, y - dy) < r + dr + c for dx, dy, dr in self.discs):
            return False
        return all(_rect_gap(x, y, ctr, half, yaw) >= r + c for ctr, half, yaw in self.rects)

    def _uniform(self, rect: tuple[float, float, float, float], margin: tuple[float, float], what: str):
        x0, x1, y0, y1 = rect[0] + margin[0], rect[1] - margin[0], rect[2] + margin[1], rect[3] - margin[1]
        if x0 > x1 or y0 > y1:
            raise ValueError(f"{self.where}: {what} does not fit in its region {rect}")
        return self.rng.uniform(x0, x1), self.rng.uniform(y0, y1)

    def on_table(self, region: str, r: float, what: str) -> tuple[float, float]:
        rect = self.table.region(region)
        for _ in range(MAX_TRIES):
            x, y = self._uniform(rect, (r, r), what)
            if self._free(x, y, r):
                self.discs.append((x, y, r))
                return x, y
        raise ValueError(f"{self.where}: no free place for {what} in {region} after {MAX_TRIES} tries")

    def target(self, region: str, size: tuple[float, float]) -> TargetArea:
        rect = self.table.region(region)
        half = (size[0] / 2, size[1] / 2)
        for _ in range(MAX_TRIES):
            x, y = self._uniform(rect, half, "the target area")
            if self._free(x, y, math.hypot(*half)):
                self.rects.append(((x, y), half, 0.0))
                return TargetArea(center=(float(x), float(y), self.table.z),
                                  size=(float(size[0]), float(size[1])))
        raise ValueError(f"{self.where}: no free place for the target area after {MAX_TRIES} tries")

    def box(self, spec: dict) -> BoxFixture:
        ix, iy, iz = (float(v) for v in spec["inner_size"])
        wall = float(spec["wall"])
        ox, oy = (float(v) for v in spec.get("offset", (0.0, 0.0)))
        yaw = float(spec.get("yaw", 0.0))
        x0, x1, y0, y1 = self.table.reach
        x, y = 0.5 * (x0 + x1) + ox, 0.5 * (y0 + y1) + oy
        half = (ix / 2 + wall, iy / 2 + wall)
        corners = [(x + sx * half[0] * math.cos(yaw) - sy * half[1] * math.sin(yaw),
                    y + sx * half[0] * math.sin(yaw) + sy * half[1] * math.cos(yaw))
                   for sx in (-1, 1) for sy in (-1, 1)]
        if not all(x0 <= cx <= x1 and y0 <= cy <= y1 for cx, cy in corners):
            raise ValueError(f"{self.where}: the box {2 * half[0]:.3f} x {2 * half[1]:.3f} m at "
                             f"({x:.3f}, {y:.3f}) does not fit in the table reach {self.table.reach}")
        self.rects.append(((x, y), half, yaw))
        return BoxFixture(pose=_pose(x, y, self.table.z, yaw), inner_size=(ix, iy, iz), wall=wall)

    def in_box(self, box: BoxFixture, info: ObjectInfo, yaw: float | None,
               what: str) -> tuple[float, float, float, float]:
        """A place in the box for an object, and its yaw there (drawn with the place unless fixed).

        Its footprint keeps ``clearance`` from the walls, and from the other objects if the floor
        has room (``STACK_TRIES`` draws); otherwise it goes where the objects below it are lowest
        and is dropped from just above them.

        Args:
            yaw: fixed yaw in the box frame, rad, or None to draw it.

        Returns:
            (x, y, z) of its origin in the world, m, and its yaw in the box frame, rad.
        """
        ix, iy, _ = box.inner_size
        c = self.clearance
        best, fits = None, 0
        for _ in range(MAX_TRIES):
            lx, ly = self._uniform((-ix / 2, ix / 2, -iy / 2, iy / 2), (0.0, 0.0), what)
            lyaw = float(self.rng.uniform(0.0, 2.0 * math.pi)) if yaw is None else yaw
            rect = info.footprint(lx, ly, lyaw)
            corners = rect.corners()
            if np.any(np.abs(corners[:, 0]) > ix / 2 - c) or np.any(np.abs(corners[:, 1]) > iy / 2 - c):
                continue  # too close to a wall
            below = [top for other, top in self.stack if not other.gap_exceeds(rect, BOX_GAP_M)]
            support = max(below, default=box.pose[2] + box.wall)
            if best is None or support < best[0]:
                best = (support, lx, ly, lyaw, rect)
            fits += 1
            if not below or fits >= STACK_TRIES:
                break
        if best is None:
            size = f"{2 * info.footprint_half[0]:.3f} x {2 * info.footprint_half[1]:.3f} m"
            raise ValueError(f"{self.where}: {what} ({size}) does not fit in the box {box.inner_size[:2]} m "
                             f"with clearance {c} m")
        support, lx, ly, lyaw, rect = best
        z = support + DROP_GAP_M - info.bottom
        self.stack.append((rect, z + info.height))
        bx, by = box.pose[:2]
        byaw = 2.0 * math.atan2(box.pose[6], box.pose[3])
        cb, sb = math.cos(byaw), math.sin(byaw)
        return bx + cb * lx - sb * ly, by + sb * lx + cb * ly, z, lyaw


def load_scenario(name: str, seed: int = 0, table: Table | None = None, cell: str = "torso",
                  options: tuple[tuple[str, object], ...] | None = None) -> Scenario:
    """Draw scenario ``name`` from ``seed``: deterministic, and every pose within its constraints.

    Args:
        name: a scenario of :func:`list_scenarios`.
        seed: non-negative integer seed of the numpy Generator.
        table: the table to place on; default: that of ``models/<cell>.xml``.
        cell: the cell whose table and physics options are used unless given.
        options: physics options for settling the box's objects (:func:`options_of_spec`).

    Raises:
        ValueError: unknown name (the message lists the valid ones), bad seed, malformed file, or
            objects that do not fit their regions.
    """
    doc = read_scenario_file(name)
    return draw_scenario(doc, name, seed, table or cell_table(cell),
                         cell_options(cell) if options is None else options)


def options_of_spec(spec: mujoco.MjSpec) -> tuple[tuple[str, object], ...]:
    """The physics options of a cell spec that settling objects depends on, as (name, value)."""
    return tuple((k, copy.copy(getattr(spec.option, k))) for k in SETTLE_OPTIONS)


@functools.lru_cache(maxsize=8)
def cell_options(cell: str = "torso") -> tuple[tuple[str, object], ...]:
    """:func:`options_of_spec` of ``models/<cell>.xml``."""
    path = MODELS_DIR / f"{cell}.xml"
    if not path.is_file():
        raise FileNotFoundError(f"no cell model {path}")
    return options_of_spec(mujoco.MjSpec.from_file(str(path)))


def draw_scenario(doc: dict, name: str, seed: int, table: Table,
                  options: tuple[tuple[str, object], ...] = ()) -> Scenario:
    """Draw the poses of a scenario document (the content of a scenario file) from ``seed``.

    Objects in the box are dropped in a simulation of the box alone (physics ``options`` as
    :func:`cell_options` gives them) and their poses at rest are returned: the cell then starts
    with them settled.  A drop that does not come to rest in the box is drawn again.

    Raises:
        ValueError: bad seed, malformed document, or objects that do not fit their regions.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    where = f"scenario {name!r}"
    doc = validate_scenario_doc(doc, where)
    clearance = float(doc.get("clearance", 0.01))
    rng = np.random.default_rng(int(seed))
    drawer = _Drawer(table, clearance, rng, where)
    box = drawer.box(doc["box"]) if "box" in doc else None
    target = None
    if "target_area" in doc:
        ta = doc["target_area"]
        target = drawer.target(ta.get("region", "table"), tuple(ta["size"]))
    objs = [(o.get("name", o["kind"]), o["kind"], o.get("region", "table"), o) for o in doc["objects"]]
    poses: dict[str, Pose] = {}
    for inst, kind, region, obj in objs:
        if region != "box":
            # drawn even when fixed, so that fixing one object's yaw moves no other object
            yaw = float(obj.get("yaw", rng.uniform(0.0, 2.0 * math.pi)))
            x, y = drawer.on_table(region, object_info(kind).radius, f"object {inst!r}")
            poses[inst] = _pose(x, y, table.z + DROP_GAP_M - object_info(kind).bottom, yaw)
    in_box = [(inst, kind, obj) for inst, kind, region, obj in objs if region == "box"]
    if in_box:
        poses.update(_drop_into_box(drawer, box, in_box, options))
    placements = tuple(Placement(inst, kind, poses[inst]) for inst, kind, _, _ in objs)
    return Scenario(name=name, seed=int(seed), placements=placements, box=box, target_area=target,
                    regions=tuple((inst, region) for inst, _, region, _ in objs), clearance=clearance,
                    description=doc["description"],
                    held=tuple(inst for inst, _, _, obj in objs if obj.get("held", False)))


def _drop_into_box(drawer: _Drawer, box: BoxFixture, objs: list[tuple[str, str, dict]],
                   options: tuple[tuple[str, object], ...]) -> dict[str, Pose]:
    """Draw places in the box, drop the objects there and return their poses at rest.

    Up to ``BOX_DRAWS`` draws; the calmest is kept if none comes fully to rest.
    """
    best = None
    for _ in range(BOX_DRAWS):
        drawer.stack = []
        dropped = []
        box_yaw = 2.0 * math.atan2(box.pose[6], box.pose[3])
        for inst, kind, obj in objs:
            x, y, z, yaw = drawer.in_box(box, object_info(kind), obj.get("yaw"), f"object {inst!r}")
            dropped.append(Placement(inst, kind, _pose(x, y, z, yaw + box_yaw)))
        poses, unrest = _settle(box, tuple(dropped), options)
        if best is None or unrest < best[1]:
            best = (poses, unrest)
        if unrest == 0.0:
            break
    return best[0]


def _settle(box: BoxFixture, placements: tuple[Placement, ...],
            options: tuple[tuple[str, object], ...]) -> tuple[dict[str, Pose], float]:
    """Simulate the box with ``placements`` until at rest (or ``SETTLE_MAX_S``).

    Returns:
        The poses reached, and 0 if every object came to rest inside the box, else how far from
        that it was (the fastest speed, m/s, plus 1 for each object out of the box).
    """
    spec = mujoco.MjSpec()
    for key, value in options:
        setattr(spec.option, key, value)
    add_objects(spec, Scenario("settle", 0, placements, box=box))
    model = spec.compile()
    data = mujoco.MjData(model)
    bodies = [model.body(OBJECT_PREFIX + p.instance).id for p in placements]
    steps, calm, vel = int(SETTLE_MAX_S / model.opt.timestep), 0, np.zeros(6)
    speed = np.inf
    for k in range(steps):
        mujoco.mj_step(model, data)
        speed = 0.0
        for b in bodies:
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, b, vel, 0)
            speed = max(speed, float(np.linalg.norm(vel[3:]) + np.linalg.norm(vel[:3]) * SETTLE_REACH_M))
        calm = calm + 1 if speed < SETTLE_SPEED_MPS else 0
        if calm * model.opt.timestep >= SETTLE_CALM_S and k * model.opt.timestep >= SETTLE_MIN_S:
            break
    out = sum(not _com_in_box(box, data.xipos[b]) for b in bodies)
    unrest = (0.0 if calm * model.opt.timestep >= SETTLE_CALM_S else speed) + out
    poses = {p.instance: tuple(float(v) for v in (*data.xpos[b], *data.xquat[b]))
             for p, b in zip(placements, bodies, strict=True)}
    return poses, unrest


def _com_in_box(box: BoxFixture, com: np.ndarray) -> bool:
    """Whether a point is inside the box's inner volume (up to its rim)."""
    bx, by, bz = box.pose[:3]
    yaw = 2.0 * math.atan2(box.pose[6], box.pose[3])
    c, s = math.cos(yaw), math.sin(yaw)
    lx, ly = c * (com[0] - bx) + s * (com[1] - by), -s * (com[0] - bx) + c * (com[1] - by)
    ix, iy, iz = box.inner_size
    return abs(lx) <= ix / 2 and abs(ly) <= iy / 2 and bz + box.wall <= com[2] <= bz + box.wall + iz


# ------------------------------------------------------------------ building


def _check_pose(pose: Pose, what: str) -> None:
    if len(pose) != 7 or not all(math.isfinite(float(v)) for v in pose):
        raise ValueError(f"{what}: pose must be 7 finite numbers (x y z qw qx qy qz), got {pose!r}")
    if abs(math.sqrt(sum(float(q) ** 2 for q in pose[3:])) - 1.0) > 1e-6:
        raise ValueError(f"{what}: quaternion {tuple(pose[3:])} is not unit")


def _add_box(spec: mujoco.MjSpec, box: BoxFixture) -> None:
    """The open box as one static body ``box``: a floor and four walls (box geoms)."""
    _check_pose(box.pose, "box")
    ix, iy, iz = box.inner_size
    w = box.wall
    body = spec.worldbody.add_body(name=BOX_BODY, pos=list(box.pose[:3]), quat=list(box.pose[3:]))
    hz = (iz + w) / 2
    parts = {
        "floor": ((ix / 2 + w, iy / 2 + w, w / 2), (0.0, 0.0, w / 2)),
        "wall_xp": ((w / 2, iy / 2 + w, hz), (ix / 2 + w / 2, 0.0, hz)),
        "wall_xn": ((w / 2, iy / 2 + w, hz), (-ix / 2 - w / 2, 0.0, hz)),
        "wall_yp": ((ix / 2, w / 2, hz), (0.0, iy / 2 + w / 2, hz)),
        "wall_yn": ((ix / 2, w / 2, hz), (0.0, -iy / 2 - w / 2, hz)),
    }
    for part, (half, pos) in parts.items():
        floor = part == "floor"
        body.add_geom(name=f"{BOX_BODY}_{part}", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half),
                      pos=list(pos), rgba=list(BOX_RGBA), solimp=list(OBJECT_SOLIMP),
                      friction=list(BOX_FLOOR_FRICTION if floor else BOX_FRICTION),
                      condim=BOX_FLOOR_CONDIM if floor else 4, priority=BOX_FLOOR_PRIORITY if floor else 0)


def _add_target(spec: mujoco.MjSpec, area: TargetArea) -> None:
    """The target area as a 1 mm thick, non-colliding mat on the table (visible to the camera)."""
    half_thick = 0.0005
    body = spec.worldbody.add_body(name=TARGET_BODY,
                                   pos=[area.center[0], area.center[1], area.center[2] + half_thick])
    body.add_geom(name=TARGET_BODY, type=mujoco.mjtGeom.mjGEOM_BOX,
                  size=[area.size[0] / 2, area.size[1] / 2, half_thick],
                  rgba=list(TARGET_RGBA), contype=0, conaffinity=0)


def _rename(spec: mujoco.MjSpec, inst: str) -> None:
    """Give an attached object the contract's names: ``<inst>/obj`` -> ``obj_<inst>``, likewise cap.

    Only the top-level bodies and their freejoints are renamed; the equalities naming those
    bodies are updated with them.  (Tendons name joints, which keep their ``<inst>/`` names.)
    """
    renames = {f"{inst}/{FILE_BODIES[k]}": k + inst for k in FILE_BODIES}
    for old, new in renames.items():
        body = spec.body(old)
        if body is None:
            continue
        body.name = new
        joint = spec.joint(old)
        if joint is not None:
            joint.name = new
    for eq in spec.equalities:
        eq.name1 = renames.get(eq.name1, eq.name1)
        eq.name2 = renames.get(eq.name2, eq.name2)


def add_objects(spec: mujoco.MjSpec, scenario: Scenario) -> None:
    """Add a scenario's box, target area and objects to a cell spec, in place.

    Each object file is attached at its placement: its body and freejoint ``obj`` become
    ``obj_<instance>`` (a bottle's ``cap`` becomes ``cap_<instance>``), every other name in the
    file is prefixed ``<instance>/`` (e.g. ``bottle_1/nut_hinge``, see :mod:`common.caps`).

    Raises:
        ValueError: unknown kind, bad instance name or pose, or a name already in the spec.
    """
    if scenario.box is not None:
        _add_box(spec, scenario.box)
    if scenario.target_area is not None:
        _add_target(spec, scenario.target_area)
    seen = set()
    for inst, kind, pose in scenario.placements:
        if not isinstance(inst, str) or not INSTANCE_RE.match(inst) or inst in seen:
            raise ValueError(f"instance name {inst!r} must be unique and match {INSTANCE_RE.pattern}")
        seen.add(inst)
        _check_pose(pose, f"object {inst!r}")
        for prefix in FILE_BODIES:
            if spec.body(prefix + inst) is not None:
                raise ValueError(f"the spec already has a body {prefix + inst!r}")
        child = mujoco.MjSpec.from_file(str(_object_path(kind)))
        frame = spec.worldbody.add_frame(pos=list(pose[:3]), quat=list(pose[3:]))
        spec.attach(child, frame=frame, prefix=f"{inst}/")
        _rename(spec, inst)
    for inst in scenario.held:
        if inst not in seen:
            raise ValueError(f"held object {inst!r} is not one of the scenario's objects {sorted(seen)}")
        _hold(spec, inst)


#: Time constant (s) and damping ratio, and impedance, of a held object's weld: as stiff as the caps' welds.
#: With MuJoCo's default impedance (0.9-0.95) the weld alone held bottle 6 at 140 N/m (even at 0.005 s),
#: so the table's friction held it wherever a push had left it (0.02 s): 1.3 mm after 20 N, 3.4 mm more
#: after 40 N, and over the bus the twists of the unscrew without its reactive adaptation dragged bottles
#: 10-31 mm, the cap out from between fingers that came back to the same pose (Dec. 24).  This one: 0.4 mm
#: under 5 N, 2.4 mm under 40 N, and back to 0.
HOLD_SOLREF = (0.004, 1.0)
HOLD_SOLIMP = (0.99, 0.999, 0.001, 0.5, 2.0)


def _hold(spec: mujoco.MjSpec, inst: str) -> None:
    """Weld ``obj_<inst>`` to the world at its placed pose (the weld's default relative pose)."""
    weld = spec.add_equality()
    weld.type = mujoco.mjtEq.mjEQ_WELD
    weld.objtype = mujoco.mjtObj.mjOBJ_BODY
    weld.name1, weld.name2 = OBJECT_PREFIX + inst, "world"
    weld.name = f"{inst}/held"
    weld.solref = HOLD_SOLREF
    weld.solimp = HOLD_SOLIMP
    # anchor at the body's origin, relative pose from the reference configuration (zero quaternion),
    # torque scale 1: a new equality's data is a joint polynomial's default (0 1 0 ...), which as a
    # weld's anchor would hold the body about a point 1 m away
    data = np.zeros(len(weld.data))
    data[10] = 1.0
    weld.data = data


def object_bodies(model: mujoco.MjModel) -> list[str]:
    """Names of the scenario's free bodies in ``model``: every ``obj_*`` and ``cap_*`` with a freejoint."""
    out = []
    for b in range(model.nbody):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or ""
        if not name.startswith((OBJECT_PREFIX, CAP_PREFIX)) or model.body_jntnum[b] < 1:
            continue
        if model.jnt_type[model.body_jntadr[b]] == mujoco.mjtJoint.mjJNT_FREE:
            out.append(name)
    return out
