"""The world of one cell: the MuJoCo model and data, and the device I/O of the robot hardware.

:class:`World` plays the hardware the drivers talk to.  Each control period (``control_period_ns``,
default 2 ms) runs ``N = control_period_ns / timestep`` physics steps.  Arms take joint velocity
commands, integrated into the position actuators' references every physics step and clipped to the
joint range (so a velocity command behaves like the real PA-10's velocity servo on top of a stiff
position loop; the ctrl leads the reference by ``kv/kp * qd`` so that the actuator's damping does not
make the joint lag it); gravity and Coriolis forces of the arm joints are fed forward through
``qfrc_applied``.  Hands take position references and effort limits.  An arm whose last command is
older than 50 ms of sim time stops (the sim's own hardware safety).

The world finds its devices by the model contract's naming convention (``{side}_j1..7``,
``{side}_a1..7``, ``{side}_ft_force``, ``{side}_hand_<joint>[_act]``, ``{side}_<pad>_tx_<r>_<c>``), so
it runs the real torso as well as a small test fixture.

Time: ``stamp_ns`` counts physics steps since the world was created and keeps counting across
:meth:`World.reset`, so the cell's clock (``tick * period``) never goes back.
"""

from __future__ import annotations

import dataclasses
import math
import re

import mujoco
import numpy as np

from common.geometry import clip
from common.messages import (
    ArmHwCommand,
    ArmHwState,
    CapTruth,
    HandHwCommand,
    HandHwState,
    ObjectTruth,
    TruthState,
)

ARM_DOF = 7
SIDES = ("right", "left", "arm")  # every side a cell may have (common.cell.KNOWN_SIDES)
DEFAULT_PERIOD_NS = 2_000_000
#: Hardware safety of the sim: an arm whose last command is older than this (sim time) stops.
WATCHDOG_NS = 50_000_000
#: Free bodies that the truth reports: scenario objects and (once loose) bottle caps.
OBJECT_PREFIXES = ("obj_", "cap_")


class CommandError(ValueError):
    """A hardware command the world refuses (wrong side, wrong length, non-finite, out of range)."""


# ------------------------------------------------------------------ model lookups


def _id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    return mujoco.mj_name2id(model, kind, name)


def custom_numeric(model: mujoco.MjModel, name: str) -> np.ndarray | None:
    """Values of the ``<custom><numeric name=...>`` of the model, or None if absent.

    Returns:
        (size,) float64 copy.
    """
    i = _id(model, mujoco.mjtObj.mjOBJ_NUMERIC, name)
    if i < 0:
        return None
    adr, size = model.numeric_adr[i], model.numeric_size[i]
    return np.array(model.numeric_data[adr:adr + size], dtype=float)


def _names(model: mujoco.MjModel, kind: mujoco.mjtObj, count: int) -> list[str]:
    return [mujoco.mj_id2name(model, kind, i) or "" for i in range(count)]


def _index(ids: np.ndarray) -> np.ndarray | slice:
    """``ids`` (n,) int as a slice when they are consecutive (a slice reads and writes much faster)."""
    ids = np.asarray(ids, dtype=int)
    if len(ids) and np.array_equal(ids, np.arange(ids[0], ids[0] + len(ids))):
        return slice(int(ids[0]), int(ids[0]) + len(ids))
    return ids


class _ArmControls:
    """Every arm's position reference and velocity command as one vector, stepped at once.

    A physics step runs this at 1 kHz: per arm, with ``np.clip`` and index arrays, it took 111 us of the
    step's 540 (CPU, the torso's two arms on a loaded machine, Dec. 24); as one vector op, 27 us.

    Args:
        arms: the arms, in the order of the per-side views.
        timestep_s: the physics step, s.
    """

    def __init__(self, arms: tuple[ArmIO, ...], timestep_s: float):
        self.sides = tuple(a.side for a in arms)
        cat = (lambda f: np.concatenate([f(a) for a in arms])) if arms else (lambda f: np.zeros(0))
        self.act = _index(cat(lambda a: a.act_ids))
        self.dof = _index(cat(lambda a: a.dof_adr))
        self.q_min, self.q_max = cat(lambda a: a.q_min), cat(lambda a: a.q_max)
        self.kv_over_kp = cat(lambda a: a.kv_over_kp)
        self.home_q = cat(lambda a: a.home_q)
        self.dt = timestep_s
        self.q_ref = self.home_q.copy()
        self.qd = np.zeros_like(self.home_q)
        self._old = np.zeros_like(self.home_q)

    def home(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """References at home, velocities zero; per side, views (7,) of the reference and of the velocity."""
        self.q_ref[:] = self.home_q
        self.qd[:] = 0.0
        n = ARM_DOF
        return ({s: self.q_ref[i * n:(i + 1) * n] for i, s in enumerate(self.sides)},
                {s: self.qd[i * n:(i + 1) * n] for i, s in enumerate(self.sides)})

    def step(self, d: mujoco.MjData) -> None:
        """Integrate the velocities into the references (within the joint limits) and set the controls."""
        old, ref = self._old, self.q_ref
        old[:] = ref
        ref += self.qd * self.dt
        np.maximum(ref, self.q_min, out=ref)
        np.minimum(ref, self.q_max, out=ref)
        # A position actuator's damping (-kv qd) would make the joint lag the moving reference by
        # kv/kp * qd; leading the reference by that much turns it into a PD on (ref, qd_ref).
        d.ctrl[self.act] = ref + self.kv_over_kp * (ref - old) / self.dt
        d.qfrc_applied[self.dof] = d.qfrc_bias[self.dof]


@dataclasses.dataclass(frozen=True)
class ArmIO:
    """Indices of one arm in an MjModel.

    Attributes:
        side: ``right`` | ``left``.
        qpos_adr, dof_adr, act_ids: (7,) int arrays.
        q_min, q_max: (7,) joint range, rad.
        vel_limits: (7,) rad/s (``{side}_vel_limits``; infinite when the model has none).
        force_adr, torque_adr: sensordata addresses of the wrist FT sensor (3 values each).
        home_q: (7,) rad, the model's ``{side}_home_q`` (zeros when absent).
        kv_over_kp: (7,) s, damping over stiffness of each position actuator (0 without damping).
    """

    side: str
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    act_ids: np.ndarray
    q_min: np.ndarray
    q_max: np.ndarray
    vel_limits: np.ndarray
    force_adr: int
    torque_adr: int
    home_q: np.ndarray
    kv_over_kp: np.ndarray


@dataclasses.dataclass(frozen=True)
class PadIO:
    """One tactile pad: ``sensor_adr`` is the (rows * cols,) row-major sensordata addresses."""

    name: str
    shape: tuple[int, int]
    sensor_adr: np.ndarray


@dataclasses.dataclass(frozen=True)
class HandIO:
    """Indices of one hand in an MjModel.

    Attributes:
        joint_names: model names of the hand joints ``{side}_hand_<joint>``, model order.
        qpos_adr, dof_adr: (n,) int arrays of those joints.
        act_ids: (n_act,) the ``{side}_hand_*_act`` actuators, model order (the order of ``q_ref``).
        pads: the fingertip (and palm) tactile pads, model order of their first taxel.
    """

    side: str
    joint_names: tuple[str, ...]
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    act_ids: np.ndarray
    act_names: tuple[str, ...]
    pads: tuple[PadIO, ...]


def find_arm(model: mujoco.MjModel, side: str) -> ArmIO | None:
    """The arm ``side`` of the model, or None if the model has no ``{side}_j1``.

    Raises:
        ValueError: the arm is incomplete (a joint, actuator or FT sensor is missing).
    """
    if _id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{side}_j1") < 0:
        return None
    jids, aids = [], []
    for k in range(1, ARM_DOF + 1):
        j = _id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{side}_j{k}")
        a = _id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{side}_a{k}")
        if j < 0 or a < 0:
            raise ValueError(f"arm {side}: joint {side}_j{k} or actuator {side}_a{k} missing from the model")
        jids.append(j)
        aids.append(a)
    jids = np.array(jids)
    fs = _id(model, mujoco.mjtObj.mjOBJ_SENSOR, f"{side}_ft_force")
    ts = _id(model, mujoco.mjtObj.mjOBJ_SENSOR, f"{side}_ft_torque")
    if fs < 0 or ts < 0:
        raise ValueError(f"arm {side}: sensors {side}_ft_force / {side}_ft_torque missing from the model")
    limited = model.jnt_limited[jids].astype(bool)
    q_min = np.where(limited, model.jnt_range[jids, 0], -np.inf)
    q_max = np.where(limited, model.jnt_range[jids, 1], np.inf)
    vel = custom_numeric(model, f"{side}_vel_limits")
    vel = np.full(ARM_DOF, np.inf) if vel is None or vel.size != ARM_DOF else vel
    aids = np.array(aids)
    kp = model.actuator_gainprm[aids, 0]
    kv = -model.actuator_biasprm[aids, 2]
    kv_over_kp = np.where(kp > 0, kv / np.where(kp > 0, kp, 1.0), 0.0)
    home = custom_numeric(model, f"{side}_home_q")
    home = np.zeros(ARM_DOF) if home is None or home.size != ARM_DOF else home
    return ArmIO(side=side, qpos_adr=model.jnt_qposadr[jids].copy(), dof_adr=model.jnt_dofadr[jids].copy(),
                 act_ids=aids, q_min=q_min, q_max=q_max, vel_limits=vel,
                 force_adr=int(model.sensor_adr[fs]), torque_adr=int(model.sensor_adr[ts]),
                 home_q=np.clip(home, q_min, q_max), kv_over_kp=kv_over_kp)


def _find_pads(model: mujoco.MjModel, side: str) -> tuple[PadIO, ...]:
    pattern = re.compile(rf"^{side}_(\w+?)_tx_(\d+)_(\d+)$")
    cells: dict[str, dict[tuple[int, int], int]] = {}
    for i, name in enumerate(_names(model, mujoco.mjtObj.mjOBJ_SENSOR, model.nsensor)):
        match = pattern.match(name)
        if match and model.sensor_type[i] == mujoco.mjtSensor.mjSENS_TOUCH:
            pad, r, c = match.group(1), int(match.group(2)), int(match.group(3))
            cells.setdefault(pad, {})[(r, c)] = int(model.sensor_adr[i])
    pads = []
    for pad, grid in cells.items():
        rows = 1 + max(r for r, _ in grid)
        cols = 1 + max(c for _, c in grid)
        if len(grid) != rows * cols:
            raise ValueError(f"hand {side}: pad {pad} has {len(grid)} taxels, "
                             f"not a full {rows} x {cols} grid")
        adr = np.array([grid[(r, c)] for r in range(rows) for c in range(cols)])
        pads.append(PadIO(name=pad, shape=(rows, cols), sensor_adr=adr))
    return tuple(pads)


def find_hand(model: mujoco.MjModel, side: str) -> HandIO | None:
    """The hand ``side`` of the model (joints ``{side}_hand_*``), or None if it has none."""
    prefix = f"{side}_hand_"
    joints = _names(model, mujoco.mjtObj.mjOBJ_JOINT, model.njnt)
    jids = [i for i, n in enumerate(joints) if n.startswith(prefix)]
    if not jids:
        return None
    act_names = [n for n in _names(model, mujoco.mjtObj.mjOBJ_ACTUATOR, model.nu)
                 if n.startswith(prefix) and n.endswith("_act")]
    jids_a = np.array(jids)
    return HandIO(side=side,
                  joint_names=tuple(joints[j] for j in jids),
                  qpos_adr=model.jnt_qposadr[jids_a].copy(), dof_adr=model.jnt_dofadr[jids_a].copy(),
                  act_ids=np.array([_id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in act_names],
                                   dtype=int),
                  act_names=tuple(act_names), pads=_find_pads(model, side))


def object_bodies(model: mujoco.MjModel) -> list[tuple[str, int]]:
    """(body name, body id) of every free body of a scenario: objects ``obj_<b>`` and caps ``cap_<b>``."""
    found = []
    for b, name in enumerate(_names(model, mujoco.mjtObj.mjOBJ_BODY, model.nbody)):
        if not name.startswith(OBJECT_PREFIXES) or model.body_jntnum[b] < 1:
            continue
        if model.jnt_type[model.body_jntadr[b]] == mujoco.mjtJoint.mjJNT_FREE:
            found.append((name, b))
    return found


def camera_names(model: mujoco.MjModel) -> tuple[str, ...]:
    return tuple(n for n in _names(model, mujoco.mjtObj.mjOBJ_CAMERA, model.ncam) if n)


# ------------------------------------------------------------------ the world


def _ctrl_bounds(model: mujoco.MjModel, act_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) control bounds of actuators ``act_ids``, each (n,): their ctrlrange, or +-inf if unlimited."""
    limited = model.actuator_ctrllimited[act_ids].astype(bool)
    rng = model.actuator_ctrlrange[act_ids]
    return np.where(limited, rng[:, 0], -np.inf), np.where(limited, rng[:, 1], np.inf)


def _finite(values, what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if not all(map(math.isfinite, arr.tolist())):  # on a few floats: 20x cheaper than np.isfinite().all()
        raise CommandError(f"{what}: non-finite value in {list(values)}")
    return arr


class World:
    """The MjModel/MjData of one cell and its device I/O.

    Args:
        model: an explicit MjModel (tests); when None the model is built from ``cell`` and ``scenario``
            by :func:`services.sim.scenarios.build`.
        cell: cell model name or MJCF path, used when ``model`` is None.
        scenario: scenario name (``models/scenarios/<name>.yaml``, or ``empty``).
        seed: seed of the scenario's draw.
        control_period_ns: one tick, a whole multiple of the model's timestep.
        watchdog_ns: an arm with no command for this long (sim time) gets zero velocity.
    """

    def __init__(self, model: mujoco.MjModel | None = None, *, cell: str = "torso", scenario: str = "empty",
                 seed: int = 0, control_period_ns: int = DEFAULT_PERIOD_NS, watchdog_ns: int = WATCHDOG_NS):
        self.cell = cell if model is None else "explicit"
        self._explicit = model
        self.control_period_ns = int(control_period_ns)
        self.watchdog_ns = int(watchdog_ns)
        self._steps = 0
        self.tick = 0
        self._load(model, scenario, seed)

    # -------------------------------------------------- setup

    def _load(self, model: mujoco.MjModel | None, scenario: str, seed: int) -> None:
        from services.sim import scenarios  # the models' modules: not needed to import the world

        if model is None:
            model, scenario, caps = scenarios.build(self.cell, scenario, seed)
        else:
            caps = scenarios.make_caps(model)
        self.model = model
        self.data = mujoco.MjData(model)
        self.scenario = scenario
        self.seed = int(seed)
        self.caps = caps
        self.physics_dt_ns = int(round(model.opt.timestep * 1e9))
        if self.physics_dt_ns <= 0 or self.control_period_ns % self.physics_dt_ns:
            raise ValueError(f"control period {self.control_period_ns} ns is not a whole multiple of the "
                             f"model timestep {self.physics_dt_ns} ns")
        self.substeps = self.control_period_ns // self.physics_dt_ns
        self._arm_io = {s: a for s in SIDES if (a := find_arm(model, s)) is not None}
        self._hand_io = {s: h for s in SIDES if (h := find_hand(model, s)) is not None}
        self._hand_ctrl = {s: _ctrl_bounds(model, h.act_ids) for s, h in self._hand_io.items()}
        self._objects = object_bodies(model)
        self._default_forcerange = model.actuator_forcerange.copy()
        self._default_forcelimited = model.actuator_forcelimited.copy()
        self._use_step12 = model.opt.integrator != mujoco.mjtIntegrator.mjINT_RK4
        self._controls = _ArmControls(tuple(self._arm_io.values()), model.opt.timestep)
        self._go_home()

    def _go_home(self) -> None:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self._last_cmd_ns: dict[str, int] = {}
        self.watchdog_tripped: dict[str, bool] = {s: False for s in self._arm_io}
        # per side, views into the controls' arrays of every arm (one vector step for all, every physics step)
        self._q_ref, self._qd_cmd = self._controls.home()
        for arm in self._arm_io.values():
            d.qpos[arm.qpos_adr] = arm.home_q
            d.ctrl[arm.act_ids] = arm.home_q
        for hand in self._hand_io.values():
            # hold the hand where the model puts it: references at the current joint positions
            for aid in hand.act_ids:
                d.ctrl[aid] = self._actuator_q(aid, default=d.ctrl[aid])
        self._freed_caps: list[str] = []  # the caps' state lives in data: mj_resetData screws them back on
        # twice: the first gives qfrc_bias, so that the first state read is the held, static one
        mujoco.mj_forward(m, d)
        for arm in self._arm_io.values():
            d.qfrc_applied[arm.dof_adr] = d.qfrc_bias[arm.dof_adr]
        mujoco.mj_forward(m, d)

    def _actuator_q(self, aid: int, default: float) -> float:
        """Position of the joint an actuator drives (its ctrl to hold still), clipped to ctrlrange."""
        m = self.model
        if m.actuator_trntype[aid] != mujoco.mjtTrn.mjTRN_JOINT:
            return float(default)
        q = float(self.data.qpos[m.jnt_qposadr[m.actuator_trnid[aid, 0]]])
        if m.actuator_ctrllimited[aid]:
            q = float(np.clip(q, *m.actuator_ctrlrange[aid]))
        return q

    def reset(self, scenario: str | None = None, seed: int | None = None) -> None:
        """Rebuild the world (same cell; ``scenario`` / ``seed`` None keep the current ones); arms at home.

        With an explicit model the model is reused (its actuator limits restored) and only the data reset.

        Raises:
            ValueError: unknown scenario (the world is then unchanged), or a new scenario asked of an
                explicit model.
        """
        seed = self.seed if seed is None else int(seed)
        if self._explicit is not None:
            if scenario is not None and scenario != self.scenario:
                raise ValueError(f"a world on an explicit model cannot load scenario {scenario!r}")
            self.model.actuator_forcerange[:] = self._default_forcerange
            self.model.actuator_forcelimited[:] = self._default_forcelimited
            self.seed = seed
            self._go_home()
            return
        self._load(None, self.scenario if scenario is None else scenario, seed)

    # -------------------------------------------------- facts

    @property
    def arms(self) -> tuple[str, ...]:
        return tuple(self._arm_io)

    @property
    def hands(self) -> tuple[str, ...]:
        return tuple(self._hand_io)

    @property
    def cameras(self) -> tuple[str, ...]:
        return camera_names(self.model)

    def arm_io(self, side: str) -> ArmIO:
        try:
            return self._arm_io[side]
        except KeyError:
            raise CommandError(f"no arm {side!r} in this cell (arms: {list(self._arm_io)})") from None

    def hand_io(self, side: str) -> HandIO:
        try:
            return self._hand_io[side]
        except KeyError:
            raise CommandError(f"no hand {side!r} in this cell (hands: {list(self._hand_io)})") from None

    @property
    def stamp_ns(self) -> int:
        """Sim time in ns, monotonic across resets (physics steps times the timestep)."""
        return self._steps * self.physics_dt_ns

    # -------------------------------------------------- device states

    def arm_hw_state(self, side: str) -> ArmHwState:
        """Joints and the raw wrist FT reading of one arm.

        The FT reading is in the sensor site frame and is the load the hand exerts on the sensor: MuJoCo's
        force/torque sensors give the reaction the parent body applies to the sensor body, so both are
        negated (a hand at rest hanging down reads ``-m g`` along world z).
        """
        arm, d = self.arm_io(side), self.data
        f = -d.sensordata[arm.force_adr:arm.force_adr + 3]
        t = -d.sensordata[arm.torque_adr:arm.torque_adr + 3]
        return ArmHwState(stamp_ns=self.stamp_ns, tick=self.tick, side=side,
                          q=tuple(d.qpos[arm.qpos_adr].tolist()), qd=tuple(d.qvel[arm.dof_adr].tolist()),
                          force=tuple(f.tolist()), torque=tuple(t.tolist()))

    def hand_hw_state(self, side: str) -> HandHwState:
        """Joints, actuator efforts on the joints (qfrc_actuator, N m) and taxel pressures of one hand."""
        hand, d = self.hand_io(side), self.data
        return HandHwState(
            stamp_ns=self.stamp_ns, tick=self.tick, side=side, joint_names=hand.joint_names,
            q=tuple(d.qpos[hand.qpos_adr].tolist()), qd=tuple(d.qvel[hand.dof_adr].tolist()),
            effort=tuple(d.qfrc_actuator[hand.dof_adr].tolist()),
            pad_names=tuple(p.name for p in hand.pads), pad_shapes=tuple(p.shape for p in hand.pads),
            taxels=tuple(tuple(d.sensordata[p.sensor_adr].tolist()) for p in hand.pads))

    # -------------------------------------------------- commands

    def apply_arm(self, cmd: ArmHwCommand) -> bool:
        """Take an arm's joint velocity command, held until the next one (or the watchdog).

        Velocities beyond the arm's limits are clipped to them (as the servo amplifiers would).

        Returns:
            True if a velocity was clipped.

        Raises:
            CommandError: unknown side, not 7 values, or a non-finite value.
        """
        arm = self.arm_io(cmd.side)
        if len(cmd.qd) != ARM_DOF:
            raise CommandError(f"arm {cmd.side}: qd has {len(cmd.qd)} values, expected {ARM_DOF}")
        qd = _finite(cmd.qd, f"arm {cmd.side}: qd")
        clipped = clip(qd, -arm.vel_limits, arm.vel_limits)
        self._qd_cmd[cmd.side][:] = clipped
        self._last_cmd_ns[cmd.side] = self.stamp_ns
        self.watchdog_tripped[cmd.side] = False
        return bool((clipped != qd).any())

    def apply_hand(self, cmd: HandHwCommand) -> None:
        """Set a hand's position references and effort limits (0 = the model's default forcerange).

        Raises:
            CommandError: unknown side, wrong lengths, non-finite or negative effort.
        """
        hand, m = self.hand_io(cmd.side), self.model
        n = len(hand.act_ids)
        if len(cmd.q_ref) != n:
            raise CommandError(f"hand {cmd.side}: q_ref has {len(cmd.q_ref)} values, expected {n} "
                               f"({list(hand.act_names)})")
        if len(cmd.effort_limit) not in (0, n):
            raise CommandError(f"hand {cmd.side}: effort_limit has {len(cmd.effort_limit)} values, "
                               f"expected {n} or none")
        q_ref = _finite(cmd.q_ref, f"hand {cmd.side}: q_ref")
        effort = (_finite(cmd.effort_limit, f"hand {cmd.side}: effort_limit") if cmd.effort_limit
                  else np.zeros(n))
        if effort.size and min(effort.tolist()) < 0:
            raise CommandError(f"hand {cmd.side}: effort_limit must be >= 0, got {list(cmd.effort_limit)}")
        ids, (lo, hi) = hand.act_ids, self._hand_ctrl[cmd.side]
        self.data.ctrl[ids] = clip(q_ref, lo, hi)
        # an effort limit where one is given, the model's own elsewhere (indexing: np.where and
        # np.column_stack cost more than the rest of the command on a hand's few actuators)
        limit = effort > 0
        forcerange, forcelimited = self._default_forcerange[ids], self._default_forcelimited[ids]
        forcerange[limit, 0], forcerange[limit, 1] = -effort[limit], effort[limit]
        forcelimited[limit] = 1
        m.actuator_forcelimited[ids] = forcelimited
        m.actuator_forcerange[ids] = forcerange

    # -------------------------------------------------- stepping

    def _check_watchdog(self) -> None:
        """Zero the velocity of an arm whose last command is older than the watchdog."""
        now = self.stamp_ns
        for side, last in self._last_cmd_ns.items():
            if now - last > self.watchdog_ns and not self.watchdog_tripped[side]:
                self.watchdog_tripped[side] = True
                self._qd_cmd[side][:] = 0.0

    def _set_arm_controls(self) -> None:
        self._check_watchdog()
        self._controls.step(self.data)

    def physics_step(self) -> None:
        """One physics step: arm references and gravity feed-forward, then MuJoCo, then the caps."""
        m, d = self.model, self.data
        if self._use_step12:
            mujoco.mj_step1(m, d)  # positions and velocities: qfrc_bias of the current state
            self._set_arm_controls()
            mujoco.mj_step2(m, d)
        else:  # RK4 cannot be split: the feed-forward uses the previous step's bias
            self._set_arm_controls()
            mujoco.mj_step(m, d)
        if self.caps is not None:
            self._freed_caps.extend(self.caps.step(m, d))
        self._steps += 1

    def step_tick(self) -> None:
        """Run one control period (``substeps`` physics steps); sensors are then those of the new state."""
        for _ in range(self.substeps):
            self.physics_step()
        # sensors and derived quantities of the final state, not of the last step's start
        mujoco.mj_forward(self.model, self.data)
        self.tick += 1

    def arm_reference(self, side: str) -> np.ndarray:
        """The position reference the arm's velocity commands have integrated to, (7,) rad."""
        self.arm_io(side)
        return self._q_ref[side].copy()

    # -------------------------------------------------- truth

    def truth(self) -> TruthState:
        """Ground truth: every free object's pose and every cap's state."""
        d = self.data
        objects = tuple(ObjectTruth(name=name, pose=tuple(np.concatenate([d.xpos[b], d.xquat[b]]).tolist()))
                        for name, b in self._objects)
        return TruthState(stamp_ns=self.stamp_ns, objects=objects, caps=self._cap_truth())

    def _cap_truth(self) -> tuple[CapTruth, ...]:
        return () if self.caps is None else tuple(self.caps.truth(self.data))

    def pop_freed_caps(self) -> list[str]:
        """Names ``cap_<b>`` of the caps that came free since the last call."""
        freed, self._freed_caps = self._freed_caps, []
        return freed
