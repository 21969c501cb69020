"""Screw caps of the bottles (Fig. 3.17): turn against friction, rise with the thread, come free.

Every bottle file (``models/objects/bottle_<id>.xml``) builds the same mechanism; after
:func:`common.scenario.add_objects` the bottle is the body ``obj_<b>`` and the cap ``cap_<b>``
(``<b>`` = the instance name), every other name is prefixed ``<b>/``:

* a hidden body ``<b>/nut``, child of the bottle, with a hinge ``<b>/nut_hinge`` and a slide
  ``<b>/nut_slide`` along the neck axis (bottle +z).  The hinge's ``frictionloss`` is the torque
  the cap needs to turn; its lower limit 0 is the seated cap (it cannot be tightened further).
* the thread: a fixed tendon ``<b>/cap_thread`` of length ``slide - pitch / (2 pi) * hinge``
  held at 0 by the tendon equality ``<b>/cap_thread``;
* the visible cap, a *free* body ``cap_<b>``, welded to the nut by ``<b>/cap_weld``;
* a custom numeric ``<b>/cap_turns``: the turns after which the cap is free.

:class:`CapMechanism` is what the simulator calls after its physics steps: once a hinge angle passes
``turns * 2 pi`` the weld is switched off in ``data.eq_active`` and the cap is an ordinary free body
resting on the nut's thread crest (risen out of the neck with it), its skirt around the crest,
free to be lifted away.  The state lives in ``data`` only (``eq_active`` and the joints), so
``mujoco.mj_resetData`` screws every cap back on.

Unscrewing is a positive rotation about the bottle's +z axis (counter-clockwise seen from above).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from common.messages import CapTruth

CAP_PREFIX = "cap_"
BOTTLE_PREFIX = "obj_"
#: Part names inside a bottle file; in the cell they are ``<instance>/<part>``.
HINGE = "nut_hinge"
SLIDE = "nut_slide"
WELD = "cap_weld"
THREAD = "cap_thread"
TURNS = "cap_turns"


def part(instance: str, name: str) -> str:
    """Name of a part of object ``instance`` in the cell, ``<instance>/<name>``."""
    return f"{instance}/{name}"


@dataclass(frozen=True)
class Cap:
    """Indices and constants of one screw cap in a compiled model.

    Attributes:
        instance: bottle instance name ``<b>`` (bodies ``obj_<b>``, ``cap_<b>``).
        cap_body: body id of ``cap_<b>``.
        bottle_body: body id of ``obj_<b>``.
        cap_qpos: qpos address of the cap's freejoint (position, then quaternion).
        bottle_qpos: qpos address of the bottle's freejoint.
        hinge_qpos: qpos address of the nut hinge (rad).
        slide_qpos: qpos address of the nut slide (m).
        weld_eq: equality id of the cap-to-nut weld.
        turns: turns to free.
        pitch_m: thread pitch, m per turn.
        friction_nm: torque needed to turn the cap, N m (the hinge frictionloss).
        seat_pos: (3,) seated cap origin in the bottle frame, m.
    """

    instance: str
    cap_body: int
    bottle_body: int
    cap_qpos: int
    bottle_qpos: int
    hinge_qpos: int
    slide_qpos: int
    weld_eq: int
    turns: float
    pitch_m: float
    friction_nm: float
    seat_pos: tuple[float, float, float]

    @property
    def name(self) -> str:
        """Cap body name, ``cap_<b>`` (the name used in :class:`CapTruth`)."""
        return CAP_PREFIX + self.instance

    @property
    def free_angle_rad(self) -> float:
        """Hinge angle beyond which the cap is free, rad."""
        return self.turns * 2.0 * math.pi


def _id(model: mujoco.MjModel, obj: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, obj, name)
    if i < 0:
        raise ValueError(f"screw cap incomplete: no {obj.name[6:].lower()} named {name!r} in the model")
    return i


def _seat_pos(model: mujoco.MjModel, bottle: int, cap: int) -> tuple[float, float, float]:
    """Cap origin in the bottle frame at the reference configuration ``qpos0`` (the seated cap)."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    rel = data.xmat[bottle].reshape(3, 3).T @ (data.xpos[cap] - data.xpos[bottle])
    return tuple(float(v) for v in rel)


def _thread_pitch(model: mujoco.MjModel, tendon: int, hinge: int) -> float:
    """Pitch (m per turn) from the hinge's coefficient in the thread tendon (``-pitch / 2 pi``)."""
    adr, num = model.tendon_adr[tendon], model.tendon_num[tendon]
    for w in range(adr, adr + num):
        if model.wrap_type[w] == mujoco.mjtWrap.mjWRAP_JOINT and model.wrap_objid[w] == hinge:
            return -float(model.wrap_prm[w]) * 2.0 * math.pi
    return 0.0


def _free_qpos(model: mujoco.MjModel, body: int) -> int:
    """qpos address of a body's freejoint (its world pose: both bodies hang from the world)."""
    j = int(model.body_jntadr[body])
    if model.body_jntnum[body] != 1 or model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE \
            or model.body_parentid[body] != 0:
        name = model.body(body).name
        raise ValueError(f"screw cap incomplete: body {name!r} is not a free body of the world")
    return int(model.jnt_qposadr[j])


def _find_cap(model: mujoco.MjModel, instance: str) -> Cap:
    hinge = _id(model, mujoco.mjtObj.mjOBJ_JOINT, part(instance, HINGE))
    slide = _id(model, mujoco.mjtObj.mjOBJ_JOINT, part(instance, SLIDE))
    weld = _id(model, mujoco.mjtObj.mjOBJ_EQUALITY, part(instance, WELD))
    _id(model, mujoco.mjtObj.mjOBJ_EQUALITY, part(instance, THREAD))
    thread = _id(model, mujoco.mjtObj.mjOBJ_TENDON, part(instance, THREAD))
    turns_id = _id(model, mujoco.mjtObj.mjOBJ_NUMERIC, part(instance, TURNS))
    cap = _id(model, mujoco.mjtObj.mjOBJ_BODY, CAP_PREFIX + instance)
    bottle = _id(model, mujoco.mjtObj.mjOBJ_BODY, BOTTLE_PREFIX + instance)
    turns = float(model.numeric_data[model.numeric_adr[turns_id]])
    pitch = _thread_pitch(model, thread, hinge)
    if not (turns > 0 and pitch > 0):
        raise ValueError(f"screw cap {instance!r}: turns {turns} and pitch {pitch} m must be positive")
    return Cap(
        instance=instance, cap_body=cap, bottle_body=bottle,
        cap_qpos=_free_qpos(model, cap), bottle_qpos=_free_qpos(model, bottle),
        hinge_qpos=int(model.jnt_qposadr[hinge]), slide_qpos=int(model.jnt_qposadr[slide]),
        weld_eq=weld, turns=turns, pitch_m=pitch,
        friction_nm=float(model.dof_frictionloss[model.jnt_dofadr[hinge]]),
        seat_pos=_seat_pos(model, bottle, cap),
    )


def cap_instances(model: mujoco.MjModel) -> list[str]:
    """Instance names ``<b>`` of every bottle with a screw cap in ``model`` (by its ``<b>/cap_turns``)."""
    out = []
    for i in range(model.nnumeric):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_NUMERIC, i) or ""
        inst, _, tail = name.rpartition("/")
        if inst and tail == TURNS:
            out.append(inst)
    return out


class CapMechanism:
    """The screw caps of one compiled model; the simulator calls :meth:`step` after physics steps.

    Args:
        model: the compiled cell (any model; one without bottles has no caps).

    Raises:
        ValueError: a bottle's mechanism is incomplete (a joint, equality or body is missing).
    """

    def __init__(self, model: mujoco.MjModel):
        self.caps: tuple[Cap, ...] = tuple(_find_cap(model, b) for b in cap_instances(model))

    def cap(self, name: str) -> Cap:
        """The cap named ``cap_<b>`` or ``<b>``.

        Raises:
            ValueError: no such cap (the message lists the caps there are).
        """
        for c in self.caps:
            if name in (c.name, c.instance):
                return c
        raise ValueError(f"no screw cap {name!r}; caps: {[c.name for c in self.caps]}")

    def step(self, model: mujoco.MjModel, data: mujoco.MjData) -> tuple[str, ...]:
        """Free every cap unscrewed past its turns.

        Args:
            model: the model ``data`` belongs to (kept for symmetry with MuJoCo's API).
            data: the simulation state; ``data.eq_active`` is changed in place.

        Returns:
            Names ``cap_<b>`` of the caps freed by this call (each cap is reported once).
        """
        freed = []
        for c in self.caps:
            if data.eq_active[c.weld_eq] and data.qpos[c.hinge_qpos] >= c.free_angle_rad:
                data.eq_active[c.weld_eq] = 0
                freed.append(c.name)
        return tuple(freed)

    def is_free(self, data: mujoco.MjData, name: str) -> bool:
        """Whether cap ``name`` (``cap_<b>`` or ``<b>``) has come free."""
        return not data.eq_active[self.cap(name).weld_eq]

    def rise(self, data: mujoco.MjData, c: Cap) -> float:
        """How far cap ``c`` is above its seat along the bottle axis, m (also once it is free).

        From ``data.qpos`` (not ``xpos``, which ``mj_step`` leaves one step behind), so that it
        agrees with the hinge angle of the same state.
        """
        q = data.qpos
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, q[c.bottle_qpos + 3:c.bottle_qpos + 7])
        rel = rot.reshape(3, 3).T @ (q[c.cap_qpos:c.cap_qpos + 3] - q[c.bottle_qpos:c.bottle_qpos + 3])
        return float(rel[2] - c.seat_pos[2])

    def truth(self, data: mujoco.MjData) -> tuple[CapTruth, ...]:
        """Ground truth of every cap, from ``data.qpos`` and ``data.eq_active``."""
        return tuple(
            CapTruth(
                name=c.name,
                angle_rad=float(data.qpos[c.hinge_qpos]),
                turns_to_free=c.turns,
                free=bool(not data.eq_active[c.weld_eq]),
                rise_m=self.rise(data, c),
            )
            for c in self.caps
        )

