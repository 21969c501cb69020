"""Arm kinematics against MuJoCo's reading of the real torso: FK, Jacobian, DLS, limits, hand load."""

from __future__ import annotations

import contextlib

import mujoco
import numpy as np
import pytest

from common.cell import arm_device, build_cell
from common.geometry import rotation_error, rotation_vector
from services.arm.kinematics import (
    DLS_SINGULAR_THRESHOLD,
    LIMIT_MARGIN_RAD,
    ArmKinematics,
    damped_pinv_solve,
)

POSITION_TOL_M = 1e-6
ROTATION_TOL_RAD = 1e-6
JACOBIAN_TOL = 1e-6  # m/rad (linear rows) and rad/rad (angular rows)
DIRECTION_TOL_DEG = 1.0
MASS_TOL_KG = 1e-9
COM_TOL_M = 1e-9
STEP_S = 1e-3  # one small integration step of the DLS test
N_POSES = 20
REST_DRIFT_TOL_RAD = 0.02  # joints from the rest posture after 20 closed hand loops


@pytest.fixture(scope="module")
def torso():
    return build_cell()


@pytest.fixture(scope="module", params=["right", "left"])
def arm(request, torso):
    side = request.param
    return ArmKinematics.from_cell(side), arm_device(torso, side)


def _set_arm(model, data, dev, q):
    data.qpos[:] = model.qpos0
    data.qpos[list(dev.qpos_adr)] = q
    mujoco.mj_fwdPosition(model, data)


def _random_q(kin, rng, inset_rad=0.2):
    return rng.uniform(kin.lower + inset_rad, kin.upper - inset_rad)


def _angle_deg(a, b) -> float:
    cos = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def test_forward_kinematics_matches_mujoco(arm, torso):
    kin, dev = arm
    data = mujoco.MjData(torso)
    rng = np.random.default_rng(1)
    for _ in range(N_POSES):
        q = _random_q(kin, rng, 0.0)
        _set_arm(torso, data, dev, q)
        pos, rot = kin.hand_pose(q)
        assert np.linalg.norm(pos - data.site_xpos[dev.hand_site]) < POSITION_TOL_M
        hand_rot = data.site_xmat[dev.hand_site].reshape(3, 3)
        assert np.linalg.norm(rotation_error(rot, hand_rot)) < ROTATION_TOL_RAD
        frames = kin.frames(q)
        assert np.linalg.norm(frames.ft_pos - data.site_xpos[dev.ft_site]) < POSITION_TOL_M
        ft_rot = data.site_xmat[dev.ft_site].reshape(3, 3)
        assert np.linalg.norm(rotation_error(frames.ft_rot, ft_rot)) < ROTATION_TOL_RAD


def test_jacobian_matches_mujoco(arm, torso):
    kin, dev = arm
    data = mujoco.MjData(torso)
    rng = np.random.default_rng(2)
    jp, jr = np.zeros((3, torso.nv)), np.zeros((3, torso.nv))
    for _ in range(N_POSES):
        q = _random_q(kin, rng, 0.0)
        _set_arm(torso, data, dev, q)
        mujoco.mj_jacSite(torso, data, jp, jr, dev.hand_site)
        expected = np.vstack([jp, jr])[:, list(dev.dof_adr)]
        assert np.abs(kin.jacobian(q) - expected).max() < JACOBIAN_TOL


def test_limits_and_hand_load_come_from_the_model(arm):
    kin, dev = arm
    np.testing.assert_allclose(kin.lower, dev.q_min, atol=1e-12)
    np.testing.assert_allclose(kin.upper, dev.q_max, atol=1e-12)
    np.testing.assert_allclose(kin.velocity_limit, dev.vel_limits, atol=1e-12)
    assert abs(kin.hand_load.mass_kg - dev.load_mass) < MASS_TOL_KG
    assert np.linalg.norm(kin.hand_load.com_ft - dev.load_com) < COM_TOL_M


def test_hand_load_is_what_hangs_on_the_sensor(arm, torso):
    """The load's mass and centre of mass against MuJoCo's own subtree quantities of the FT body."""
    kin, dev = arm
    data = mujoco.MjData(torso)
    mujoco.mj_fwdPosition(torso, data)
    assert abs(kin.hand_load.mass_kg - torso.body_subtreemass[dev.ft_body]) < MASS_TOL_KG
    rot = data.site_xmat[dev.ft_site].reshape(3, 3)
    com_ft = rot.T @ (data.subtree_com[dev.ft_body] - data.site_xpos[dev.ft_site])
    assert np.linalg.norm(kin.hand_load.com_ft - com_ft) < COM_TOL_M
    assert kin.hand_load.mass_kg > 0.1


@pytest.mark.parametrize("frame", ["base", "hand"])
def test_dls_step_moves_the_hand_along_the_twist(arm, torso, frame):
    """qd applied for one small step in MuJoCo moves the hand along the commanded twist (1 deg)."""
    kin, dev = arm
    data = mujoco.MjData(torso)
    rng = np.random.default_rng(3)
    checked = 0
    while checked < 10:
        q = _random_q(kin, rng)
        frames = kin.frames(q)
        if np.linalg.svd(frames.jacobian, compute_uv=False)[-1] < 2 * DLS_SINGULAR_THRESHOLD:
            continue  # near a singularity the damped solution bends the direction on purpose
        v = rng.normal(size=3)
        w = rng.normal(size=3)
        twist = np.concatenate([0.05 * v / np.linalg.norm(v), 0.2 * w / np.linalg.norm(w)])
        res = kin.twist_to_joint_velocity(q, twist, dt=STEP_S, frame=frame)
        assert not res.limited
        _set_arm(torso, data, dev, q)
        p0, r0 = data.site_xpos[dev.hand_site].copy(), data.site_xmat[dev.hand_site].reshape(3, 3).copy()
        _set_arm(torso, data, dev, q + res.qd * STEP_S)
        p1, r1 = data.site_xpos[dev.hand_site], data.site_xmat[dev.hand_site].reshape(3, 3)
        lin, ang = twist[:3], twist[3:]
        if frame == "hand":
            lin, ang = r0 @ lin, r0 @ ang
        assert _angle_deg(p1 - p0, lin) < DIRECTION_TOL_DEG
        assert _angle_deg(rotation_vector(r1 @ r0.T), ang) < DIRECTION_TOL_DEG
        # and the magnitude: the step covers the commanded distance (first order)
        assert np.linalg.norm(p1 - p0) == pytest.approx(np.linalg.norm(lin) * STEP_S, rel=0.01)
        checked += 1


@contextlib.contextmanager
def no_posture_pull(kin: ArmKinematics):
    """The kinematics without the null-space pull toward the rest posture (the plain least squares)."""
    home, kin.rest_q = kin.rest_q, None
    try:
        yield kin
    finally:
        kin.rest_q = home


def _loops(kin: ArmKinematics, q: np.ndarray, n: int, dt: float = 0.004) -> np.ndarray:
    """``n`` closed hand loops (down 10 cm, across 14 cm turning 0.3 rad, up, back), by twists; the end q."""
    legs = [(0, 0, -0.1, 0, 0, 0), (0.1, 0.1, 0, 0, 0, 0.3), (0, 0, 0.1, 0, 0, 0),
            (-0.1, -0.1, 0, 0, 0, -0.3)]
    for _ in range(n):
        for v in legs:
            for _ in range(int(1.0 / dt)):
                q = q + kin.twist_to_joint_velocity(q, np.array(v, dtype=float), dt).qd * dt
    return q


@pytest.mark.slow  # ~16 s of wall time here: `make test` kept under 15 min
def test_the_elbow_stays_near_its_rest_posture_over_closed_hand_loops(arm):
    """The least-squares solution is not integrable: without the null-space pull the joints drift a loop
    after loop (0.05 rad in 20 here); with it they stay within 0.02 rad of the rest posture."""
    kin, _ = arm
    assert kin.rest_q is not None  # the model's {side}_home_q
    home = kin.rest_q.copy()
    pulled = _loops(kin, home, 20)
    with no_posture_pull(kin):
        drifted = _loops(kin, home, 20)
    assert float(np.max(np.abs(drifted - home))) > 0.04
    assert float(np.max(np.abs(pulled - home))) < REST_DRIFT_TOL_RAD


def test_the_posture_pull_leaves_the_hand_twist_unchanged(arm):
    kin, _ = arm
    rng = np.random.default_rng(5)
    q = _random_q(kin, rng)
    while np.linalg.svd(kin.frames(q).jacobian, compute_uv=False)[-1] < 2 * DLS_SINGULAR_THRESHOLD:
        q = _random_q(kin, rng)
    twist = np.array([0.03, -0.02, 0.01, 0.0, 0.1, 0.0])
    res = kin.twist_to_joint_velocity(q, twist, dt=STEP_S)
    np.testing.assert_allclose(kin.frames(q).jacobian @ res.qd, twist, atol=1e-9)
    with no_posture_pull(kin):
        plain = kin.twist_to_joint_velocity(q, twist, dt=STEP_S).qd
    assert float(np.linalg.norm(res.qd - plain)) > 1e-4  # the pull moved the elbow
    # a hand held still is not moved at all: the pull comes with the hand's motion, as the drift does
    np.testing.assert_array_equal(kin.twist_to_joint_velocity(q, np.zeros(6), dt=STEP_S).qd, np.zeros(7))


def test_dls_is_exact_away_from_singularities_and_damped_at_them():
    jac = np.diag([1.0, 0.5, 0.0])  # rank 2: the third direction is singular
    v = np.array([0.1, 0.1, 0.1])
    qd = damped_pinv_solve(jac, v)
    assert np.all(np.isfinite(qd))
    np.testing.assert_allclose((jac @ qd)[:2], v[:2], rtol=0.01)
    full = np.diag([1.0, 0.5, 0.3])
    np.testing.assert_allclose(full @ damped_pinv_solve(full, v), v, atol=1e-12)


def test_velocity_limits_scale_the_whole_vector(arm):
    kin, _ = arm
    rng = np.random.default_rng(4)
    q = _random_q(kin, rng)
    fast = kin.velocity_limit * rng.uniform(-3, 3, size=7)
    res = kin.limit_joint_velocity(q, fast, dt=0.002)
    assert res.limited and res.scale < 1.0
    assert np.max(np.abs(res.qd) / kin.velocity_limit) == pytest.approx(1.0)
    np.testing.assert_allclose(res.qd / np.linalg.norm(res.qd), fast / np.linalg.norm(fast), atol=1e-12)
    slow = 0.5 * kin.velocity_limit
    res = kin.limit_joint_velocity(q, slow, dt=0.002)
    assert not res.limited
    np.testing.assert_array_equal(res.qd, slow)


def test_no_motion_further_into_a_position_limit(arm):
    kin, _ = arm
    dt = 0.002
    q = 0.5 * (kin.lower + kin.upper)
    q[3] = kin.upper[3] - LIMIT_MARGIN_RAD / 2  # inside the margin of the upper limit
    q[5] = kin.lower[5] + LIMIT_MARGIN_RAD / 2  # inside the margin of the lower limit
    toward = np.zeros(7)
    toward[3], toward[5], toward[0] = 0.3, -0.3, 0.2
    res = kin.limit_joint_velocity(q, toward, dt)
    assert res.limited
    assert res.qd[3] == 0.0 and res.qd[5] == 0.0
    assert res.qd[0] == pytest.approx(0.2)
    assert set(res.joints) == {kin.joint_names[3], kin.joint_names[5]}
    away = -toward
    res = kin.limit_joint_velocity(q, away, dt)
    assert not res.limited
    np.testing.assert_allclose(res.qd, away)
    # outside the margin, one period never carries a joint past the margin's edge
    q[3] = kin.upper[3] - LIMIT_MARGIN_RAD - 1e-4
    res = kin.limit_joint_velocity(q, np.eye(7)[3] * 0.9 * kin.velocity_limit[3], dt)
    assert q[3] + res.qd[3] * dt <= kin.upper[3] - LIMIT_MARGIN_RAD + 1e-12


def test_twist_at_a_limit_uses_the_other_joints(arm):
    """A joint at its limit is held; the redundant arm still moves the hand along the twist."""
    with no_posture_pull(arm[0]):  # the pull may turn the joint away from its limit: the premise below
        _twist_at_a_limit(arm[0])


def _twist_at_a_limit(kin: ArmKinematics) -> None:
    rng = np.random.default_rng(5)
    dt = 0.002
    twist = np.array([0.03, 0.0, -0.03, 0, 0, 0])
    for _ in range(200):
        q = _random_q(kin, rng)
        i = int(rng.integers(7))
        into = rng.choice([-1.0, 1.0])  # +1: toward the upper limit
        q[i] = kin.upper[i] - LIMIT_MARGIN_RAD / 2 if into > 0 else kin.lower[i] + LIMIT_MARGIN_RAD / 2
        jac = kin.frames(q).jacobian
        unlimited = damped_pinv_solve(jac, twist)
        others = np.linalg.svd(np.delete(jac, i, axis=1), compute_uv=False)[-1]
        if unlimited[i] * into > 1e-3 and others > 0.1:
            break
    else:
        pytest.fail("no well-conditioned configuration with a joint pushed into its limit found")
    res = kin.twist_to_joint_velocity(q, twist, dt)
    assert res.limited and kin.joint_names[i] in res.joints
    assert res.qd[i] * into <= 0.0
    np.testing.assert_allclose(jac @ res.qd, twist, atol=1e-6)


def test_twist_with_many_joints_at_their_limits_stays_finite(arm):
    """Three joints held at limits leave fewer joints than twist dimensions: damped, finite, within limits."""
    kin, _ = arm
    dt = 0.002
    q = 0.5 * (kin.lower + kin.upper)
    q[1] = kin.upper[1] - LIMIT_MARGIN_RAD / 2
    q[3] = kin.upper[3] - LIMIT_MARGIN_RAD / 2
    q[5] = kin.lower[5] + LIMIT_MARGIN_RAD / 2
    lo, hi = kin.position_bounds(q, dt)
    rng = np.random.default_rng(6)
    for _ in range(20):
        twist = np.concatenate([rng.normal(size=3) * 0.05, rng.normal(size=3) * 0.3])
        res = kin.twist_to_joint_velocity(q, twist, dt)
        assert np.all(np.isfinite(res.qd))
        assert np.all(res.qd >= lo - 1e-12) and np.all(res.qd <= hi + 1e-12)
        assert np.all(np.abs(res.qd) <= kin.velocity_limit + 1e-12)
