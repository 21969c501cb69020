"""The chapter's perturbations of an approach vector, drawn by the perceptual primitives that make one.

``sec_3_4_1`` (the grasp experiment's error condition, Table 3.3): U(0, 5) cm on each axis and U(0, 15) deg
about each axis; ``sec_3_4_2`` (the unscrew experiment's extra noise, Table 3.5): U(0, 1.5) cm on each axis.
The chapter gives the ranges of the magnitudes; each axis gets a random sign here, so ``sec_3_4_2`` is
uniform on +-1.5 cm, as the chapter words it.
"""

from __future__ import annotations

import numpy as np

from common.geometry import axis_angle

#: name -> (position error range per axis m, rotation error range per axis rad)
ERRORS = {"none": (0.0, 0.0), "sec_3_4_1": (0.05, float(np.radians(15.0))), "sec_3_4_2": (0.015, 0.0)}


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


def apply(hand: np.ndarray, rot: np.ndarray, dp: np.ndarray, dr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The hand position (3,) m and rotation (3, 3) moved by ``dp`` (3,) m and turned by ``dr`` (3,) rad
    (about the hand's own axes)."""
    angle = float(np.linalg.norm(dr))
    if angle > 0:
        rot = rot @ axis_angle(dr / angle, angle)
    return hand + dp, rot
