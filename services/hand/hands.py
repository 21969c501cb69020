"""What each hand kind is: its fingers, closing joints, preshapes, and where they sit in a model.

Three kinds, after the manuals of the real hands:

* ``barrett`` (right arm, BH8-like): one spread joint shared by F1 and F2, and per
  finger a proximal joint with the distal coupled to it by a joint equality (so
  one actuator per finger).  Spread 0 deg: F1 and F2 side by side opposing F3
  (cylindrical, hook); 60 deg: three fingers equally spaced (spherical);
  F1 and F2 opposed (pinch, two-finger).  The manual's spread scale puts the
  opposed pinch at 180 deg; in our model each of F1 and F2 turns by the full
  spread angle (``models/barrett_bh8.xml``), so they oppose at 90 deg and 180 deg
  would make all three close the same way: the pinch uses 90 deg.
* ``sdh2`` (left arm, Schunk SDH2-like): two actuated joints per finger and one
  rotation joint turning two fingers about their axes (the second rotating
  finger follows by a joint equality).  Rotation 0: the two fingers parallel,
  opposing the thumb (cylindrical, hook); 60 deg: tripod (spherical); 90 deg:
  the two fingers opposed (pinch, central grasp).
* ``parallel`` (the Panda cell's arm, Franka-Hand-like parallel-jaw gripper): two fingers on
  prismatic joints, no spread joint; the only preshape is the pinch (the others need fingers that
  wrap around an object, and the driver refuses them naming the valid one).

A finger's *closure* is a number 0 (open) .. 1 (closed) mapped linearly onto its
closing joints; the hand's *aperture* is ``1 - closure`` of the fingers a
preshape uses.  :class:`HandLayout` binds a kind to the actuators, joints and
taxel sites of one MjModel by the naming convention of the model contract.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import mujoco
import numpy as np

from common.cell import hand_device

#: hand kind mounted on each arm side of the torso cell (other cells: :func:`kinds_of_cell`)
KIND_OF_SIDE = {"right": "barrett", "left": "sdh2"}
#: hand kind of each hand model file (the cells' custom texts ``{side}_hand`` name the files)
KIND_OF_FILE = {"barrett_bh8.xml": "barrett", "sdh2.xml": "sdh2", "parallel_gripper.xml": "parallel"}


@dataclasses.dataclass(frozen=True)
class Preshape:
    """A named hand configuration.

    Attributes:
        name: ``cylindrical`` | ``spherical`` | ``hook`` | ``pinch``.
        spread_rad: the spread (Barrett) or finger rotation (SDH2) joint, rad.
        active: the fingers that grasp; the others stay open.
    """
    name: str
    spread_rad: float
    active: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class ClosingJoint:
    """One joint a finger closes with: ``q = open + closure * (closed - open)`` in rad."""
    joint: str  # name without the ``{side}_hand_`` prefix
    open_rad: float
    closed_rad: float


@dataclasses.dataclass(frozen=True)
class HandKind:
    """The static description of one kind of hand.

    Attributes:
        name: ``barrett`` | ``sdh2`` | ``parallel``.
        fingers: finger names, e.g. ``("f1", "f2", "f3")`` (also the pad names).
        spread_joint: the preshape joint (name without the ``{side}_hand_`` prefix); None for a
            hand without one (the parallel gripper): its preshapes then all have ``spread_rad`` 0.
        closing: per finger, the actuated joints it closes with.
        preshapes: name -> :class:`Preshape`.
        default_preshape: the preshape the driver starts in.
    """
    name: str
    fingers: tuple[str, ...]
    spread_joint: str | None
    closing: dict[str, tuple[ClosingJoint, ...]]
    preshapes: dict[str, Preshape]
    default_preshape: str = "cylindrical"


def _deg(d: float) -> float:
    return math.radians(d)


# Barrett: closure 0..1 = proximal 0..140 deg (its full range; the distal follows at 1/3).
# Hook and pinch use F1 and F2; F3 stays open.
BARRETT = HandKind(
    name="barrett",
    fingers=("f1", "f2", "f3"),
    spread_joint="spread",
    closing={f: (ClosingJoint(f"{f}_prox", 0.0, _deg(140.0)),) for f in ("f1", "f2", "f3")},
    preshapes={
        "cylindrical": Preshape("cylindrical", 0.0, ("f1", "f2", "f3")),
        "hook": Preshape("hook", 0.0, ("f1", "f2")),
        "spherical": Preshape("spherical", _deg(60.0), ("f1", "f2", "f3")),
        "pinch": Preshape("pinch", _deg(90.0), ("f1", "f2")),  # F1 and F2 opposed in our model
    },
)

# SDH2 closing profile (ours): open bends the proximal back 20 deg so the fingertips stand wider
# than straight fingers; closed (proximal 80, distal 60 deg) wraps the fingertips over the palm.
# Hook and pinch use the two rotating fingers F1, F3; the thumb F2 stays open.
SDH2 = HandKind(
    name="sdh2",
    fingers=("f1", "f2", "f3"),
    spread_joint="rot",
    closing={f: (ClosingJoint(f"{f}_prox", _deg(-20.0), _deg(80.0)),
                 ClosingJoint(f"{f}_dist", _deg(0.0), _deg(60.0))) for f in ("f1", "f2", "f3")},
    preshapes={
        "cylindrical": Preshape("cylindrical", 0.0, ("f1", "f2", "f3")),
        "hook": Preshape("hook", 0.0, ("f1", "f3")),
        "spherical": Preshape("spherical", _deg(60.0), ("f1", "f2", "f3")),
        "pinch": Preshape("pinch", _deg(90.0), ("f1", "f3")),
    },
)

# Parallel-jaw gripper (models/parallel_gripper.xml): closure 0..1 = each finger's face from 0.04 m
# off the centre (open, 80 mm between the faces) to the centre (closed).  Two opposed fingers make
# only the pinch: cylindrical, spherical and hook need fingers wrapping around an object and do not
# exist on it; the driver refuses them, naming the one valid preshape.
PARALLEL = HandKind(
    name="parallel",
    fingers=("f1", "f2"),
    spread_joint=None,
    closing={f: (ClosingJoint(f"{f}_slide", 0.04, 0.0),) for f in ("f1", "f2")},
    preshapes={"pinch": Preshape("pinch", 0.0, ("f1", "f2"))},
    default_preshape="pinch",
)

KINDS = {k.name: k for k in (BARRETT, SDH2, PARALLEL)}
PRESHAPES = ("cylindrical", "spherical", "hook", "pinch")


@functools.cache
def kinds_of_cell(cell: str) -> dict[str, str]:
    """Side -> hand kind name of a cell model, from its custom texts ``{side}_hand`` (:data:`KIND_OF_FILE`).

    Raises:
        ValueError: a hand file of no known kind.
    """
    from common.cell import hand_files  # late: builds the cell spec

    out = {}
    for side, file in hand_files(cell).items():
        if file not in KIND_OF_FILE:
            raise ValueError(f"cell {cell!r} side {side!r}: hand file {file!r} is of no known kind "
                             f"({sorted(KIND_OF_FILE)})")
        out[side] = KIND_OF_FILE[file]
    return out


def kind_for_side(side: str, cell: str = "torso") -> HandKind:
    """The hand kind on an arm side of a cell model; raises ValueError for an unknown side."""
    of_side = KIND_OF_SIDE if cell == "torso" else kinds_of_cell(cell)
    if side not in of_side:
        raise ValueError(f"side {side!r} is not one of {sorted(of_side)}")
    return KINDS[of_side[side]]


# ------------------------------------------------------------------ binding to a model


@dataclasses.dataclass(frozen=True)
class Pad:
    """One finger's tactile grid: its fingertip pad, then its proximal pad if it has one (the SDH2).

    The sim publishes a finger's pads as one grid, rows concatenated (the SDH2: 8 x 3, rows 0-3 the
    distal link from its joint to the tip, rows 4-7 the proximal link from its joint to the distal
    joint); a source that sends the fingertip rows only is read as such.

    Attributes:
        finger: finger name (``f1`` ...).
        shape: (rows, cols) of the whole taxel grid.
        site_ids: (rows*cols,) taxel site ids, row-major.
        tip_taxels: how many of them, from the first, are the fingertip pad's.
    """
    finger: str
    shape: tuple[int, int]
    site_ids: tuple[int, ...]
    tip_taxels: int = 0

    def __post_init__(self):
        if self.tip_taxels == 0:
            object.__setattr__(self, "tip_taxels", len(self.site_ids))


@dataclasses.dataclass(frozen=True)
class HandLayout:
    """One hand kind bound to one MjModel.

    Attributes:
        side: ``right`` | ``left``.
        kind: the :class:`HandKind`.
        act_names: (n_act,) actuator names, in the order of ``HandHwCommand.q_ref``.
        act_joints: (n_act,) joint names (full, side-prefixed) the actuators drive.
        act_range: (n_act, 2) joint range of each actuated joint, rad.
        act_effort: (n_act,) default effort limit (the actuator's forcerange), N m.
        act_kp: (n_act,) position gain of each actuator, N m / rad.
        act_kv: (n_act,) velocity gain of each actuator, N m s / rad.
        spread_act: index of the spread actuator in ``act_names``; None for a hand without one.
        finger_acts: per finger, indices of its closing actuators.
        finger_open: per finger, (k,) open positions of its closing joints, rad.
        finger_closed: per finger, (k,) closed positions, rad.
        joint_names: every hand joint (full names), in model order.
        joint_qpos: (n_joint,) qpos address of each hand joint.
        hand_site: id of the ``{side}_hand_frame`` site.
        pads: per finger its :class:`Pad`.
    """
    side: str
    kind: HandKind
    act_names: tuple[str, ...]
    act_joints: tuple[str, ...]
    act_range: np.ndarray
    act_effort: np.ndarray
    act_kp: np.ndarray
    act_kv: np.ndarray
    spread_act: int | None
    finger_acts: dict[str, tuple[int, ...]]
    finger_open: dict[str, np.ndarray]
    finger_closed: dict[str, np.ndarray]
    joint_names: tuple[str, ...]
    joint_qpos: tuple[int, ...]
    hand_site: int
    pads: dict[str, Pad]

    @functools.cached_property
    def finger_act_index(self) -> dict[str, np.ndarray]:
        """Per finger, ``finger_acts`` as an index array (the control loop indexes with it every tick)."""
        return {f: np.array(a, dtype=int) for f, a in self.finger_acts.items()}

    @property
    def n_act(self) -> int:
        return len(self.act_names)

    def servo_time_constant(self, finger: str) -> float:
        """Slowest ``kv / kp`` (s) of a finger's closing servos: how long its joints lag a step."""
        acts = list(self.finger_acts[finger])
        kp = np.maximum(self.act_kp[acts], 1e-9)
        return float(np.max(self.act_kv[acts] / kp))


def bind(model: mujoco.MjModel, side: str, expect: str | None = None) -> HandLayout:
    """Bind the hand kind of ``side`` in ``model`` through :func:`common.cell.hand_device`.

    Args:
        model: the cell.
        side: the arm side.
        expect: the kind the caller expects; None = the torso's :data:`KIND_OF_SIDE` for its
            sides, else whatever kind the model's hand is.

    Raises:
        ValueError: the model's hand is not the expected kind, or a joint, actuator or
            site the kind needs is missing (the text names it).
    """
    dev = hand_device(model, side)
    expect = expect if expect is not None else KIND_OF_SIDE.get(side, dev.kind)
    kind = KINDS[expect]
    if dev.kind != kind.name:
        raise ValueError(f"hand {side}: the model's hand is a {dev.kind}, the driver expects a {kind.name}")
    prefix = f"{side}_hand_"
    index = {j: k for k, j in enumerate(dev.actuator_joints)}

    def act_of(joint: str) -> int:
        if prefix + joint not in index:
            raise ValueError(f"model has no actuator driving joint {prefix + joint!r} "
                             f"(actuators: {dev.actuator_names})")
        return index[prefix + joint]

    act_range = np.array([dev.joint_range[dev.joint_names.index(j)] for j in dev.actuator_joints],
                         dtype=float)
    finger_acts, finger_open, finger_closed = {}, {}, {}
    for f in kind.fingers:
        idx = tuple(act_of(cj.joint) for cj in kind.closing[f])
        lo, hi = act_range[list(idx), 0], act_range[list(idx), 1]
        finger_acts[f] = idx
        finger_open[f] = np.clip([cj.open_rad for cj in kind.closing[f]], lo, hi)
        finger_closed[f] = np.clip([cj.closed_rad for cj in kind.closing[f]], lo, hi)
    return HandLayout(
        side=side, kind=kind, act_names=dev.actuator_names, act_joints=dev.actuator_joints,
        act_range=act_range, act_effort=np.asarray(dev.effort_limit, dtype=float),
        act_kp=np.asarray(dev.kp, dtype=float), act_kv=np.asarray(dev.kv, dtype=float),
        spread_act=act_of(kind.spread_joint) if kind.spread_joint is not None else None,
        finger_acts=finger_acts, finger_open=finger_open, finger_closed=finger_closed,
        joint_names=dev.joint_names, joint_qpos=dev.qpos_adr, hand_site=dev.hand_site,
        pads={f: _finger_grid(dev, f) for f in kind.fingers},
    )


def _finger_grid(dev, finger: str) -> Pad:
    """The whole taxel grid of ``finger`` (its pads' rows concatenated in the order the sim publishes)."""
    pads = dev.finger_pads(finger)
    cols = {p.shape[1] for p in pads}
    if len(cols) != 1:
        raise ValueError(f"hand {dev.side} finger {finger}: pads {[p.name for p in pads]} differ in columns")
    rows = sum(p.shape[0] for p in pads)
    sites = tuple(s for p in pads for s in p.site_ids)
    return Pad(finger, (rows, cols.pop()), sites, tip_taxels=len(pads[0].site_ids))


# ------------------------------------------------------------------ closure <-> joints


def closure_to_q(layout: HandLayout, finger: str, closure: float) -> np.ndarray:
    """(k,) closing-joint positions (rad) of ``finger`` at ``closure`` 0..1."""
    o, c = layout.finger_open[finger], layout.finger_closed[finger]
    return o + float(closure) * (c - o)


def q_to_closure(layout: HandLayout, finger: str, q_act: np.ndarray) -> float:
    """Closure 0..1 (unclipped) of ``finger`` from (n_act,) actuated-joint positions (rad).

    The mean over the finger's closing joints of each joint's normalised position.
    """
    o, c = layout.finger_open[finger], layout.finger_closed[finger]
    q = np.asarray(q_act, dtype=float)[layout.finger_act_index[finger]]
    return float(np.add.reduce((q - o) / (c - o)) / len(q))  # np.mean's sum and division, without its wrapper
