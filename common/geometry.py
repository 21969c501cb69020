"""Rotations, quaternions, poses and small vectors: the one copy of this maths for the whole project.

Conventions (everywhere in the project):

* quaternions are (4,) ``(w, x, y, z)``, Hamilton convention (MuJoCo's);
* rotations are (3, 3) matrices whose columns are the rotated frame's axes in the parent (base)
  frame, so ``p_base = rot @ p_local``;
* poses are (7,) ``(x, y, z, qw, qx, qy, qz)``: position in m and orientation, in the base frame;
* rotation vectors (axis times angle) are (3,) rad in the base frame.

Only numpy and the standard library: usable from any process, MuJoCo or not.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def quat_to_rot(q: Sequence[float]) -> np.ndarray:
    """Rotation matrix of a quaternion.

    Args:
        q: (4,) quaternion (w, x, y, z), any norm > 0 (it is normalised first).

    Returns:
        (3, 3) rotation matrix.

    Raises:
        ValueError: ``q`` is (almost) zero.
    """
    w, x, y, z = (float(c) for c in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n < 1e-12:
        raise ValueError(f"quat_to_rot: {list(q)!r} is a zero quaternion")
    if n != 1.0:
        w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def rot_to_quat(r) -> np.ndarray:
    """Unit quaternion of a rotation matrix, by Shepperd's method (the branches of ``mju_mat2Quat``).

    Accurate for every rotation, 180 degrees included: the largest of w, x, y, z is taken from the
    diagonal and the others from the off-diagonal sums and differences.

    Args:
        r: (3, 3) rotation matrix (array-like).

    Returns:
        (4,) unit quaternion (w, x, y, z) with w >= 0 (of the two, the one with the non-negative w).
    """
    m = np.asarray(r, dtype=float)
    r00, r01, r02 = float(m[0, 0]), float(m[0, 1]), float(m[0, 2])
    r10, r11, r12 = float(m[1, 0]), float(m[1, 1]), float(m[1, 2])
    r20, r21, r22 = float(m[2, 0]), float(m[2, 1]), float(m[2, 2])
    trace = r00 + r11 + r22
    if trace > 0:
        w = 0.5 * math.sqrt(1.0 + trace)
        x, y, z = 0.25 * (r21 - r12) / w, 0.25 * (r02 - r20) / w, 0.25 * (r10 - r01) / w
    elif r00 > r11 and r00 > r22:
        x = 0.5 * math.sqrt(1.0 + r00 - r11 - r22)
        w, y, z = 0.25 * (r21 - r12) / x, 0.25 * (r01 + r10) / x, 0.25 * (r02 + r20) / x
    elif r11 > r22:
        y = 0.5 * math.sqrt(1.0 - r00 + r11 - r22)
        w, x, z = 0.25 * (r02 - r20) / y, 0.25 * (r01 + r10) / y, 0.25 * (r12 + r21) / y
    else:
        z = 0.5 * math.sqrt(1.0 - r00 - r11 + r22)
        w, x, y = 0.25 * (r10 - r01) / z, 0.25 * (r02 + r20) / z, 0.25 * (r12 + r21) / z
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0:
        n = -n
    return np.array([w / n, x / n, y / n, z / n])


def rotation_vector(r) -> np.ndarray:
    """Rotation vector (axis times angle) of a rotation matrix, the log map.

    Args:
        r: (3, 3) rotation matrix.

    Returns:
        (3,) rad, angle in [0, pi] (at exactly pi either direction of the axis may come out).
    """
    w, x, y, z = rot_to_quat(r)
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return np.zeros(3)
    k = 2.0 * math.atan2(s, w) / s
    return np.array([k * x, k * y, k * z])


def rotation_error(r_target, r_current) -> np.ndarray:
    """The rotation vector that turns ``r_current`` into ``r_target``, in the base frame.

    That is the rotation vector of ``r_target @ r_current.T``: turning the current frame about it
    (rad, base-frame axis) by its norm gives the target, so a gain times it is an angular velocity
    command toward the target.

    Args:
        r_target: (3, 3) target rotation.
        r_current: (3, 3) current rotation.

    Returns:
        (3,) rad, base frame; its norm is the angle between the two, in [0, pi].
    """
    return rotation_vector(np.asarray(r_target, dtype=float) @ np.asarray(r_current, dtype=float).T)


def axis_angle(axis: Sequence[float], angle: float) -> np.ndarray:
    """Rotation by ``angle`` about ``axis`` (Rodrigues' formula), right-handed.

    Args:
        axis: (3,) direction of the axis, any norm > 0 (it is normalised first).
        angle: rad.

    Returns:
        (3, 3) rotation matrix; ``axis_angle(a, t) @ rot`` turns ``rot`` about the base-frame ``a``.
    """
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def pose_parts(pose: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Position and rotation of a pose.

    Args:
        pose: (7,) x y z (m) qw qx qy qz, base frame (the quaternion of any norm > 0).

    Returns:
        (position (3,) m, rotation (3, 3)), base frame.
    """
    return np.asarray(pose[:3], dtype=float), quat_to_rot(pose[3:])


def down_rotation(yaw: float) -> np.ndarray:
    """Hand orientation of a top approach: hand z pointing down, hand x at ``yaw`` in the base xy plane.

    Args:
        yaw: rad, angle of the hand x axis about the base z, from the base x.

    Returns:
        (3, 3) rotation, columns (hand x, hand y = z cross x, hand z = (0, 0, -1)) in the base frame.
    """
    x = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    return np.column_stack([x, np.cross(z, x), z])


def yaw_of(q: Sequence[float]) -> float:
    """Heading of a frame's x axis in the base xy plane.

    Args:
        q: (4,) unit quaternion (w, x, y, z).

    Returns:
        rad in [-pi, pi]: ``atan2`` of the x axis' base y and x components (the yaw of a rotation
        about z; for a hand pointing down, the angle of the hand x).
    """
    w, x, y, z = (float(c) for c in q)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion of a rotation by ``yaw`` rad about the base z: (cos(yaw/2), 0, 0, sin(yaw/2))."""
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


# ------------------------------------------------------------------ small vectors at the control rate
# The drivers and the sim run these on (3,) to (7,) vectors every tick, where numpy's wrapper functions
# (np.clip, np.linalg.norm) cost several times the ufuncs they call; the values are the same.


def clip(x: np.ndarray, lo, hi) -> np.ndarray:
    """``np.clip(x, lo, hi)`` of NaN-free values, by its two ufuncs."""
    return np.minimum(np.maximum(x, lo), hi)


def norm(x: np.ndarray) -> float:
    """``np.linalg.norm(x)`` of a (n,) float vector: the same dot product and square root."""
    return math.sqrt(x.dot(x))
