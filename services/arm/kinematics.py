"""Kinematics of one PA-10 arm: forward kinematics, Jacobian, damped least squares, limits, hand load.

The model is Pinocchio's reading of ``common.cell.arm_mjcf(side)``: one arm from its mount to the hand,
in the cell's world frame (= the robot base frame), the hand rigid.  The same file, read by MuJoCo, gives
gravity; the joint velocity limits (custom numeric ``{side}_vel_limits``) and the hand's mass and centre
of mass below the force-torque sensor come from the full cell model (``common.cell.arm_device``).

Conventions: ``q`` and ``qd`` are (7,) arrays ordered ``{side}_j1 .. {side}_j7``; a twist is
``(vx, vy, vz, wx, wy, wz)`` of the hand frame origin, m/s and rad/s; rotations are (3, 3) matrices whose
columns are the frame's axes in the base frame.
"""

from __future__ import annotations

import dataclasses
import pathlib

import mujoco
import numpy as np
import pinocchio as pin

from common.geometry import clip, norm

N_JOINTS = 7
#: Joints inside this distance of a position limit may not move further into it (rad).
LIMIT_MARGIN_RAD = 0.03
#: Adaptive damping: no damping while the smallest singular value of J is above this (m/s per rad/s).
DLS_SINGULAR_THRESHOLD = 0.04
#: Adaptive damping: damping factor lambda reached at a singularity.
DLS_MAX_DAMPING = 0.04
#: Numerical slack on the limit bounds (rad/s): a velocity this close to its bound is not "clipped".
_BOUND_SLACK = 1e-9
#: Gain (1/m of hand path) of the null-space pull toward the rest posture: the least-squares solution of a
#: twist is not integrable, so a closed hand path leaves the redundant arm's elbow elsewhere (2.4 mrad per
#: 40 cm loop, measured; the far configurations of empty_box runs came from the IK's choices, see
#: services/executor/planning.py's REST_WEIGHT).  The pull is the gain times the hand's speed times the
#: posture error: drift comes with motion
#: only, so a hand held still (a zero twist) is not moved at all, and the pull rises and falls with the
#: primitives' ramped twists (a pull that started at once read 15 N on the wrist).
POSTURE_GAIN_PER_M = 3.0
#: A rotation of the hand counts as a path of this lever times its angle (m/rad).
POSTURE_LEVER_M = 0.1
#: The pull's largest joint speed, rad/s (a far rest posture is approached slowly, never jumped to).
POSTURE_MAX_RAD_S = 0.05


@dataclasses.dataclass(frozen=True)
class HandLoad:
    """What hangs below the wrist force-torque sensor.

    Attributes:
        mass_kg: total mass of the FT body and everything below it (kg).
        com_ft: (3,) centre of mass in the FT sensor site frame (m).
    """
    mass_kg: float
    com_ft: np.ndarray


@dataclasses.dataclass(frozen=True)
class ArmFrames:
    """Kinematic quantities of one configuration.

    Attributes:
        hand_pos: (3,) hand frame origin in the base frame (m).
        hand_rot: (3, 3) hand frame orientation in the base frame.
        ft_pos: (3,) FT sensor site origin in the base frame (m).
        ft_rot: (3, 3) FT sensor site orientation in the base frame.
        jacobian: (6, 7) geometric Jacobian of the hand frame origin, linear rows first, in the base frame.
    """
    hand_pos: np.ndarray
    hand_rot: np.ndarray
    ft_pos: np.ndarray
    ft_rot: np.ndarray
    jacobian: np.ndarray


@dataclasses.dataclass(frozen=True)
class LimitResult:
    """A joint velocity after limit enforcement.

    Attributes:
        qd: (7,) joint velocity that respects the limits (rad/s).
        limited: True if a position or velocity limit changed the request.
        joints: names of the joints whose position limit clipped the request.
        scale: factor (<= 1) applied to the whole vector for the velocity limits.
    """
    qd: np.ndarray
    limited: bool
    joints: tuple[str, ...] = ()
    scale: float = 1.0


def damped_pinv_solve(jac: np.ndarray, v: np.ndarray, damping: float | None = None) -> np.ndarray:
    """Damped least squares ``qd = J^T (J J^T + lambda^2 I)^-1 v``.

    Args:
        jac: (m, n) Jacobian.
        v: (m,) task velocity.
        damping: lambda; None chooses it from the smallest singular value of ``jac`` (zero far from a
            singularity, rising to ``DLS_MAX_DAMPING`` at one), so that tracking is exact where it can be.

    Returns:
        (n,) joint velocity.
    """
    return damped_pinv(jac, damping) @ v


def damped_pinv(jac: np.ndarray, damping: float | None = None) -> np.ndarray:
    """The damped pseudo-inverse ``J^T (J J^T + lambda^2 I)^-1`` (n, m) of ``jac`` (m, n); ``damping`` as in
    :func:`damped_pinv_solve`."""
    if damping is None:
        # fewer joints than task dimensions (joints held at limits): J J^T is singular, damp fully
        full_rank_possible = jac.size and jac.shape[1] >= jac.shape[0]
        sigma_min = np.linalg.svd(jac, compute_uv=False)[-1] if full_rank_possible else 0.0
        ratio = min(sigma_min / DLS_SINGULAR_THRESHOLD, 1.0)
        damping = DLS_MAX_DAMPING * np.sqrt(1.0 - ratio * ratio)
    jjt = jac @ jac.T + (damping * damping) * np.eye(jac.shape[0])
    return jac.T @ np.linalg.solve(jjt, np.eye(jac.shape[0]))


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two (3,) vectors (``np.cross`` costs ~20x more for this size)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _se3(pos: np.ndarray, xmat: np.ndarray) -> pin.SE3:
    return pin.SE3(np.asarray(xmat, dtype=float).reshape(3, 3).copy(), np.asarray(pos, dtype=float).copy())


def _mujoco_qpos0(model: pin.Model, mj: mujoco.MjModel) -> np.ndarray:
    """Pinocchio configuration of MuJoCo's ``qpos0`` (one-dof joints; others at Pinocchio's neutral)."""
    q0 = pin.neutral(model)
    for j in range(1, model.njoints):
        jid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, model.names[j])
        if jid >= 0 and model.nqs[j] == 1:
            q0[model.idx_qs[j]] = mj.qpos0[mj.jnt_qposadr[jid]]
    return q0


def _align_with_mujoco(model: pin.Model, mj: mujoco.MjModel) -> None:
    """Correct two things Pinocchio's MJCF reader gets wrong, in place, against MuJoCo's own reading.

    Pinocchio 4.1 puts the root body (the arm's mount) at the world origin, ignoring its pos/quat, and
    places a site of a body nested two fixed bodies below a joint relative to the wrong body.  The
    joints' relative placements and the inertias are right, so the mount pose is prepended to the
    first joints and every site frame is re-placed on its parent joint from MuJoCo's kinematics at
    ``qpos0``.
    """
    data = mujoco.MjData(mj)
    mujoco.mj_kinematics(mj, data)
    for j in range(1, model.njoints):
        if model.parents[j] != 0:
            continue
        jid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, model.names[j])
        body = int(mj.jnt_bodyid[jid])
        while mj.body_parentid[body] != 0:
            body = int(mj.body_parentid[body])
        model.jointPlacements[j] = _se3(data.xpos[body], data.xmat[body]) * model.jointPlacements[j]
    pdata = model.createData()
    pin.forwardKinematics(model, pdata, _mujoco_qpos0(model, mj))
    for frame in model.frames:
        sid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_SITE, frame.name)
        if frame.type != pin.FrameType.OP_FRAME or sid < 0:
            continue
        frame.placement = pdata.oMi[frame.parentJoint].actInv(_se3(data.site_xpos[sid], data.site_xmat[sid]))


def _arm_model(path: str, mj: mujoco.MjModel, joint_names: tuple[str, ...]) -> pin.Model:
    """Pinocchio model of the arm joints only: any other joint of the file is locked at ``qpos0``."""
    model = pin.buildModelFromMJCF(path)
    missing = [n for n in joint_names if not model.existJointName(n)]
    if missing:
        # Pinocchio reads only the first body of <worldbody>: the arm's mount must be that body.
        raise ValueError(f"{path}: Pinocchio found no joint(s) {missing}; is the arm's mount the first body "
                         f"of <worldbody>? (Pinocchio found {list(model.names)[1:]})")
    _align_with_mujoco(model, mj)
    others = [j for j in range(1, model.njoints) if model.names[j] not in joint_names]
    if not others:
        return model
    return pin.buildReducedModel(model, others, _mujoco_qpos0(model, mj))


class ArmKinematics:
    """Pinocchio model of one arm, with its limits and hand load.

    Use :meth:`from_cell` for the robot's arms.

    Args:
        side: ``"right"`` or ``"left"``.
        mjcf_path: an MJCF file whose first ``<worldbody>`` body is the arm's mount (as
            ``common.cell.arm_mjcf`` writes it); other joints than ``{side}_j1..7`` are locked at ``qpos0``.
        velocity_limit: (7,) joint velocity limits, rad/s; None reads the file's ``{side}_vel_limits``.
        hand_load: what hangs on the FT sensor; None computes it from the file's subtree of
            ``{side}_ft_body``.

    Raises:
        ValueError: the file lacks a joint, site or the velocity limits of the naming convention.
    """

    @classmethod
    def from_cell(cls, side: str, cell: str = "torso") -> ArmKinematics:
        """The arm ``side`` of the cell model ``models/<cell>.xml`` (limits from the full cell)."""
        from common.cell import arm_device, arm_mjcf, build_cell  # late: the cell is built on demand

        device = arm_device(build_cell(cell), side)
        load = HandLoad(mass_kg=float(device.load_mass), com_ft=np.array(device.load_com, dtype=float))
        kin = cls(side, arm_mjcf(side, cell), velocity_limit=device.vel_limits, hand_load=load)
        kin.cell = cell
        kin.rest_q = np.array(device.home_q, dtype=float)  # the sim's reset posture
        return kin

    def __init__(self, side: str, mjcf_path: str | pathlib.Path, velocity_limit=None,
                 hand_load: HandLoad | None = None):
        self.side = side
        self.cell = "torso"  # the cell model it is from (from_cell sets it; a collision model needs it)
        self.path = str(mjcf_path)
        mj = mujoco.MjModel.from_xml_path(self.path)
        self.joint_names = tuple(f"{side}_j{i}" for i in range(1, N_JOINTS + 1))
        self.model = _arm_model(self.path, mj, self.joint_names)
        self.data = self.model.createData()
        self._q_index = np.array([self._joint_q_index(n) for n in self.joint_names])
        self.hand_frame_id = self._frame_id(f"{side}_hand_frame")
        self.ft_frame_id = self._frame_id(f"{side}_ft_site")
        self.lower = np.array(self.model.lowerPositionLimit)[self._q_index]
        self.upper = np.array(self.model.upperPositionLimit)[self._q_index]
        if velocity_limit is None:
            self.velocity_limit = self._velocity_limits(mj)
        else:
            self.velocity_limit = np.array(velocity_limit, dtype=float)
            if self.velocity_limit.shape != (N_JOINTS,) or not np.all(self.velocity_limit > 0):
                raise ValueError(f"velocity_limit = {self.velocity_limit.tolist()}: expected {N_JOINTS} "
                                 f"positive values (rad/s)")
        self.gravity = np.array(mj.opt.gravity, dtype=float)
        self.hand_load = hand_load if hand_load is not None else self._hand_load(mj)
        #: (7,) rad the redundancy is pulled toward under a twist (None: no pull); from_cell: the model's home
        self.rest_q: np.ndarray | None = None

    # ------------------------------------------------------------ model reading

    def _joint_q_index(self, name: str) -> int:
        if not self.model.existJointName(name):
            raise ValueError(f"{self.path}: no joint {name!r}")
        return int(self.model.idx_qs[self.model.getJointId(name)])

    def _frame_id(self, name: str) -> int:
        if not self.model.existFrame(name):
            raise ValueError(f"{self.path}: no site {name!r}")
        return int(self.model.getFrameId(name))

    def _velocity_limits(self, mj: mujoco.MjModel) -> np.ndarray:
        name = f"{self.side}_vel_limits"
        nid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_NUMERIC, name)
        if nid < 0:
            raise ValueError(f"{self.path}: no custom numeric {name!r}")
        adr, size = mj.numeric_adr[nid], mj.numeric_size[nid]
        limits = np.array(mj.numeric_data[adr:adr + size], dtype=float)
        if limits.shape != (N_JOINTS,) or not np.all(limits > 0):
            raise ValueError(f"{self.path}: {name} = {limits.tolist()}, expected {N_JOINTS} positive values")
        return limits

    def _hand_load(self, mj: mujoco.MjModel) -> HandLoad:
        """Mass and centre of mass of the subtree the FT sensor carries (hand rigid, so any q will do)."""
        body = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, f"{self.side}_ft_body")
        site = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_SITE, f"{self.side}_ft_site")
        if body < 0 or site < 0:
            raise ValueError(f"{self.path}: no body {self.side}_ft_body or site {self.side}_ft_site")
        data = mujoco.MjData(mj)
        mujoco.mj_fwdPosition(mj, data)
        rot = data.site_xmat[site].reshape(3, 3)
        com_ft = rot.T @ (data.subtree_com[body] - data.site_xpos[site])
        return HandLoad(mass_kg=float(mj.body_subtreemass[body]), com_ft=com_ft)

    # ------------------------------------------------------------ kinematics

    def _pin_q(self, q: np.ndarray) -> np.ndarray:
        qp = np.zeros(self.model.nq)
        qp[self._q_index] = q
        return qp

    def frames(self, q) -> ArmFrames:
        """Hand and FT frames and the hand Jacobian at ``q`` (7,) rad."""
        q = np.asarray(q, dtype=float)
        qp = self._pin_q(q)
        pin.computeJointJacobians(self.model, self.data, qp)
        pin.updateFramePlacements(self.model, self.data)
        hand = self.data.oMf[self.hand_frame_id]
        ft = self.data.oMf[self.ft_frame_id]
        jac_pin = pin.getFrameJacobian(self.model, self.data, self.hand_frame_id, pin.LOCAL_WORLD_ALIGNED)
        jac = np.asarray(jac_pin)[:, self._q_index]
        return ArmFrames(hand_pos=np.array(hand.translation), hand_rot=np.array(hand.rotation),
                         ft_pos=np.array(ft.translation), ft_rot=np.array(ft.rotation), jacobian=jac)

    def hand_pose(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Hand frame (position (3,) m, rotation (3, 3)) in the base frame at ``q`` (7,) rad."""
        f = self.frames(q)
        return f.hand_pos, f.hand_rot

    def jacobian(self, q) -> np.ndarray:
        """(6, 7) Jacobian of the hand frame origin in the base frame (linear rows first)."""
        return self.frames(q).jacobian

    # ------------------------------------------------------------ velocity control

    def position_bounds(self, q, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Per-joint velocity bounds (lo, hi), (7,) rad/s each, from the position limits.

        A joint may move toward the edge of its margin at most as far as one period ``dt`` (s) takes it,
        and not at all further into the limit once inside the margin; it may always move away.
        """
        q = np.asarray(q, dtype=float)
        lo = np.minimum(0.0, (self.lower + LIMIT_MARGIN_RAD - q) / dt)
        hi = np.maximum(0.0, (self.upper - LIMIT_MARGIN_RAD - q) / dt)
        return lo, hi

    def _velocity_scale(self, qd: np.ndarray) -> float:
        ratio = float((np.abs(qd) / self.velocity_limit).max())
        return 1.0 / ratio if ratio > 1.0 else 1.0

    def _result(self, qd: np.ndarray, clipped: np.ndarray) -> LimitResult:
        scale = self._velocity_scale(qd)
        joints = tuple(n for n, c in zip(self.joint_names, clipped, strict=True) if c)
        return LimitResult(qd=qd * scale, limited=bool(joints) or scale < 1.0, joints=joints, scale=scale)

    def limit_joint_velocity(self, q, qd, dt: float) -> LimitResult:
        """Enforce position limits (clip per joint) then velocity limits (scale the whole vector).

        Args:
            q: (7,) current joint position, rad.
            qd: (7,) requested joint velocity, rad/s.
            dt: control period, s.
        """
        qd = np.asarray(qd, dtype=float)
        lo, hi = self.position_bounds(q, dt)
        clipped = (qd < lo - _BOUND_SLACK) | (qd > hi + _BOUND_SLACK)
        return self._result(clip(qd, lo, hi), clipped)

    def twist_to_joint_velocity(self, q, twist, dt: float, frame: str = "base",
                                frames: ArmFrames | None = None) -> LimitResult:
        """Joint velocity that moves the hand frame with ``twist``, within the joint limits.

        Damped least squares on the hand Jacobian, plus a pull toward :attr:`rest_q` in its null space
        (the elbow of the redundant arm would drift: the solution is not integrable).  A joint whose
        position bound would be crossed is
        held at that bound and the others are solved again for the rest of the twist, so the hand keeps
        the commanded direction as far as the remaining joints allow; the velocity limits then scale the
        whole vector, which keeps its direction.

        Args:
            q: (7,) joint position, rad.
            twist: (6,) hand twist (m/s, rad/s) in ``frame``.
            dt: control period, s.
            frame: ``"base"`` or ``"hand"`` (the twist's components along the current hand axes).
            frames: ``self.frames(q)`` if already computed.
        """
        f = frames if frames is not None else self.frames(q)
        v = np.asarray(twist, dtype=float)
        if frame == "hand":
            v = np.concatenate([f.hand_rot @ v[:3], f.hand_rot @ v[3:]])
        elif frame != "base":
            raise ValueError(f"twist frame {frame!r} is not 'base' or 'hand'")
        lo, hi = self.position_bounds(q, dt)
        fixed = np.zeros(N_JOINTS, dtype=bool)
        qd = np.zeros(N_JOINTS)
        posture = self._posture_pull(q, v)
        for _ in range(N_JOINTS):
            free = ~fixed
            rest = v - f.jacobian[:, fixed] @ qd[fixed]
            jac = f.jacobian[:, free]
            pinv = damped_pinv(jac)
            qd[free] = pinv @ rest
            if posture is not None:  # in the twist's null space: the hand's motion is unchanged
                qd[free] += (np.eye(int(free.sum())) - pinv @ jac) @ posture[free]
            over = free & ((qd < lo - _BOUND_SLACK) | (qd > hi + _BOUND_SLACK))
            if not over.any():
                break
            qd[over] = clip(qd[over], lo[over], hi[over])
            fixed |= over
        return self._result(clip(qd, lo, hi), fixed)

    def _posture_pull(self, q, twist: np.ndarray) -> np.ndarray | None:
        """(7,) rad/s toward :attr:`rest_q` while the hand moves with ``twist`` (6,) (base frame):
        :data:`POSTURE_GAIN_PER_M` x the hand's speed x the error, at most :data:`POSTURE_MAX_RAD_S`; None
        without a rest posture or a motion."""
        speed = norm(twist[:3]) + POSTURE_LEVER_M * norm(twist[3:])
        if self.rest_q is None or speed <= 0.0:
            return None
        pull = POSTURE_GAIN_PER_M * speed * (self.rest_q - np.asarray(q, dtype=float))
        top = float(np.abs(pull).max())
        return pull * (POSTURE_MAX_RAD_S / top) if top > POSTURE_MAX_RAD_S else pull

    # ------------------------------------------------------------ statics

    def hand_weight_wrench(self, frames: ArmFrames) -> tuple[np.ndarray, np.ndarray]:
        """The hand's weight as the sensor feels it: (force (3,) N, torque (3,) N m) in the FT site frame.

        Torque about the sensor origin; the force the hand's weight exerts on the sensor.
        """
        weight_base = self.hand_load.mass_kg * self.gravity
        weight_ft = frames.ft_rot.T @ weight_base
        return weight_ft, cross3(self.hand_load.com_ft, weight_ft)
