"""The chapter's perturbations of an approach vector, drawn by the perceptual primitives that make one.

``sec_3_4_1`` (the grasp experiment's error condition, Table 3.3): U(0, 5) cm on each axis and U(0, 15) deg
about each axis; ``sec_3_4_2`` (the unscrew experiment's extra noise, Table 3.5): U(0, 1.5) cm on each axis.
The chapter gives the ranges of the magnitudes; each axis gets a random sign here, so ``sec_3_4_2`` is
uniform on +-1.5 cm, as the chapter words it.

The chapter does not say about which point its rotation turns the approach.  By default (``hand``) it turns
the hand about its own origin, the palm, which at a grasp's approach stands about 20 cm over the object: 15
deg then moves the approach line by up to 5 cm at the object, on top of the position error.  ``object``
turns it about the point on its axis nearest the object (an approach vector aimed at the object, the
tilt alone not moving its line off it): :data:`PIVOTS`.
"""

from __future__ import annotations

import numpy as np

from common.geometry import axis_angle

#: name -> (position error range per axis m, rotation error range per axis rad)
ERRORS = {"none": (0.0, 0.0), "sec_3_4_1": (0.05, float(np.radians(15.0))), "sec_3_4_2": (0.015, 0.0)}
#: The points the rotation error may turn the hand about (see the module).
PIVOTS = ("hand", "object")


def draw(rng: np.random.Generator, name: str) -> tuple[np.ndarray, np.ndarray]:
    """One draw of the error ``name``: (position offset (3,) m, rotation vector (3,) rad), both zero for
    ``none`` (and then nothing is drawn from ``rng``).

    Raises:
        ValueError: an unknown name (the known ones listed).
    """
    if name not in ERRORS:
        raise ValueError(f"approach error {name!r}: not one of {', '.join(ERRORS)}")
    dp_max, dr_max = ERRORS[name]
    dp = rng.choice([-1.0, 1.0], size=3) * rng.uniform(0.0, dp_max, 3) if dp_max > 0 else np.zeros(3)
    dr = rng.choice([-1.0, 1.0], size=3) * rng.uniform(0.0, dr_max, 3) if dr_max > 0 else np.zeros(3)
    return dp, dr


def apply(hand: np.ndarray, rot: np.ndarray, dp: np.ndarray, dr: np.ndarray,
          pivot: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The hand position (3,) m and rotation (3, 3) moved by ``dp`` (3,) m and turned by ``dr`` (3,) rad
    about the hand's own axes: about the hand's origin, or about ``pivot`` (3,) m, base frame, when given
    (the hand keeps its offset from it in its own frame)."""
    angle = float(np.linalg.norm(dr))
    if angle > 0:
        turned = rot @ axis_angle(dr / angle, angle)
        if pivot is not None:
            hand = pivot + turned @ (rot.T @ (hand - pivot))
        rot = turned
    return hand + dp, rot


def axis_point(hand: np.ndarray, rot: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The point (3,) m on the hand's approach axis (its z through ``hand`` (3,), ``rot`` (3, 3)) nearest
    ``target`` (3,) m: the ``object`` pivot."""
    z = rot[:, 2]
    return hand + z * float((target - hand) @ z)
