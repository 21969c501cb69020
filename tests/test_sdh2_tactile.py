"""The SDH2-like hand's proximal tactile pads: the model, what the sim publishes, and what the driver reads.

Like the real SDH2 (a tactile pad on every phalanx), each finger of ``models/sdh2.xml`` carries a 4 x 3
pad on its proximal link besides the fingertip's; the finger's taxel grid ``{side}_{finger}_tx_<row>_<col>``
runs rows 0-3 on the distal link and 4-7 on the proximal.  The sim publishes it as one 8 x 3 grid and the
driver's FingerState (``in_contact``, ``force_n``, ``centroid``) covers both phalanges.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from common.cell import build_cell, cell_spec, hand_device
from common.geometry import rot_to_quat
from common.messages import HandCommand, HandHwState
from services.executor.primitives.grasp import GraspParams, holding, lost_fingers
from services.hand.driver import HandDriver
from services.sim.world import find_hand
from tests.hand_sim import HandSim, run

SIDE = "left"  # the torso's SDH2
FACE_TOL_M = 1e-9  # taxel centres on the pad surface
TAXEL_MARGIN_MIN_M = 1e-3  # the taxel boxes reach this far past each edge of the face
TOUCH_SUM_REL_TOL = 0.05  # taxel sum vs the contact normal force on the link
TOUCH_MIN_N = 0.3  # a finger pressing the box presses at least this (the driver's contact threshold)
CENTROID_PLANE_TOL_M = 0.002  # the contact centroid lies on the box's pressed face
BOX_HALF_M = (0.008, 0.006, 0.005)  # the probe box: along the finger, across, thickness
BOX_CLOSURE = 0.3  # F1 meets the box at this closure (the box sits on its proximal pad there)
BOX_ROW = 1  # the proximal pad's row the box is centred on
CLOSE_TICKS = 1500  # 3 s: the squeeze settles on the box within about 1 s
FORCE_N = 3.0  # the squeeze F1 is told to press with
FORCE_REL_TOL = 0.20  # the force it reaches, relative


@pytest.fixture(scope="module")
def torso() -> mujoco.MjModel:
    return build_cell("torso")


def test_each_sdh2_finger_has_a_proximal_pad_tiling_its_proximal_link(torso):
    dev = hand_device(torso, SIDE)
    assert [p.name for p in dev.proximal_pads] == ["f1_prox", "f2_prox", "f3_prox"]
    for finger in dev.fingers:
        tip, prox = dev.finger_pads(finger)
        assert tip is dev.pad(finger) and prox.shape == (4, 3)
        prox_body = torso.body(f"{SIDE}_{finger}_prox").id
        assert prox.body == prox_body and tip.body != prox_body
        assert np.allclose(prox.positions[:, 2], 0.0, atol=FACE_TOL_M)  # on the pad surface
        rows, cols = prox.positions[:, 0].reshape(prox.shape), prox.positions[:, 1].reshape(prox.shape)
        assert np.all(np.diff(rows, axis=0) > 0) and np.all(np.diff(cols, axis=1) > 0)  # row-major
        # the boxes cover the link's inner face (pad frame x along the finger, y across) past its edges
        geom = torso.geom(f"{SIDE}_{finger}_prox_geom")
        pad_rot = np.zeros(9)
        mujoco.mju_quat2Mat(pad_rot, torso.site_quat[prox.pad_site])
        pad_rot = pad_rot.reshape(3, 3)
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        corners = torso.geom_pos[geom.id] + signs * torso.geom_size[geom.id]
        corners = (corners - torso.site_pos[prox.pad_site]) @ pad_rot
        face_lo, face_hi = corners.min(axis=0), corners.max(axis=0)
        lo, hi = prox.positions - prox.half_size, prox.positions + prox.half_size
        assert face_hi[2] == pytest.approx(0.0, abs=FACE_TOL_M)  # the pad frame is on the face
        assert np.all(lo.min(axis=0)[:2] <= face_lo[:2] - TAXEL_MARGIN_MIN_M)
        assert np.all(hi.max(axis=0)[:2] >= face_hi[:2] + TAXEL_MARGIN_MIN_M)
        # tiled without overlap: the footprints add up to their bounding rectangle
        area = np.prod((hi - lo)[:, :2], axis=1).sum()
        assert area == pytest.approx(np.prod((hi.max(axis=0) - lo.min(axis=0))[:2]), rel=1e-9)


def test_the_sim_publishes_each_sdh2_finger_as_one_grid_and_the_barrett_unchanged(torso):
    left, right = find_hand(torso, "left"), find_hand(torso, "right")
    dev = hand_device(torso, "left")
    for pad in left.pads:
        parts = dev.finger_pads(pad.name)
        assert pad.shape == (8, 3)
        assert pad.sensor_adr.tolist() == [a for p in parts for a in p.sensor_adr]  # tip rows, then proximal
    barrett = hand_device(torso, "right")
    assert barrett.proximal_pads == ()
    assert [(p.name, p.shape) for p in right.pads] == [(p.name, p.shape) for p in barrett.pads]


class GridSim(HandSim):
    """:class:`tests.hand_sim.HandSim` publishing the taxels as the sim does (:func:`find_hand`'s grids)."""

    def __init__(self, model: mujoco.MjModel):
        super().__init__(model)
        self.grids = {side: find_hand(model, side).pads for side in ("right", "left")}

    def hw_state(self, side: str) -> HandHwState:
        tip_only = super().hw_state(side)
        pads = self.grids[side]
        return HandHwState(
            stamp_ns=tip_only.stamp_ns, tick=tip_only.tick, side=side, joint_names=tip_only.joint_names,
            q=tip_only.q, qd=tip_only.qd, effort=tip_only.effort,
            pad_names=tuple(p.name for p in pads), pad_shapes=tuple(p.shape for p in pads),
            taxels=tuple(tuple(self.data.sensordata[p.sensor_adr].tolist()) for p in pads))


@pytest.fixture(scope="module")
def box_cell(torso) -> tuple[mujoco.MjModel, np.ndarray, np.ndarray]:
    """The cell with a fixed box on F1's proximal pad where it arrives at ``BOX_CLOSURE`` (hook preshape:
    F1 and F3 close, parallel; the thumb stays open).  Returns (model, box centre (3,), the pad normal (3,)
    at contact), world frame."""
    driver = HandDriver(torso, SIDE)
    data = mujoco.MjData(torso)
    sim = HandSim(torso)
    data.qpos[:] = sim.data.qpos  # the arms at home
    lay = driver.layout
    q = {j: 0.0 for j in lay.act_joints}
    for f in driver.kind.fingers:
        for a, v in zip(lay.finger_acts[f], lay.finger_open[f], strict=True):
            q[lay.act_joints[a]] = v
    for a, v in zip(lay.finger_acts["f1"], driver.kind.closing["f1"], strict=True):
        q[lay.act_joints[a]] = v.open_rad + BOX_CLOSURE * (v.closed_rad - v.open_rad)
    for j, v in q.items():
        data.qpos[torso.jnt_qposadr[torso.joint(j).id]] = v
    mujoco.mj_kinematics(torso, data)
    prox = hand_device(torso, SIDE).finger_pads("f1")[1]
    rot = data.site_xmat[prox.pad_site].reshape(3, 3).copy()
    on_row = prox.positions[BOX_ROW * prox.shape[1] + 1]  # the row's middle taxel
    centre = data.site_xpos[prox.pad_site] + rot @ (on_row + [0.0, 0.0, BOX_HALF_M[2]])
    spec = cell_spec("torso")
    body = spec.worldbody.add_body(name="probe_box", pos=centre.tolist(), quat=rot_to_quat(rot).tolist())
    body.add_geom(name="probe_box_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(BOX_HALF_M))
    return spec.compile(), centre, rot[:, 2]


def _squeeze_the_box(model: mujoco.MjModel, sim: HandSim) -> tuple[HandDriver, object]:
    driver = HandDriver(model, SIDE)
    assert driver.set_command(HandCommand(stamp_ns=0, tick=0, mode="preshape", preshape="hook",
                                          aperture=1.0, source="test")) is None
    run(sim, driver, 500)
    assert driver.set_command(HandCommand(stamp_ns=sim.stamp_ns, tick=sim.tick, mode="force", force_n=FORCE_N,
                                          source="test")) is None
    return driver, run(sim, driver, CLOSE_TICKS)


def _box_normal_force(model: mujoco.MjModel, data: mujoco.MjData, link: str) -> float:
    box, geom = model.geom("probe_box_geom").id, model.geom(link).id
    total, f = 0.0, np.zeros(6)
    for i, c in enumerate(data.contact[:data.ncon]):
        if {c.geom1, c.geom2} == {box, geom}:
            mujoco.mj_contactForce(model, data, i, f)
            total += f[0]
    return total


def test_a_proximal_link_pressing_reads_on_the_fingers_state(box_cell):
    model, centre, normal = box_cell
    sim = GridSim(model)
    driver, state = _squeeze_the_box(model, sim)
    f1 = next(f for f in state.fingers if f.name == "f1")
    assert f1.shape == (8, 3) and f1.in_contact and f1.blocked, f1
    taxels = np.array(f1.taxels).reshape(f1.shape)
    assert taxels[:4].sum() == 0.0  # the fingertip pad touches nothing
    assert f1.force_n == pytest.approx(taxels[4:].sum())
    assert f1.force_n == pytest.approx(FORCE_N, rel=FORCE_REL_TOL)  # the force loop regulates it
    assert f1.force_n == pytest.approx(_box_normal_force(model, sim.data, f"{SIDE}_f1_prox_geom"),
                                       rel=TOUCH_SUM_REL_TOL)
    origin = sim.data.site_xpos[driver.layout.hand_site]
    rot = sim.data.site_xmat[driver.layout.hand_site].reshape(3, 3)
    world = origin + rot @ np.array(f1.centroid)
    # on the box's pressed face, within one taxel row of the row it was put on
    assert abs(float((world - centre) @ normal) + BOX_HALF_M[2]) < CENTROID_PLANE_TOL_M
    pitch = 2 * hand_device(model, SIDE).finger_pads("f1")[1].half_size[0]
    assert float(np.linalg.norm((world - centre) - ((world - centre) @ normal) * normal)) < pitch
    others = [f for f in state.fingers if f.name != "f1"]
    assert not any(f.in_contact for f in others), others


def test_a_fingertip_only_state_is_read_as_the_fingertip_pad(box_cell):
    """A source publishing the fingertip rows only (``tests.hand_sim``): the driver reads those; the proximal
    press is then unseen."""
    model = box_cell[0]
    sim = HandSim(model)
    _, state = _squeeze_the_box(model, sim)
    f1 = next(f for f in state.fingers if f.name == "f1")
    assert f1.shape == (4, 3) and not f1.in_contact and f1.force_n == 0.0
    assert _box_normal_force(model, sim.data, f"{SIDE}_f1_prox_geom") > TOUCH_MIN_N  # it did press


def test_a_grid_of_another_size_is_refused_naming_the_counts(torso):
    sim = GridSim(torso)
    driver = HandDriver(torso, SIDE)
    good = sim.hw_state(SIDE)
    bad = dataclasses.replace(good, pad_shapes=((2, 3), *good.pad_shapes[1:]),
                              taxels=((0.0,) * 6, *good.taxels[1:]))
    with pytest.raises(ValueError, match="6 taxels, the model's finger f1 has 24 \\(fingertip 12\\)"):
        driver.on_hw_state(bad)
    driver.on_hw_state(good)  # unharmed


def test_an_sdh2_pinch_closed_on_nothing_is_not_judged_holding(torso):
    """F1 and F3 of the pinch meet and press each other (every pad reads it): the grasp's judgement must
    see through that (``EMPTY_CLOSE_OF_PRESHAPE``)."""
    sim, driver = GridSim(torso), HandDriver(torso, SIDE)
    assert driver.set_command(HandCommand(stamp_ns=0, tick=0, mode="preshape", preshape="pinch", aperture=1.0,
                                          source="test")) is None
    run(sim, driver, 1000)
    assert driver.set_command(HandCommand(stamp_ns=sim.stamp_ns, tick=sim.tick, mode="force", force_n=FORCE_N,
                                          source="test")) is None
    state = run(sim, driver, CLOSE_TICKS)
    pinching = [f for f in state.fingers if f.name in ("f1", "f3")]
    assert all(f.in_contact for f in pinching), pinching  # on each other
    assert not holding(state, GraspParams().finger_lost_margin, GraspParams().min_contacts)
    assert lost_fingers(state, GraspParams().finger_lost_margin) == ["f1", "f3"]
