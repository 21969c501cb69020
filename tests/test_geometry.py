"""common.geometry: property checks on random rotations (180 degrees included) and known cases."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from common import geometry as g

N = 2000
TOL = 1e-12


def _random_quats(rng: np.random.Generator, n: int = N) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _near_pi_rotations(rng: np.random.Generator, n: int = N) -> list[np.ndarray]:
    """Rotations by pi, pi - 1e-6 .. pi - 1e-3 about random axes (and the base axes)."""
    out = [g.axis_angle(a, math.pi) for a in np.eye(3)]
    for k in range(n):
        axis = rng.normal(size=3)
        out.append(g.axis_angle(axis, math.pi - (0.0, 1e-9, 1e-6, 1e-3)[k % 4]))
    return out


def _same_rotation_quats(q1, q2, tol=TOL) -> bool:
    return min(np.abs(np.asarray(q1) - q2).max(), np.abs(np.asarray(q1) + q2).max()) < tol


def test_quat_to_rot_is_a_proper_rotation_and_matches_mujoco():
    rng = np.random.default_rng(0)
    for q in _random_quats(rng):
        r = g.quat_to_rot(q)
        assert np.abs(r @ r.T - np.eye(3)).max() < TOL
        assert abs(np.linalg.det(r) - 1.0) < TOL
        expected = np.empty(9)
        mujoco.mju_quat2Mat(expected, q)
        assert np.abs(r - expected.reshape(3, 3)).max() < TOL
        assert np.abs(g.quat_to_rot(-q) - r).max() < TOL  # q and -q: the same rotation
        assert np.abs(g.quat_to_rot(3.5 * q) - r).max() < TOL  # any norm: normalised


def test_quat_to_rot_rejects_the_zero_quaternion():
    with pytest.raises(ValueError, match="zero quaternion"):
        g.quat_to_rot((0.0, 0.0, 0.0, 0.0))


def test_quat_rot_quat_round_trip_with_non_negative_w():
    rng = np.random.default_rng(1)
    for q in _random_quats(rng):
        back = g.rot_to_quat(g.quat_to_rot(q))
        assert back[0] >= 0.0
        assert abs(np.linalg.norm(back) - 1.0) < TOL
        assert _same_rotation_quats(back, q), (q, back)


def test_rot_quat_rot_round_trip_near_180_degrees():
    rng = np.random.default_rng(2)
    for r in _near_pi_rotations(rng):
        q = g.rot_to_quat(r)
        assert q[0] >= 0.0
        assert np.abs(g.quat_to_rot(q) - r).max() < 1e-12, r


def test_rot_to_quat_matches_mujoco_up_to_sign():
    rng = np.random.default_rng(3)
    rots = [g.quat_to_rot(q) for q in _random_quats(rng, 500)] + _near_pi_rotations(rng, 500)
    for r in rots:
        expected = np.empty(4)
        mujoco.mju_mat2Quat(expected, r.reshape(9))
        assert _same_rotation_quats(g.rot_to_quat(r), expected)


def test_identity_and_known_quaternions():
    np.testing.assert_allclose(g.rot_to_quat(np.eye(3)), [1.0, 0.0, 0.0, 0.0], atol=TOL)
    np.testing.assert_allclose(g.quat_to_rot((1.0, 0.0, 0.0, 0.0)), np.eye(3), atol=TOL)
    # 90 degrees about z: x -> y
    r = g.quat_to_rot((math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)))
    np.testing.assert_allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=TOL)
    # 180 degrees about x
    np.testing.assert_allclose(g.rot_to_quat(np.diag([1.0, -1.0, -1.0])), [0.0, 1.0, 0.0, 0.0], atol=TOL)


def test_axis_angle_is_right_handed_and_matches_the_quaternion():
    rng = np.random.default_rng(4)
    for _ in range(N):
        axis = rng.normal(size=3)
        angle = rng.uniform(-math.pi, math.pi)
        r = g.axis_angle(axis, angle)
        n = axis / np.linalg.norm(axis)
        q = (math.cos(angle / 2), *(math.sin(angle / 2) * n))
        assert np.abs(r - g.quat_to_rot(q)).max() < TOL
        np.testing.assert_allclose(r @ n, n, atol=TOL)  # the axis is fixed
    np.testing.assert_allclose(g.axis_angle((0, 0, 1), math.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=TOL)
    np.testing.assert_allclose(g.axis_angle((1, 0, 0), math.pi / 2) @ [0, 1, 0], [0, 0, 1], atol=TOL)
    np.testing.assert_allclose(g.axis_angle((0, 1, 0), math.pi / 2) @ [0, 0, 1], [1, 0, 0], atol=TOL)


def test_rotation_vector_inverts_axis_angle():
    rng = np.random.default_rng(5)
    for _ in range(N):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(0.0, math.pi - 1e-6)
        np.testing.assert_allclose(g.rotation_vector(g.axis_angle(axis, angle)), angle * axis, atol=1e-9)
    np.testing.assert_array_equal(g.rotation_vector(np.eye(3)), np.zeros(3))
    for a in np.eye(3):  # exactly pi: the axis up to its sign
        v = g.rotation_vector(g.axis_angle(a, math.pi))
        assert abs(np.linalg.norm(v) - math.pi) < TOL
        assert abs(abs(float(v @ a)) - math.pi) < TOL


def test_rotation_error_of_a_known_small_rotation():
    """A 0.01 rad turn about the base z applied to a random frame: the error is (0, 0, 0.01) base frame."""
    rng = np.random.default_rng(6)
    for q in _random_quats(rng, 200):
        current = g.quat_to_rot(q)
        target = g.axis_angle((0.0, 0.0, 1.0), 0.01) @ current
        np.testing.assert_allclose(g.rotation_error(target, current), [0.0, 0.0, 0.01], atol=1e-12)
        np.testing.assert_allclose(g.rotation_error(current, target), [0.0, 0.0, -0.01], atol=1e-12)
        np.testing.assert_allclose(g.rotation_error(current, current), np.zeros(3), atol=1e-12)
    tiny = g.axis_angle((1.0, 2.0, 2.0), 1e-7)  # far below acos' resolution
    np.testing.assert_allclose(g.rotation_error(tiny, np.eye(3)), 1e-7 * np.array([1, 2, 2]) / 3, rtol=1e-6)


def test_rotation_error_turns_current_into_target():
    """Turning the current frame about the error vector, by its norm, gives the target (base frame)."""
    rng = np.random.default_rng(7)
    quats = _random_quats(rng, 2 * N)
    for qa, qb in zip(quats[::2], quats[1::2], strict=True):
        target, current = g.quat_to_rot(qa), g.quat_to_rot(qb)
        e = g.rotation_error(target, current)
        angle = float(np.linalg.norm(e))
        assert 0.0 <= angle <= math.pi + TOL
        np.testing.assert_allclose(g.axis_angle(e, angle) @ current, target, atol=1e-9)
        cos = (np.trace(target @ current.T) - 1.0) / 2.0  # the angle between the two frames
        assert abs(math.cos(angle) - cos) < 1e-9


def test_rotation_error_matches_mujoco_quat2vel():
    rng = np.random.default_rng(8)
    quats = _random_quats(rng, 1000)
    for qa, qb in zip(quats[::2], quats[1::2], strict=True):
        rel = g.quat_to_rot(qa) @ g.quat_to_rot(qb).T
        quat, expected = np.empty(4), np.empty(3)
        mujoco.mju_mat2Quat(quat, rel.reshape(9))
        mujoco.mju_quat2Vel(expected, quat, 1.0)
        error = g.rotation_error(g.quat_to_rot(qa), g.quat_to_rot(qb))
        np.testing.assert_allclose(error, expected, atol=1e-9)


def test_pose_parts():
    q = np.array([0.5, 0.5, -0.5, 0.5])
    pos, rot = g.pose_parts((0.1, -0.2, 0.3, *q))
    np.testing.assert_array_equal(pos, [0.1, -0.2, 0.3])
    assert pos.dtype == float
    np.testing.assert_allclose(rot, g.quat_to_rot(q), atol=TOL)
    _, rot2 = g.pose_parts([0, 0, 0, *(2.0 * q)])  # an unnormalised quaternion
    np.testing.assert_allclose(rot2, rot, atol=TOL)


@pytest.mark.parametrize("yaw", np.linspace(-math.pi, math.pi, 17))
def test_down_rotation_axes(yaw):
    r = g.down_rotation(yaw)
    np.testing.assert_allclose(r[:, 2], [0.0, 0.0, -1.0], atol=TOL)  # hand z down
    np.testing.assert_allclose(r[:, 0], [math.cos(yaw), math.sin(yaw), 0.0], atol=TOL)  # hand x at yaw
    np.testing.assert_allclose(np.cross(r[:, 0], r[:, 1]), r[:, 2], atol=TOL)  # right-handed
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=TOL)
    q = g.rot_to_quat(r)
    np.testing.assert_allclose(g.quat_to_rot(q), r, atol=TOL)
    # a 180 degree turn about the horizontal axis at yaw / 2
    assert _same_rotation_quats(q, (0.0, math.cos(yaw / 2), math.sin(yaw / 2), 0.0))
    assert abs(math.remainder(g.yaw_of(q) - yaw, 2 * math.pi)) < 1e-12  # yaw_of reads the hand x


def test_yaw_of_and_yaw_quat():
    rng = np.random.default_rng(9)
    for yaw in rng.uniform(-math.pi + 1e-9, math.pi - 1e-9, 500):
        q = g.yaw_quat(yaw)
        np.testing.assert_allclose(g.quat_to_rot(q), g.axis_angle((0, 0, 1), yaw), atol=TOL)
        assert g.yaw_of(q) == pytest.approx(yaw, abs=1e-12)
        # the yaw is that of the x axis, whatever the frame does about its own x (roll)
        rolled = g.rot_to_quat(g.quat_to_rot(q) @ g.axis_angle((1, 0, 0), rng.uniform(-3, 3)))
        assert g.yaw_of(rolled) == pytest.approx(yaw, abs=1e-9)


def test_the_control_rate_clip_and_norm_give_numpys_values_bit_for_bit():
    rng = np.random.default_rng(3)
    for n in (3, 6, 7):
        x = rng.normal(size=n) * 10.0 ** rng.integers(-6, 4, size=n)
        lo, hi = -np.abs(rng.normal(size=n)), np.abs(rng.normal(size=n))
        assert np.array_equal(g.clip(x, lo, hi), np.clip(x, lo, hi))
        assert g.clip(x[:3], 0.0, 1.0).tolist() == np.clip(x[:3], 0.0, 1.0).tolist()
        assert g.norm(x) == float(np.linalg.norm(x))
