"""The hand driver's logic against the real torso model, the sim played by :mod:`tests.hand_sim`."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from common.cell import arm_device, build_cell, cell_spec, hand_device
from common.messages import HandCommand, HandHwState
from services.hand import hands
from services.hand.driver import HandDriver
from tests.hand_sim import HandSim, run

JOINT_TOL_RAD = 0.02  # a preshape / position target reached
APERTURE_TOL = 0.03  # measured aperture vs commanded (dimensionless 0..1)
DIRECTION_TOL = 0.05  # cosine between fingers' closing directions vs the preshape's geometry
CENTROID_TOL_M = 0.005  # contact centroid to the cylinder's surface
FORCE_REL_TOL = 0.20  # fingertip force vs force_n
PEAK_OVERSHOOT = 0.30  # largest transient fingertip force above force_n, relative
STILL_CLOSURE = 0.003  # closure change over 0.1 s below which a finger has stopped
#: cylinder fixture: preshape per hand whose grasping pads all face a common axis in our models
CYL_PRESHAPE = {"right": "pinch", "left": "spherical"}
CYL_CLOSE_BY_M = 0.025  # the cylinder's surface this far inside the open pads: the fingers must close
CYL_CLEAR_M = 0.005  # clearance to a finger the preshape does not use
CYL_HALF_LENGTH_M = 0.015  # short: its rim meets the pads inside the taxel grid
TICK_S = 0.002
PRESHAPE_TICKS = 1000  # 2 s: the models' spread servos settle in about 1.5 s
SETTLE_TICKS = 100  # 0.2 s: fingers stopped on the palm come to rest (they stop in about 0.07 s)


@pytest.fixture(scope="module")
def torso() -> mujoco.MjModel:
    return build_cell("torso")


def _hand_frame_at_home(model: mujoco.MjModel, side: str) -> tuple[np.ndarray, np.ndarray]:
    """(3,) position, m, and (3, 3) rotation of the hand frame with the arm at home."""
    data = mujoco.MjData(model)
    arm = arm_device(model, side)
    data.qpos[list(arm.qpos_adr)] = arm.home_q
    mujoco.mj_kinematics(model, data)
    site = arm.hand_site
    return data.site_xpos[site].copy(), data.site_xmat[site].reshape(3, 3).copy()


def _open_pads(model: mujoco.MjModel, side: str, preshape: str) -> dict[str, np.ndarray]:
    """Hand-frame (3,) pad-site positions with the hand settled in ``preshape`` at aperture 1."""
    sim, driver = HandSim(model), HandDriver(model, side)
    _accept(driver, HandCommand(stamp_ns=0, tick=0, mode="preshape", preshape=preshape, aperture=1.0))
    run(sim, driver, PRESHAPE_TICKS)
    dev = hand_device(model, side)
    origin = sim.data.site_xpos[dev.hand_site]
    rot = sim.data.site_xmat[dev.hand_site].reshape(3, 3)
    return {f: (sim.data.site_xpos[dev.pad(f).pad_site] - origin) @ rot for f in dev.fingers}


@pytest.fixture(scope="module")
def cylinder_cell(torso) -> dict:
    """The cell with a fixed cylinder between each hand's grasping fingers, axis along the palm normal.

    Its axis goes through the middle of the grasping pads (open, in ``CYL_PRESHAPE``), at their
    depth; its radius leaves ``CYL_CLOSE_BY_M`` to close and clears the unused fingers.
    Returns per side ``(model, centre (3,), axis (3,), radius)``, world frame, m.
    """
    spec = cell_spec("torso")
    placed = {}
    for side, preshape in CYL_PRESHAPE.items():
        active = HandDriver(torso, side).kind.preshapes[preshape].active
        pads = _open_pads(torso, side, preshape)
        mid = np.mean([pads[f] for f in active], axis=0)
        dist = {f: float(np.linalg.norm((pads[f] - mid)[:2])) for f in pads}
        radius = min(min(dist[f] for f in active) - CYL_CLOSE_BY_M,
                     min((dist[f] - CYL_CLEAR_M for f in pads if f not in active), default=np.inf))
        origin, rot = _hand_frame_at_home(torso, side)
        centre, axis = origin + rot @ mid, rot[:, 2]
        quat = np.zeros(4)
        mujoco.mju_quatZ2Vec(quat, axis)
        body = spec.worldbody.add_body(name=f"test_cylinder_{side}", pos=centre.tolist(), quat=quat.tolist())
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[radius, CYL_HALF_LENGTH_M, 0])
        placed[side] = (centre, axis, radius)
    model = spec.compile()
    return {side: (model, *placed[side]) for side in placed}


def _cmd(sim: HandSim, mode: str, **kw) -> HandCommand:
    return HandCommand(stamp_ns=sim.stamp_ns, tick=sim.tick, mode=mode, source="test", **kw)


def _accept(driver: HandDriver, cmd: HandCommand) -> None:
    ev = driver.set_command(cmd)
    assert ev is None, ev


def _act_q(state, layout) -> np.ndarray:
    return np.array([state.q[state.joint_names.index(j)] for j in layout.act_joints])


def _closing_direction(data: mujoco.MjData, model: mujoco.MjModel, side: str, finger: str) -> np.ndarray:
    """Unit outward normal of a finger's pad in the hand frame, projected onto the palm plane."""
    pad = hand_device(model, side).pad(finger).pad_site
    hand = hand_device(model, side).hand_site
    normal = data.site_xmat[hand].reshape(3, 3).T @ data.site_xmat[pad].reshape(3, 3)[:, 2]
    normal[2] = 0.0
    return normal / np.linalg.norm(normal)


def _distance_to_cylinder(p: np.ndarray, centre: np.ndarray, axis: np.ndarray, radius: float) -> float:
    """Distance (m) from a point to the surface of the finite cylinder of the fixture."""
    v = p - centre
    along = float(np.dot(v, axis))
    radial = float(np.linalg.norm(v - along * axis))
    dr, dz = radial - radius, abs(along) - CYL_HALF_LENGTH_M
    if dr > 0 and dz > 0:
        return math.hypot(dr, dz)
    if dr > 0 or dz > 0:
        return max(dr, dz)
    return -max(dr, dz)  # inside: distance to the nearer face


# ------------------------------------------------------------------ binding


@pytest.mark.parametrize("side", ["right", "left"])
def test_layout_follows_the_model_and_the_sim_order(torso, side):
    layout = hands.bind(torso, side)
    dev = hand_device(torso, side)
    assert layout.kind.name == dev.kind == hands.KIND_OF_SIDE[side]
    assert layout.act_names == dev.actuator_names  # the order of HandHwCommand.q_ref
    world = pytest.importorskip("services.sim.world")
    assert layout.act_names == world.find_hand(torso, side).act_names
    for finger in layout.kind.fingers:
        closed = layout.finger_closed[finger]
        lo, hi = layout.act_range[list(layout.finger_acts[finger])].T
        assert np.all(closed > layout.finger_open[finger]) and np.all(lo <= closed) and np.all(closed <= hi)


def test_unknown_side_is_refused(torso):
    with pytest.raises(ValueError, match="side 'middle'"):
        HandDriver(torso, "middle")


# ------------------------------------------------------------------ preshapes


#: per preshape, an aperture the fingers reach without touching each other in our (small-palmed) models
PRESHAPE_APERTURE = {"cylindrical": 0.6, "hook": 0.5, "spherical": 1.0, "pinch": 1.0}


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("name", hands.PRESHAPES)
def test_each_preshape_reaches_its_joint_targets(torso, side, name):
    sim, driver = HandSim(torso), HandDriver(torso, side)
    shape = driver.kind.preshapes[name]
    aperture = PRESHAPE_APERTURE[name]
    _accept(driver, _cmd(sim, "preshape", preshape=name, aperture=aperture))
    state = run(sim, driver, PRESHAPE_TICKS)
    layout = driver.layout
    q = _act_q(state, layout)
    assert abs(q[layout.spread_act] - shape.spread_rad) < JOINT_TOL_RAD
    for finger in layout.kind.fingers:
        closure = 1.0 - aperture if finger in shape.active else 0.0
        want = hands.closure_to_q(layout, finger, closure)
        np.testing.assert_allclose(q[list(layout.finger_acts[finger])], want, atol=JOINT_TOL_RAD)
    assert state.preshape == name and state.mode == "preshape"
    assert abs(state.aperture - aperture) < APERTURE_TOL
    assert not any(f.blocked or f.in_contact for f in state.fingers)


@pytest.mark.parametrize("side", ["right", "left"])
def test_preshape_geometry_matches_the_manuals(torso, side):
    """Cylindrical: the pair opposes the third finger; spherical: 120 deg apart; pinch: the pair opposed."""
    sim, driver = HandSim(torso), HandDriver(torso, side)
    pair = driver.kind.preshapes["pinch"].active
    third = next(f for f in driver.kind.fingers if f not in pair)
    for name in ("cylindrical", "spherical", "pinch"):
        _accept(driver, _cmd(sim, "preshape", preshape=name, aperture=1.0))
        run(sim, driver, PRESHAPE_TICKS)
        d = {f: _closing_direction(sim.data, torso, side, f) for f in driver.kind.fingers}
        a, b = pair
        if name == "cylindrical":
            assert np.dot(d[a], d[b]) > 1 - DIRECTION_TOL
            assert np.dot(d[a], d[third]) < -1 + DIRECTION_TOL
        elif name == "spherical":
            for x, y in ((a, b), (a, third), (b, third)):
                assert abs(np.dot(d[x], d[y]) + 0.5) < DIRECTION_TOL, (name, x, y)
        else:
            assert np.dot(d[a], d[b]) < -1 + DIRECTION_TOL


# ------------------------------------------------------------------ close and force on a cylinder


@pytest.mark.parametrize("side", ["right", "left"])
def test_close_stops_every_finger_at_contact_on_a_cylinder(cylinder_cell, side):
    model, centre, axis, radius = cylinder_cell[side]
    sim, driver = HandSim(model), HandDriver(model, side)
    _accept(driver, _cmd(sim, "preshape", preshape=CYL_PRESHAPE[side], aperture=1.0))
    run(sim, driver, PRESHAPE_TICKS)
    _accept(driver, _cmd(sim, "close"))
    events = []

    def done(_state):
        events.extend(driver.pop_events())
        return any(e.kind == "close_done" for e in events)

    run(sim, driver, 1500, until=done)
    assert [e.kind for e in events] == ["close_done"], events
    before = {f.name: f.closure for f in driver.fingers.values()}
    state = run(sim, driver, 50)  # 0.1 s later: still where they stopped
    origin = sim.data.site_xpos[driver.layout.hand_site]
    rot = sim.data.site_xmat[driver.layout.hand_site].reshape(3, 3)
    active = driver.preshape.active
    for f in state.fingers:
        if f.name not in active:  # a finger the preshape does not use stays open and free
            assert not f.in_contact and driver.fingers[f.name].closure < 0.02
            continue
        assert f.in_contact and f.blocked, f
        assert driver.fingers[f.name].closure > 0.05  # it did close onto the cylinder
        assert abs(driver.fingers[f.name].closure - before[f.name]) < STILL_CLOSURE
        world = origin + rot @ np.array(f.centroid)
        assert abs(_distance_to_cylinder(world, centre, axis, radius)) < CENTROID_TOL_M, (f.name, f.centroid)
        assert 0 < f.force_n < 5.0  # a touch, not a squeeze


@pytest.mark.parametrize("side", ["right", "left"])
def test_force_squeezes_until_each_fingertip_presses_force_n(cylinder_cell, side):
    model = cylinder_cell[side][0]
    sim, driver = HandSim(model), HandDriver(model, side)
    _accept(driver, _cmd(sim, "preshape", preshape=CYL_PRESHAPE[side], aperture=1.0))
    run(sim, driver, PRESHAPE_TICKS)
    force_n = 5.0
    _accept(driver, _cmd(sim, "force", force_n=force_n))
    peak = [0.0]
    state = run(sim, driver, 1000, until=lambda s: peak.append(max(f.force_n for f in s.fingers)) and False)
    grasping = [f for f in state.fingers if f.name in driver.preshape.active]
    for f in grasping:
        assert abs(f.force_n - force_n) < FORCE_REL_TOL * force_n, f
        assert f.in_contact and f.blocked
    assert max(peak) < (1 + PEAK_OVERSHOOT) * force_n  # the impact does not squeeze harder than asked
    assert any(e.kind == "force_reached" for e in driver.pop_events())
    # a larger force: the reference goes further into the object
    r_before = {n: f.r for n, f in driver.fingers.items()}
    _accept(driver, _cmd(sim, "force", force_n=2 * force_n))
    state = run(sim, driver, 1000)
    for f in state.fingers:
        if f.name in driver.preshape.active:
            assert abs(f.force_n - 2 * force_n) < FORCE_REL_TOL * 2 * force_n, f
            assert driver.fingers[f.name].r > r_before[f.name]


def test_close_in_the_air_stops_blocked_at_the_fingers_limit(torso):
    sim, driver = HandSim(torso), HandDriver(torso, "right")
    _accept(driver, _cmd(sim, "preshape", preshape="hook", aperture=1.0))
    run(sim, driver, 200)
    _accept(driver, _cmd(sim, "close"))
    events = []
    dev = hand_device(torso, "right")
    touched_palm = set()

    def watch(_state) -> bool:
        touching = [{int(torso.geom_bodyid[c.geom1]), int(torso.geom_bodyid[c.geom2])}
                    for c in sim.data.contact[:sim.data.ncon]]
        touched_palm.update(pad.name for pad in dev.pads if {pad.body, dev.base_body} in touching)
        events.extend(driver.pop_events())
        return bool(events)

    run(sim, driver, 2500, until=watch)
    # a fingertip folding onto the palm hits it (its pad reads the impact) and stops, then rests
    state = run(sim, driver, SETTLE_TICKS, until=lambda s: watch(s) and False)
    assert [e.kind for e in events] == ["close_done"]
    by_name = {f.name: f for f in state.fingers}
    for name in driver.preshape.active:
        assert by_name[name].blocked and not by_name[name].in_contact
        # what stopped it: its joint limit, or its fingertip folded onto the palm
        assert driver.fingers[name].closure > 0.98 or name in touched_palm, name
        assert driver.fingers[name].closure > 0.5
    assert driver.fingers["f3"].closure < 0.05  # the hook leaves F3 open


# ------------------------------------------------------------------ position and velocity


def test_position_targets_each_finger(torso):
    sim, driver = HandSim(torso), HandDriver(torso, "left")
    targets = (0.2, 0.5, 0.8)
    _accept(driver, _cmd(sim, "position", targets=targets))
    state = run(sim, driver, PRESHAPE_TICKS)
    q = _act_q(state, driver.layout)
    for finger, t in zip(driver.kind.fingers, targets, strict=True):
        want = hands.closure_to_q(driver.layout, finger, t)
        np.testing.assert_allclose(q[list(driver.layout.finger_acts[finger])], want, atol=JOINT_TOL_RAD)


def test_velocity_integrates_the_closure_and_stops_at_the_ends(torso):
    sim, driver = HandSim(torso), HandDriver(torso, "right")
    rate, seconds = 0.5, 0.4
    _accept(driver, _cmd(sim, "velocity", targets=(rate, rate, 0.0)))
    run(sim, driver, int(seconds / TICK_S))
    assert abs(driver.fingers["f1"].r - rate * seconds) < 0.01
    _accept(driver, _cmd(sim, "velocity", targets=(0.0, 0.0, 0.0)))
    run(sim, driver, PRESHAPE_TICKS)
    assert abs(driver.fingers["f1"].closure - rate * seconds) < 0.02  # the finger caught up, then stayed
    assert abs(driver.fingers["f3"].closure) < 0.02  # zero velocity: F3 stayed open
    _accept(driver, _cmd(sim, "velocity", targets=(-2.0, -2.0, -2.0)))
    run(sim, driver, 500)
    assert all(f.r == 0.0 for f in driver.fingers.values())  # clipped at open, not beyond


def test_stop_holds_the_hand_where_it_is(torso):
    sim, driver = HandSim(torso), HandDriver(torso, "right")
    _accept(driver, _cmd(sim, "velocity", targets=(1.0, 1.0, 1.0)))
    run(sim, driver, 150)
    _accept(driver, _cmd(sim, "stop"))
    at_stop = {n: f.closure for n, f in driver.fingers.items()}
    state = run(sim, driver, 300)
    for n, f in driver.fingers.items():
        assert abs(f.closure - at_stop[n]) < 0.02, n
    assert state.mode == "stop"


# ------------------------------------------------------------------ refusals


BAD_COMMANDS = [
    (dict(mode="dance"), "mode 'dance'"),
    (dict(mode="preshape", preshape="fist"), "preshape 'fist'"),
    (dict(mode="preshape", preshape="pinch", aperture=1.5), "aperture 1.5"),
    (dict(mode="aperture", aperture=float("nan")), "aperture nan"),
    (dict(mode="position", targets=(0.5, 0.5)), "targets has 2 values, need 3"),
    (dict(mode="position", targets=(0.5, float("nan"), 0.5)), "targets[1]"),
    (dict(mode="position", targets=(0.5, 0.5, 1.2)), "targets[2] = 1.2"),
    (dict(mode="velocity", targets=(5.0, 0.0, 0.0)), "targets[0] = 5.0"),
    (dict(mode="force", force_n=0.0), "force_n 0.0"),
    (dict(mode="force", force_n=-1.0), "force_n -1.0"),
    (dict(mode="close", force_n=float("inf")), "force_n inf"),
]


@pytest.mark.parametrize(("fields", "named"), BAD_COMMANDS, ids=[b[1] for b in BAD_COMMANDS])
def test_bad_commands_are_refused_and_the_hand_holds(torso, fields, named):
    sim, driver = HandSim(torso), HandDriver(torso, "right")
    _accept(driver, _cmd(sim, "position", targets=(0.3, 0.3, 0.3)))
    run(sim, driver, PRESHAPE_TICKS)
    held = np.array(driver.command(sim.tick).q_ref)
    ev = driver.set_command(_cmd(sim, **fields))
    assert ev is not None and ev.kind == "refused" and ev.source == "hand-right"
    assert named in ev.message, ev.message
    state = run(sim, driver, 200)
    assert state.mode == "stop"
    np.testing.assert_allclose(driver.command(sim.tick).q_ref, held, atol=JOINT_TOL_RAD)
    np.testing.assert_allclose(_act_q(state, driver.layout), held, atol=JOINT_TOL_RAD)


def _good_state(sim: HandSim) -> HandHwState:
    return sim.hw_state("right")


@pytest.mark.parametrize(("change", "named"), [
    (lambda s: dict(side="left"), "side 'left'"),
    (lambda s: dict(q=s.q[:-1]), "HandHwState.q has"),
    (lambda s: dict(qd=(float("nan"),) * len(s.qd)), "HandHwState.qd holds a non-finite"),
    (lambda s: dict(taxels=(s.taxels[0][:-1],) + s.taxels[1:]), "taxels for shape"),
    (lambda s: dict(joint_names=("x",) + s.joint_names[1:]), "lacks actuated joint"),
    (lambda s: dict(pad_names=("palm",) + s.pad_names[1:]), "lacks the pad of finger"),
    (lambda s: dict(stamp_ns=-1), "goes back"),
], ids=["side", "q-length", "nan", "taxels", "joint-names", "pad-names", "stamp"])
def test_malformed_hw_states_are_rejected_without_harm(torso, change, named):
    import dataclasses

    sim, driver = HandSim(torso), HandDriver(torso, "right")
    run(sim, driver, 5)
    good = _good_state(sim)
    with pytest.raises(ValueError, match=named.replace("[", r"\[")):
        driver.on_hw_state(dataclasses.replace(good, **change(good)))
    state = driver.on_hw_state(good)  # still working
    assert state.tick == good.tick


def test_a_preshape_that_turns_the_spread_opens_the_fingers_first(torso):
    sim, driver = HandSim(torso), HandDriver(torso, "right")
    _accept(driver, _cmd(sim, "preshape", preshape="cylindrical", aperture=0.6))
    run(sim, driver, 500)
    _accept(driver, _cmd(sim, "preshape", preshape="spherical", aperture=0.98))
    run(sim, driver, 25)
    assert all(f.r == 0.0 for f in driver.fingers.values())  # opening while the spread turns
    state = run(sim, driver, PRESHAPE_TICKS + 500)
    q = _act_q(state, driver.layout)
    assert abs(q[driver.layout.spread_act] - math.radians(60.0)) < JOINT_TOL_RAD
    assert all(abs(f.r - 0.02) < 1e-9 for f in driver.fingers.values())  # then to the aperture
    assert abs(state.aperture - 0.98) < APERTURE_TOL


def test_a_starting_driver_holds_the_hand_as_it_finds_it(torso):
    """A driver (re)started mid-grasp must not open the hand: it holds the joints it finds."""
    sim = HandSim(torso)
    dev = hand_device(torso, "right")
    found = {}
    for aid, joint in zip(dev.actuator_ids, dev.actuator_joints, strict=True):
        value = 0.5 if joint.endswith("_prox") else 0.3
        sim.data.qpos[dev.qpos_adr[dev.joint_names.index(joint)]] = value
        sim.data.ctrl[aid] = value
        found[joint] = value
    driver = HandDriver(torso, "right")
    state = run(sim, driver, 500)
    for joint, value in found.items():
        assert abs(state.q[state.joint_names.index(joint)] - value) < JOINT_TOL_RAD, joint
    assert state.mode == "stop"
