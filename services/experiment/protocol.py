"""The experiments' protocols (Sec. 3.4.1 and beyond): objects, conditions, trials, seeds, thresholds.

A trial is one grasp of one object under one condition (the primitive, its switches, the approach
error).  Its seeds come from the run's seed, the object and the trial's index only, never from the
condition: the naive and the robust grasp of trial ``k`` of an object see the same object pose (the
scenario seed) and the same seed of the approach error, a paired comparison (``approach_vector`` draws
the error from that seed and the sim stamp it starts at: the errors of a pair are alike in law, not
equal).  A trial's id names it
whole (``grasp/robust+error/stapler/03``), so :func:`trial_by_id` makes it again, alone.
"""

from __future__ import annotations

import dataclasses
import hashlib
from typing import Any

#: The chapter's 10 objects of Fig. 3.14, as the scenarios ``models/scenarios/grasp_<object>.yaml``.
OBJECTS = ("ball", "cylinder", "juice_brick", "mug", "speaker", "spray_can", "stapler", "tape", "weight",
           "wood_block")
#: Trials per object and condition (Sec. 3.4.1: "10 using the approach vector given by the visual system
#: and 10 introducing a random uniform error").
TRIALS_PER_CELL = 10

# -- the success criterion, measured from the sim's ground truth (Sec. 3.4.1: "If the object, when lifted,
# -- does not move in the hand, the grasp is considered stable by the observer")
#: The hand lifts the object this far (m) after the grasp (the test's transport straight up).
LIFT_M = 0.10
#: Then holds it still this long (s of sim time).
HOLD_S = 1.0
#: "Does not move in the hand": the object's origin, expressed in the hand frame, stays within this of
#: where it was when the lift began, over the whole lift and hold (m).
STABLE_REL_M = 0.01
#: The lift counts only if the hand itself rose at least this much (m): a transport that failed to lift is
#: no test of the grasp (the trial is then a failure, ``lift_failed``).
LIFT_MIN_M = 0.09

#: The approach error of the error condition (``approach_vector``'s ``error`` option):
#: U(0, 5) cm on each axis and U(0, 15) deg about each axis (Sec. 3.4.1).
ERROR = "sec_3_4_1"
#: The robust grasp's correction switches (``grasp`` parameters).
CORRECTIONS = ("alignment", "sliding", "finger_lost", "force_adaptation")


@dataclasses.dataclass(frozen=True)
class Condition:
    """One column of a table: the primitive, its parameters, the approach error."""
    name: str
    primitive: str  # grasp | naive_grasp
    error: str = "none"  # approach_vector's error option
    params: tuple[tuple[str, Any], ...] = ()  # the primitive's parameters beyond its defaults

    def params_dict(self) -> dict[str, Any]:
        return dict(self.params)


def _only(correction: str) -> Condition:
    return Condition(f"{correction}_only", "grasp", ERROR,
                     tuple((c, c == correction) for c in CORRECTIONS))


#: experiment -> its conditions, in the order of the chapter's table (Table 3.3) or ours.
EXPERIMENTS: dict[str, tuple[Condition, ...]] = {
    "grasp": (
        Condition("naive", "naive_grasp"),
        Condition("robust", "grasp"),
        Condition("naive+error", "naive_grasp", ERROR),
        Condition("robust+error", "grasp", ERROR),
    ),
    # beyond the chapter: each correction of the robust grasp on its own, under the error; with none of
    # them and with all of them as the two ends
    "ablation": (
        Condition("no_corrections", "grasp", ERROR, tuple((c, False) for c in CORRECTIONS)),
        *(_only(c) for c in CORRECTIONS),
        Condition("all_corrections", "grasp", ERROR),
    ),
}


@dataclasses.dataclass(frozen=True)
class Trial:
    """One trial: which grasp of which object, and its seeds.

    Attributes:
        experiment: ``grasp`` | ``ablation``.
        condition: the condition's name (:data:`EXPERIMENTS`).
        object: one of :data:`OBJECTS`.
        index: 0-based repetition of (condition, object).
        scenario_seed: seed of the scenario ``grasp_<object>`` (the object's pose on the table).
        approach_seed: ``approach_vector``'s seed (the random cluster pick and the error's draw).
    """
    experiment: str
    condition: str
    object: str
    index: int
    scenario_seed: int
    approach_seed: int

    @property
    def id(self) -> str:
        return f"{self.experiment}/{self.condition}/{self.object}/{self.index:02d}"

    @property
    def scenario(self) -> str:
        return f"grasp_{self.object}"

    @property
    def spec(self) -> Condition:
        return condition_of(self.experiment, self.condition)

    def file_stem(self) -> str:
        """The id as a file name (no ``/`` nor ``+``)."""
        return self.id.replace("/", "_").replace("+", "_plus_")


def condition_of(experiment: str, name: str) -> Condition:
    for c in EXPERIMENTS[experiment]:
        if c.name == name:
            return c
    raise ValueError(f"experiment {experiment!r} has no condition {name!r} "
                     f"(its conditions: {', '.join(c.name for c in EXPERIMENTS[experiment])})")


def derive_seed(run_seed: int, *parts: object) -> int:
    """A seed in [0, 2**31) from the run's seed and ``parts``, the same on every machine and Python."""
    text = "/".join(str(p) for p in (run_seed, *parts))
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "big") % 2**31


def make_trial(experiment: str, condition: str, obj: str, index: int, run_seed: int) -> Trial:
    """The trial, its seeds drawn from (run seed, object, index) only (see the module's docstring)."""
    condition_of(experiment, condition)  # raises on a bad name
    if obj not in OBJECTS:
        raise ValueError(f"object {obj!r} is not one of {', '.join(OBJECTS)}")
    if index < 0:
        raise ValueError(f"trial index {index} is negative")
    return Trial(experiment, condition, obj, index, derive_seed(run_seed, "scenario", obj, index),
                 derive_seed(run_seed, "approach", obj, index))


def trials(experiment: str, n: int = TRIALS_PER_CELL, run_seed: int = 0,
           objects: tuple[str, ...] | None = None, conditions: tuple[str, ...] | None = None) -> list[Trial]:
    """Every trial of ``experiment``: ``n`` per (condition, object), interleaved so that the first trials
    already cover every condition and object (a run cut short stays balanced).

    Raises:
        ValueError: an unknown experiment, object or condition, or ``n`` < 1.
    """
    if experiment not in EXPERIMENTS:
        raise ValueError(f"no experiment {experiment!r} (known: {', '.join(EXPERIMENTS)})")
    if n < 1:
        raise ValueError(f"--trials {n}: at least one trial per object and condition")
    objs = tuple(objects) if objects else OBJECTS
    conds = tuple(conditions) if conditions else tuple(c.name for c in EXPERIMENTS[experiment])
    return [make_trial(experiment, c, o, k, run_seed) for k in range(n) for o in objs for c in conds]


def trial_by_id(trial_id: str, run_seed: int) -> Trial:
    """The trial named ``experiment/condition/object/index`` (as :attr:`Trial.id`) of the run ``run_seed``."""
    parts = trial_id.split("/")
    if len(parts) != 4 or not parts[3].isdigit():
        raise ValueError(f"trial id {trial_id!r}: expected experiment/condition/object/index, "
                         "e.g. grasp/robust+error/stapler/03")
    experiment, condition, obj, index = parts
    if experiment not in EXPERIMENTS:
        raise ValueError(f"trial id {trial_id!r}: no experiment {experiment!r}")
    return make_trial(experiment, condition, obj, int(index), run_seed)
