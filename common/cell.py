"""The robot cell as MuJoCo and Pinocchio see it: build it, and find its devices by name.

Everyone loads the cell through this module:

* :func:`build_cell` compiles ``models/<cell>.xml`` with each arm's hand attached (and a
  scenario's objects, through ``common.scenario.add_objects``).
* :func:`arm_mjcf` writes one arm, mount to hand with the hand rigid, as an MJCF file for
  ``pinocchio.buildModelFromMJCF``, in the same world frame as the cell.
* :func:`arm_device` / :func:`hand_device` gather the names, ids and addresses of one arm or
  hand found in an ``MjModel`` by the naming convention of the model contract.

Frames: the MuJoCo world frame is the robot base frame (torso base at the origin, z up, x
forward toward the table, y to the robot's left).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from common.geometry import rot_to_quat

if TYPE_CHECKING:  # the scenario module is written by another engineer; imported lazily
    from common.scenario import Scenario

MODELS_DIR: Path = Path(__file__).resolve().parent.parent / "models"
SIDES: tuple[str, ...] = ("right", "left")
N_ARM_JOINTS = 7
#: The head RGB-D camera (intrinsics: custom numeric ``head_rgbd_intrinsics``).
CAMERA = "head_rgbd"


def _check_side(side: str) -> None:
    if side not in SIDES:
        raise ValueError(f"side {side!r} is not one of {SIDES}")


# ------------------------------------------------------------------ building the cell


def _hand_file(spec: mujoco.MjSpec, side: str) -> str:
    """The hand model file of ``side``, from the cell's custom text ``{side}_hand``."""
    text = spec.text(f"{side}_hand")
    if text is None:
        raise ValueError(f"cell has no custom text '{side}_hand' naming the hand model file")
    return text.data


def _attach_hands(spec: mujoco.MjSpec) -> None:
    """Attach each side's hand model onto its ``{side}_hand_mount`` site, names prefixed by side."""
    for side in SIDES:
        mount = spec.site(f"{side}_hand_mount")
        if mount is None:
            continue
        hand = mujoco.MjSpec.from_file(str(MODELS_DIR / _hand_file(spec, side)))
        mount.attach_body(hand.body("hand_base"), f"{side}_", "")


def cell_spec(cell: str = "torso", scenario: Scenario | None = None) -> mujoco.MjSpec:
    """The editable spec of a cell: ``models/<cell>.xml``, hands attached, scenario objects added.

    Args:
        cell: model name, the file ``models/<cell>.xml``.
        scenario: objects to add (``common.scenario.Scenario``), or None for none.

    Raises:
        FileNotFoundError: no such cell model.
        ModuleNotFoundError: a scenario was given but ``common.scenario`` is missing.
    """
    path = MODELS_DIR / f"{cell}.xml"
    if not path.is_file():
        raise FileNotFoundError(f"no cell model {path}")
    spec = mujoco.MjSpec.from_file(str(path))
    _attach_hands(spec)
    if scenario is not None:
        from common.scenario import add_objects  # lazy: written by the objects engineer

        add_objects(spec, scenario)
    return spec


def build_cell(cell: str = "torso", scenario: Scenario | None = None) -> mujoco.MjModel:
    """Compile the cell (see :func:`cell_spec`) into an ``MjModel``."""
    return cell_spec(cell, scenario).compile()


# ------------------------------------------------------------------ one arm for Pinocchio


def _cache_dir() -> Path:
    d = Path(os.environ.get("MP_CACHE_DIR", Path(tempfile.gettempdir()) / "mp-cache")) / "models"
    d.mkdir(parents=True, exist_ok=True)
    return d


def _sources_digest(cell: str) -> str:
    """Hash of every model source and of this exporter, so a generated file never outlives an edit."""
    h = hashlib.sha256(mujoco.__version__.encode())
    h.update(Path(__file__).read_bytes())
    h.update((Path(__file__).parent / "geometry.py").read_bytes())  # the exporter's quaternions
    for p in sorted(MODELS_DIR.rglob("*.xml")):
        h.update(str(p.relative_to(MODELS_DIR)).encode())
        h.update(p.read_bytes())
    h.update(cell.encode())
    return h.hexdigest()[:16]


def _fmt(values) -> str:
    return " ".join(f"{float(v):.17g}" for v in np.ravel(values))


_GEOM_TYPES = {mujoco.mjtGeom.mjGEOM_SPHERE: "sphere", mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule",
               mujoco.mjtGeom.mjGEOM_ELLIPSOID: "ellipsoid", mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinder",
               mujoco.mjtGeom.mjGEOM_BOX: "box"}


class _ArmExport:
    """One arm of a compiled cell as a plain MJCF for Pinocchio.

    Pinocchio's MJCF parser ignores the root body's placement and misplaces sites of fixed
    bodies nested in fixed bodies, so the export merges every fixed body into its nearest
    moving ancestor (a *link*): inertias are combined, geoms and sites re-expressed in the link
    frame, and each merged body leaves a site of its own name at its origin.  Everything
    fixed to the torso merges into a root link at the world origin.
    """

    def __init__(self, model: mujoco.MjModel, side: str):
        self.model, self.side = model, side
        self.skip = f"{side}_hand_"  # hand joints: the hand is rigid for the arm
        self.data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, self.data)
        mount = _id(model, mujoco.mjtObj.mjOBJ_BODY, f"{side}_mount")
        self.bodies = [b for b in range(model.nbody) if _is_descendant(model, b, mount)]
        self.link_of = {b: self._link(b, mount) for b in self.bodies}

    def _moving(self, b: int) -> bool:
        js = range(self.model.body_jntadr[b], self.model.body_jntadr[b] + self.model.body_jntnum[b])
        return any(not self.model.joint(j).name.startswith(self.skip) for j in js)

    def _link(self, b: int, mount: int) -> int:
        """Nearest moving ancestor-or-self of ``b``; -1 for the root link (fixed to the world)."""
        while b != mount:
            if self._moving(b):
                return b
            b = int(self.model.body_parentid[b])
        return -1

    def _pose(self, link: int) -> tuple[np.ndarray, np.ndarray]:
        if link < 0:
            return np.zeros(3), np.eye(3)
        return self.data.xpos[link], self.data.xmat[link].reshape(3, 3)

    def _rel(self, link: int, pos: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A world pose expressed in ``link``'s frame: (3,) position, (4,) quaternion."""
        lp, lr = self._pose(link)
        return lr.T @ (pos - lp), rot_to_quat(lr.T @ rot)

    def _inertial(self, link: int, members: list[int]) -> str:
        """Combined inertia of ``members`` in ``link``'s frame, principal axes."""
        m = self.model
        lp, lr = self._pose(link)
        masses = m.body_mass[members]
        total = float(masses.sum())
        if total <= 0:
            return '<inertial pos="0 0 0" mass="0" diaginertia="0 0 0"/>'
        coms = [lr.T @ (self.data.xipos[b] - lp) for b in members]
        com = sum(mi * ci for mi, ci in zip(masses, coms, strict=True)) / total
        tensor = np.zeros((3, 3))
        for b, mi, ci in zip(members, masses, coms, strict=True):
            r = lr.T @ self.data.ximat[b].reshape(3, 3)
            d = ci - com
            tensor += r @ np.diag(m.body_inertia[b]) @ r.T + mi * (d @ d * np.eye(3) - np.outer(d, d))
        principal, axes = np.linalg.eigh(tensor)
        if np.linalg.det(axes) < 0:
            axes[:, 0] = -axes[:, 0]
        return (f'<inertial pos="{_fmt(com)}" quat="{_fmt(rot_to_quat(axes))}" mass="{total:.17g}" '
                f'diaginertia="{_fmt(np.clip(principal, 0.0, None))}"/>')

    def _members_xml(self, link: int, pad: str) -> list[str]:
        m, d = self.model, self.data
        members = [b for b in self.bodies if self.link_of[b] == link]
        out = [pad + self._inertial(link, members)]
        if link >= 0:
            for j in range(m.body_jntadr[link], m.body_jntadr[link] + m.body_jntnum[link]):
                if not m.joint(j).name.startswith(self.skip):
                    out.append(pad + self._joint_xml(j))
        for b in members:
            if b != link:
                pos, quat = self._rel(link, d.xpos[b], d.xmat[b].reshape(3, 3))
                out.append(f'{pad}<site name="{m.body(b).name}" pos="{_fmt(pos)}" quat="{_fmt(quat)}"/>')
            for g in range(m.body_geomadr[b], m.body_geomadr[b] + m.body_geomnum[b]):
                gtype = _GEOM_TYPES.get(mujoco.mjtGeom(m.geom_type[g]))
                if gtype is not None:
                    pos, quat = self._rel(link, d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3))
                    out.append(f'{pad}<geom name="{m.geom(g).name}" type="{gtype}" '
                               f'size="{_fmt(m.geom_size[g])}" pos="{_fmt(pos)}" quat="{_fmt(quat)}" '
                               'contype="0" conaffinity="0" mass="0"/>')
        for s in range(m.nsite):
            if int(m.site_bodyid[s]) in members:
                pos, quat = self._rel(link, d.site_xpos[s], d.site_xmat[s].reshape(3, 3))
                out.append(f'{pad}<site name="{m.site(s).name}" pos="{_fmt(pos)}" quat="{_fmt(quat)}"/>')
        return out

    def _joint_xml(self, j: int) -> str:
        m = self.model
        if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ValueError(f"joint {m.joint(j).name!r} is not a hinge; the arm export handles hinges only")
        dof = m.jnt_dofadr[j]
        return (f'<joint name="{m.joint(j).name}" type="hinge" pos="{_fmt(m.jnt_pos[j])}" '
                f'axis="{_fmt(m.jnt_axis[j])}" range="{_fmt(m.jnt_range[j])}" '
                f'armature="{m.dof_armature[dof]:.17g}" damping="{m.dof_damping[dof]:.17g}" '
                f'actuatorfrcrange="{_fmt(m.jnt_actfrcrange[j])}"/>')

    def _link_xml(self, link: int, parent: int, depth: int) -> list[str]:
        pad = "  " * depth
        name = f"{self.side}_arm_root" if link < 0 else self.model.body(link).name
        if link < 0:
            pos, quat = np.zeros(3), np.array([1.0, 0, 0, 0])
        else:
            pos, quat = self._rel(parent, self.data.xpos[link], self.data.xmat[link].reshape(3, 3))
        out = [f'{pad}<body name="{name}" pos="{_fmt(pos)}" quat="{_fmt(quat)}">']
        out += self._members_xml(link, pad + "  ")
        for child in self.bodies:
            if child == link or not self._moving(child):
                continue
            if self.link_of[int(self.model.body_parentid[child])] == link:
                out += self._link_xml(child, link, depth + 1)
        out.append(f"{pad}</body>")
        return out

    def xml(self) -> str:
        lines = [f'<mujoco model="{self.side}_arm">',
                 "  <!-- generated by common/cell.py arm_mjcf() from the compiled cell; do not edit -->",
                 '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
                 "  <worldbody>"]
        lines += self._link_xml(-1, -1, 2)
        lines += ["  </worldbody>", "</mujoco>", ""]
        return "\n".join(lines)


def arm_mjcf(side: str, cell: str = "torso") -> str:
    """Path of an MJCF file holding one arm, for ``pinocchio.buildModelFromMJCF``.

    The file is generated (into a cache directory, keyed by a hash of the model sources) from
    the compiled cell of :func:`build_cell`, not copied: the arm's mount body placed at its world
    pose in the cell, the 7 hinges ``{side}_j1..7``, the FT body and the hand with its joints
    removed (hand bodies rigid at their zero configuration, masses kept).  Every body carries
    its compiled MuJoCo inertia explicitly; geoms are kept as non-colliding primitives.  Sites
    (``{side}_hand_frame``, ``{side}_ft_site``, ``{side}_flange``, ...) become Pinocchio
    ``OP_FRAME`` frames, so ``model.getFrameId(f"{side}_hand_frame")`` is the hand frame.

    Args:
        side: ``right`` | ``left``.
        cell: cell model name.
    """
    _check_side(side)
    path = _cache_dir() / f"{cell}_{side}_arm_{_sources_digest(cell)}.xml"
    if path.is_file():
        return str(path)
    model = build_cell(cell)
    xml = _ArmExport(model, side).xml()
    mujoco.MjModel.from_xml_string(xml)  # fail here, not in Pinocchio, if the export is broken
    # write-then-rename: several processes may generate the same file at once
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".xml")
    with os.fdopen(fd, "w") as f:
        f.write(xml)
    os.replace(tmp, path)
    return str(path)


# ------------------------------------------------------------------ devices


def _id(model: mujoco.MjModel, obj: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, obj, name)
    if i < 0:
        kind = obj.name.removeprefix("mjOBJ_").lower()
        raise ValueError(f"model has no {kind} named {name!r}")
    return int(i)


def _numeric(model: mujoco.MjModel, name: str, size: int | None = None) -> np.ndarray:
    i = _id(model, mujoco.mjtObj.mjOBJ_NUMERIC, name)
    adr, n = int(model.numeric_adr[i]), int(model.numeric_size[i])
    if size is not None and n != size:
        raise ValueError(f"custom numeric {name!r} has {n} values, expected {size}")
    return np.array(model.numeric_data[adr:adr + n], dtype=float)


def numeric(model: mujoco.MjModel, name: str) -> np.ndarray:
    """A custom numeric of the model (e.g. ``table_top``, ``head_rgbd_intrinsics``) as a float array."""
    return _numeric(model, name)


def _site_in_body(model: mujoco.MjModel, site: int) -> tuple[np.ndarray, np.ndarray]:
    return model.site_pos[site].copy(), model.site_quat[site].copy()


def _subtree_mass_com(model: mujoco.MjModel, root: int, frame_site: int) -> tuple[float, np.ndarray]:
    """Mass (kg) of body ``root``'s subtree and its centre of mass (3,) in ``frame_site``'s frame (m).

    Evaluated at the model's reference configuration ``qpos0``.
    """
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    bodies = [b for b in range(model.nbody) if _is_descendant(model, b, root)]
    masses = model.body_mass[bodies]
    com_w = (masses[:, None] * data.xipos[bodies]).sum(axis=0) / masses.sum()
    rot = data.site_xmat[frame_site].reshape(3, 3)
    return float(masses.sum()), rot.T @ (com_w - data.site_xpos[frame_site])


def _is_descendant(model: mujoco.MjModel, body: int, root: int) -> bool:
    while body > 0:
        if body == root:
            return True
        body = int(model.body_parentid[body])
    return root == 0


@dataclasses.dataclass(frozen=True)
class ArmDevice:
    """One PA-10 arm in an ``MjModel``: everything found by name, once.

    Attributes:
        side: ``right`` | ``left``.
        joint_names: (7,) ``{side}_j1`` .. ``{side}_j7``.
        joint_ids, qpos_adr, dof_adr: (7,) joint ids, qpos and dof addresses.
        actuator_names, actuator_ids: (7,) the position actuators ``{side}_a1..7``.
        q_min, q_max: (7,) joint limits, rad.
        vel_limits: (7,) joint velocity limits, rad/s (custom numeric ``{side}_vel_limits``).
        effort_limits: (7,) actuator force limits, N m.
        kp, kv: (7,) position-actuator stiffness (N m/rad) and damping (N m s/rad).  The actuator
            force is ``kp (ctrl - q) - kv qd``: at a constant joint speed ``qd`` it lags the
            reference by ``kv qd / kp`` unless the sim feeds ``kv qd_ref`` forward.
        home_q: (7,) initial configuration, rad (custom numeric ``{side}_home_q``).
        mount_body: id of ``{side}_mount`` (the arm's base, fixed to the torso).
        ft_body: id of ``{side}_ft_body``, the sensor body between flange and hand.
        ft_site: id of ``{side}_ft_site``, the sensor frame (on the flange face, z along the
            flange axis, away from the arm).
        ft_force_adr, ft_torque_adr: sensordata addresses of the 3 force / 3 torque values.
        hand_site: id of ``{side}_hand_frame`` (palm centre, z out of the palm).
        hand_site_name: ``{side}_hand_frame``.
        hand_parent_body: name of the body the hand frame site is fixed to.
        hand_in_parent_pos, hand_in_parent_quat: (3,) m and (4,) wxyz, placement of the hand
            frame in that body's frame (a constant: the hand frame rides on the palm).
        ft_in_parent_pos, ft_in_parent_quat: likewise for the FT sensor site in ``{side}_ft_body``.
        load_mass: kg, mass hanging on the sensor (sensor's tool side: the hand), at ``qpos0``.
        load_com: (3,) m, its centre of mass in the FT sensor frame, at ``qpos0``.

    FT sign convention (MuJoCo ``force``/``torque`` sensors on ``ft_site``): the readings are
    the wrench that the sensor's parent (the flange) exerts on the sensor's subtree (sensor body
    + hand + whatever the hand holds or touches), expressed in the sensor frame, torque about
    the sensor origin; equivalently minus the wrench the hand side exerts on the arm.  Static,
    hand hanging free: the force is the load's support, ``load_mass * 9.81`` N pointing *up* in
    the world (hand pointing down, so sensor z pointing down: ``force = (0, 0, -9.81 *
    load_mass)``).  Pushing the hand onto a surface along its +z (the surface pushing back along
    -z) adds a force along the sensor's +z.  The sensor's z is the hand frame's z (the flange axis).
    """
    side: str
    joint_names: tuple[str, ...]
    joint_ids: tuple[int, ...]
    qpos_adr: tuple[int, ...]
    dof_adr: tuple[int, ...]
    actuator_names: tuple[str, ...]
    actuator_ids: tuple[int, ...]
    q_min: np.ndarray
    q_max: np.ndarray
    vel_limits: np.ndarray
    effort_limits: np.ndarray
    kp: np.ndarray
    kv: np.ndarray
    home_q: np.ndarray
    mount_body: int
    ft_body: int
    ft_site: int
    ft_force_adr: int
    ft_torque_adr: int
    hand_site: int
    hand_site_name: str
    hand_parent_body: str
    hand_in_parent_pos: np.ndarray
    hand_in_parent_quat: np.ndarray
    ft_in_parent_pos: np.ndarray
    ft_in_parent_quat: np.ndarray
    load_mass: float
    load_com: np.ndarray


def _sensor_adr(model: mujoco.MjModel, name: str, kind: mujoco.mjtSensor, site: int) -> int:
    i = _id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
    if model.sensor_type[i] != kind or model.sensor_objid[i] != site:
        raise ValueError(f"sensor {name!r} is not a {kind.name} sensor on the expected site")
    return int(model.sensor_adr[i])


def arm_device(model: mujoco.MjModel, side: str) -> ArmDevice:
    """Find one arm in ``model`` by the naming convention (see :class:`ArmDevice`, incl. FT signs).

    Raises:
        ValueError: unknown side, or a name of the contract is missing (the error names it).
    """
    _check_side(side)
    J, A = mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_ACTUATOR
    jnames = tuple(f"{side}_j{k}" for k in range(1, N_ARM_JOINTS + 1))
    anames = tuple(f"{side}_a{k}" for k in range(1, N_ARM_JOINTS + 1))
    jids = tuple(_id(model, J, n) for n in jnames)
    aids = tuple(_id(model, A, n) for n in anames)
    for a, j in zip(aids, jids, strict=True):
        if model.actuator_trnid[a, 0] != j:
            raise ValueError(f"actuator {model.actuator(a).name!r} does not drive {model.joint(j).name!r}")
    ft_site = _id(model, mujoco.mjtObj.mjOBJ_SITE, f"{side}_ft_site")
    ft_body = _id(model, mujoco.mjtObj.mjOBJ_BODY, f"{side}_ft_body")
    hand_site = _id(model, mujoco.mjtObj.mjOBJ_SITE, f"{side}_hand_frame")
    hand_pos, hand_quat = _site_in_body(model, hand_site)
    ft_pos, ft_quat = _site_in_body(model, ft_site)
    # the sensor measures the subtree below ft_body's children plus ft_body itself
    load_mass, load_com = _subtree_mass_com(model, ft_body, ft_site)
    return ArmDevice(
        side=side, joint_names=jnames, joint_ids=jids,
        qpos_adr=tuple(int(model.jnt_qposadr[j]) for j in jids),
        dof_adr=tuple(int(model.jnt_dofadr[j]) for j in jids),
        actuator_names=anames, actuator_ids=aids,
        q_min=model.jnt_range[list(jids), 0].copy(), q_max=model.jnt_range[list(jids), 1].copy(),
        vel_limits=_numeric(model, f"{side}_vel_limits", N_ARM_JOINTS),
        effort_limits=np.array([model.jnt_actfrcrange[j, 1] for j in jids]),
        kp=model.actuator_gainprm[list(aids), 0].copy(), kv=-model.actuator_biasprm[list(aids), 2].copy(),
        home_q=_numeric(model, f"{side}_home_q", N_ARM_JOINTS),
        mount_body=_id(model, mujoco.mjtObj.mjOBJ_BODY, f"{side}_mount"),
        ft_body=ft_body, ft_site=ft_site,
        ft_force_adr=_sensor_adr(model, f"{side}_ft_force", mujoco.mjtSensor.mjSENS_FORCE, ft_site),
        ft_torque_adr=_sensor_adr(model, f"{side}_ft_torque", mujoco.mjtSensor.mjSENS_TORQUE, ft_site),
        hand_site=hand_site, hand_site_name=f"{side}_hand_frame",
        hand_parent_body=model.body(int(model.site_bodyid[hand_site])).name,
        hand_in_parent_pos=hand_pos, hand_in_parent_quat=hand_quat,
        ft_in_parent_pos=ft_pos, ft_in_parent_quat=ft_quat,
        load_mass=load_mass, load_com=load_com,
    )


@dataclasses.dataclass(frozen=True)
class TactilePad:
    """One fingertip tactile array.

    Attributes:
        name: the finger (``f1`` ...), also the pad's name.
        pad_site: id of ``{side}_{finger}_pad``, the pad frame (x along the finger toward the
            tip, z the outward normal of the pad).
        body: id of the body carrying the pad (the distal link).
        shape: (rows, cols); rows run along the finger from the distal joint toward the tip.
        site_ids: (rows*cols,) taxel site ids ``{side}_{finger}_tx_{row}_{col}``, row-major.
        sensor_adr: (rows*cols,) sensordata addresses of their ``touch`` sensors, row-major;
            each reads the normal force (N) of the contacts inside its box.
        positions: (rows*cols, 3) taxel centres in the pad frame, m.
        half_size: (3,) taxel box half sizes along the pad frame axes, m.
    """
    name: str
    pad_site: int
    body: int
    shape: tuple[int, int]
    site_ids: tuple[int, ...]
    sensor_adr: tuple[int, ...]
    positions: np.ndarray
    half_size: np.ndarray


@dataclasses.dataclass(frozen=True)
class Coupling:
    """A joint equality ``q_follower = offset + ratio * q_leader`` (rad)."""
    follower: str
    leader: str
    ratio: float
    offset: float


@dataclasses.dataclass(frozen=True)
class HandDevice:
    """One hand in an ``MjModel``: everything found by name, once.

    Attributes:
        side: ``right`` | ``left``.
        kind: ``barrett`` | ``sdh2``.
        joint_names: (n,) every hand joint ``{side}_hand_*``, model order.
        joint_ids, qpos_adr, dof_adr: (n,) ids and addresses.
        joint_range: (n, 2) joint limits, rad.
        actuator_names: (n_act,) ``{side}_hand_<joint>_act``.
        actuator_ids: (n_act,).
        actuator_joints: (n_act,) the joint each actuator drives.
        ctrl_range: (n_act, 2) position-reference range, rad.
        effort_limit: (n_act,) default force limit (``forcerange``), N m.
        kp, kv: (n_act,) position-actuator stiffness (N m/rad) and damping (N m s/rad).
        couplings: the joint equalities (Barrett: distal = proximal / 3 and F2 spread = F1
            spread; SDH2: F3 rotation = F1 rotation).
        fingers: finger names ``f1``, ``f2``, ``f3``.
        finger_bodies: (3,) ids of the ``{side}_{finger}`` bodies.
        pads: per finger, its :class:`TactilePad`, in ``fingers`` order.
        hand_site: id of ``{side}_hand_frame``.
        base_body: id of ``{side}_hand_base`` (fixed to the FT sensor body).
    """
    side: str
    kind: str
    joint_names: tuple[str, ...]
    joint_ids: tuple[int, ...]
    qpos_adr: tuple[int, ...]
    dof_adr: tuple[int, ...]
    joint_range: np.ndarray
    actuator_names: tuple[str, ...]
    actuator_ids: tuple[int, ...]
    actuator_joints: tuple[str, ...]
    ctrl_range: np.ndarray
    effort_limit: np.ndarray
    kp: np.ndarray
    kv: np.ndarray
    couplings: tuple[Coupling, ...]
    fingers: tuple[str, ...]
    finger_bodies: tuple[int, ...]
    pads: tuple[TactilePad, ...]
    hand_site: int
    base_body: int

    def pad(self, finger: str) -> TactilePad:
        """The pad of ``finger``; raises KeyError naming the fingers if unknown."""
        for p in self.pads:
            if p.name == finger:
                return p
        raise KeyError(f"hand {self.side} has no finger {finger!r} (fingers: {self.fingers})")


FINGERS = ("f1", "f2", "f3")


def _names(model: mujoco.MjModel, obj: mujoco.mjtObj, count: int) -> list[str]:
    return [mujoco.mj_id2name(model, obj, i) or "" for i in range(count)]


def _tactile_pad(model: mujoco.MjModel, side: str, finger: str) -> TactilePad:
    """Find ``{side}_{finger}_tx_{row}_{col}`` sites and their touch sensors; row-major."""
    prefix = f"{side}_{finger}_tx_"
    cells = []
    for i, name in enumerate(_names(model, mujoco.mjtObj.mjOBJ_SITE, model.nsite)):
        if name.startswith(prefix):
            try:
                row, col = (int(x) for x in name[len(prefix):].split("_"))
            except ValueError:
                raise ValueError(f"taxel site {name!r} is not named {prefix}<row>_<col>") from None
            cells.append((row, col, i))
    if not cells:
        raise ValueError(f"model has no taxel sites {prefix}<row>_<col>")
    cells.sort()
    rows, cols = 1 + max(c[0] for c in cells), 1 + max(c[1] for c in cells)
    if rows * cols != len(cells):
        raise ValueError(f"taxels {prefix}*: {len(cells)} sites do not fill a {rows} x {cols} grid")
    pad_site = _id(model, mujoco.mjtObj.mjOBJ_SITE, f"{side}_{finger}_pad")
    body = int(model.site_bodyid[pad_site])
    site_ids = tuple(c[2] for c in cells)
    sensor_of = {int(model.sensor_objid[s]): int(model.sensor_adr[s]) for s in range(model.nsensor)
                 if model.sensor_type[s] == mujoco.mjtSensor.mjSENS_TOUCH}
    missing = [model.site(s).name for s in site_ids if s not in sensor_of]
    if missing:
        raise ValueError(f"taxel sites without a touch sensor: {missing}")
    if any(int(model.site_bodyid[s]) != body for s in site_ids):
        raise ValueError(f"taxels {prefix}* are not all on the body of {side}_{finger}_pad")
    # pad frame and taxels share a body: their relative placement is a model constant
    pad_rot = np.zeros(9)
    mujoco.mju_quat2Mat(pad_rot, model.site_quat[pad_site])
    pad_rot = pad_rot.reshape(3, 3)
    positions = (model.site_pos[list(site_ids)] - model.site_pos[pad_site]) @ pad_rot
    tx_rot = np.zeros(9)
    mujoco.mju_quat2Mat(tx_rot, model.site_quat[site_ids[0]])
    half = np.abs(pad_rot.T @ tx_rot.reshape(3, 3)) @ model.site_size[site_ids[0]]
    return TactilePad(name=finger, pad_site=pad_site, body=body, shape=(rows, cols), site_ids=site_ids,
                      sensor_adr=tuple(sensor_of[s] for s in site_ids), positions=positions, half_size=half)


def _couplings(model: mujoco.MjModel, joint_ids: set[int]) -> tuple[Coupling, ...]:
    out = []
    for e in range(model.neq):
        if model.eq_type[e] != mujoco.mjtEq.mjEQ_JOINT or int(model.eq_obj1id[e]) not in joint_ids:
            continue
        coef = model.eq_data[e]
        out.append(Coupling(follower=model.joint(int(model.eq_obj1id[e])).name,
                            leader=model.joint(int(model.eq_obj2id[e])).name,
                            ratio=float(coef[1]), offset=float(coef[0])))
    return tuple(out)


def hand_device(model: mujoco.MjModel, side: str) -> HandDevice:
    """Find one hand in ``model`` by the naming convention (see :class:`HandDevice`).

    Raises:
        ValueError: unknown side, unknown hand kind, or a name of the contract is missing.
    """
    _check_side(side)
    J, A = mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_ACTUATOR
    prefix = f"{side}_hand_"
    jids = [i for i, n in enumerate(_names(model, J, model.njnt)) if n.startswith(prefix)]
    aids = [i for i, n in enumerate(_names(model, A, model.nu)) if n.startswith(prefix)]
    if not jids or not aids:
        raise ValueError(f"model has no hand joints/actuators named {prefix}*")
    kind = _hand_kind(model, side)
    act_joints = tuple(model.joint(int(model.actuator_trnid[a, 0])).name for a in aids)
    return HandDevice(
        side=side, kind=kind,
        joint_names=tuple(model.joint(j).name for j in jids), joint_ids=tuple(jids),
        qpos_adr=tuple(int(model.jnt_qposadr[j]) for j in jids),
        dof_adr=tuple(int(model.jnt_dofadr[j]) for j in jids),
        joint_range=model.jnt_range[jids].copy(),
        actuator_names=tuple(model.actuator(a).name for a in aids), actuator_ids=tuple(aids),
        actuator_joints=act_joints, ctrl_range=model.actuator_ctrlrange[aids].copy(),
        effort_limit=model.actuator_forcerange[aids, 1].copy(),
        kp=model.actuator_gainprm[aids, 0].copy(), kv=-model.actuator_biasprm[aids, 2].copy(),
        couplings=_couplings(model, set(jids)),
        fingers=FINGERS,
        finger_bodies=tuple(_id(model, mujoco.mjtObj.mjOBJ_BODY, f"{side}_{f}") for f in FINGERS),
        pads=tuple(_tactile_pad(model, side, f) for f in FINGERS),
        hand_site=_id(model, mujoco.mjtObj.mjOBJ_SITE, f"{side}_hand_frame"),
        base_body=_id(model, mujoco.mjtObj.mjOBJ_BODY, f"{side}_hand_base"),
    )


def _hand_kind(model: mujoco.MjModel, side: str) -> str:
    """``barrett`` if the hand has a spread joint, ``sdh2`` if a finger-rotation joint."""
    names = set(_names(model, mujoco.mjtObj.mjOBJ_JOINT, model.njnt))
    if f"{side}_hand_spread" in names:
        return "barrett"
    if f"{side}_hand_rot" in names:
        return "sdh2"
    raise ValueError(f"hand {side}: neither {side}_hand_spread nor {side}_hand_rot: unknown hand kind")
