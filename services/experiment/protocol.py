"""The experiments' protocols (Sec. 3.4.1 and beyond): objects, conditions, trials, seeds, thresholds.

A trial is one grasp (or unscrew) of one object under one condition (the primitive, its switches, the
approach error).  Its seeds come from the run's seed, the object and the trial's index only, never from the
condition: the naive and the robust grasp of trial ``k`` of an object see the same object pose (the
scenario seed) and the same seed of the approach error, a paired comparison (``approach_vector`` draws
the error from that seed and the sim stamp it starts at: the errors of a pair are alike in law, not
equal).  A trial's id names it
whole (``grasp/robust+error/stapler/03``), so :func:`trial_by_id` makes it again, alone.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from typing import Any

#: The chapter's 10 objects of Fig. 3.14, as the scenarios ``models/scenarios/grasp_<object>.yaml``.
OBJECTS = ("ball", "cylinder", "juice_brick", "mug", "speaker", "spray_can", "stapler", "tape", "weight",
           "wood_block")
#: The eight bottles of Fig. 3.17, as ``models/scenarios/held_bottle_<k>.yaml``: each upright on the table's
#: left half, held where it stands by a fixture (the chapter's left hand holding it; see the unscrew trial).
BOTTLES = tuple(f"bottle_{k}" for k in range(1, 9))
#: The box of five objects (``models/scenarios/empty_box.yaml``), each trial's layout drawn from its seed.
BOX = ("box",)
#: Trials per object and condition (Sec. 3.4.1: "10 using the approach vector given by the visual system
#: and 10 introducing a random uniform error"; Sec. 3.4.2: "10 times for each object with and without the
#: reactive adaptation").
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

# -- the unscrew's measures (Sec. 3.4.2): "cap unscrewed" when the cap is off its thread (the sim's cap
# -- mechanism: free); "success" when the robot also "places it on the table by itself", not when "the cap
# -- falls while lifting it": the cap let go on the table ...
#: ... its origin within this of the table top (m: the origin, the seat of the cap's skirt, stands up to
#: 2 cm over the table as the cap lies; bottle 2's placed cap measured 1.9 cm), ...
CAP_ON_TABLE_TOL_M = 0.03
#: ... within this of where the hand carried it (m, across), ...
CAP_PLACE_TOL_M = 0.05
#: ... and this far at least from the bottle's axis (m, across).
CAP_AWAY_M = 0.10

#: The cells' control period by default, ms (compose's default: seven processes keep up on two cores).
PERIOD_MS = 4

#: The approach error of the grasp's error condition (``approach_vector``'s ``error`` option):
#: U(0, 5) cm on each axis and U(0, 15) deg about each axis (Sec. 3.4.1).
ERROR = "sec_3_4_1"
#: The unscrew's extra noise on the cap's approach (``detect_cap``'s ``error``): +-1.5 cm (Sec. 3.4.2).
NOISE = "sec_3_4_2"
#: The robust grasp's correction switches (``grasp`` parameters).
CORRECTIONS = ("alignment", "sliding", "finger_lost", "force_adaptation")


@dataclasses.dataclass(frozen=True)
class Condition:
    """One column of a table: the primitive, its parameters, the approach error, and (for the unscrew's
    extra runs) the objects it is run on and its trials per ``--trials`` (15 per 10)."""
    name: str
    primitive: str  # grasp | naive_grasp | unscrew | empty_box (the task)
    error: str = "none"  # approach_vector's (grasp) or detect_cap's (unscrew) error option
    params: tuple[tuple[str, Any], ...] = ()  # the primitive's parameters beyond its defaults
    objects: tuple[str, ...] | None = None  # None: every object of the experiment
    trials_scale: float = 1.0
    error_about: str = "hand"  # approach_vector's error_about: the point the error's rotation turns about

    def params_dict(self) -> dict[str, Any]:
        return dict(self.params)

    def trials_for(self, n: int) -> int:
        return max(1, math.ceil(n * self.trials_scale - 1e-9))


def _only(correction: str) -> Condition:
    return Condition(f"{correction}_only", "grasp", ERROR,
                     tuple((c, c == correction) for c in CORRECTIONS))


@dataclasses.dataclass(frozen=True)
class Experiment:
    """An experiment: its objects, its conditions (in the order of the chapter's table), its scenario."""
    name: str
    objects: tuple[str, ...]
    conditions: tuple[Condition, ...]
    scenario: str  # the scenario of a trial on ``{object}``

    def condition(self, name: str) -> Condition:
        for c in self.conditions:
            if c.name == name:
                return c
        raise ValueError(f"experiment {self.name!r} has no condition {name!r} "
                         f"(its conditions: {', '.join(c.name for c in self.conditions)})")


#: Table 3.5's extra runs: 15 on Object 2 ("the most problematic object") with the noise.
_NOISY = {"error": NOISE, "objects": ("bottle_2",), "trials_scale": 1.5}

SPECS: dict[str, Experiment] = {e.name: e for e in (
    Experiment("grasp", OBJECTS, (
        Condition("naive", "naive_grasp"),
        Condition("robust", "grasp"),
        Condition("naive+error", "naive_grasp", ERROR),
        Condition("robust+error", "grasp", ERROR),
    ), "grasp_{object}"),
    # beyond the chapter: each correction of the robust grasp on its own, under the error; with none of
    # them and with all of them as the two ends
    Experiment("ablation", OBJECTS, (
        Condition("no_corrections", "grasp", ERROR, tuple((c, False) for c in CORRECTIONS)),
        *(_only(c) for c in CORRECTIONS),
        Condition("all_corrections", "grasp", ERROR),
    ), "grasp_{object}"),
    # beyond the chapter: the grasp's error conditions with the error's rotation about the object, not the
    # palm (the chapter does not say which; approach_error): the same draws as grasp's, trial by trial
    Experiment("grasp_error_at_object", OBJECTS, (
        Condition("naive+error", "naive_grasp", ERROR, error_about="object"),
        Condition("robust+error", "grasp", ERROR, error_about="object"),
    ), "grasp_{object}"),
    # Sec. 3.4.2: Table 3.4 (the eight bottles, without and with the reactive adaptation) and Table 3.5
    Experiment("unscrew", BOTTLES, (
        Condition("not_reactive", "unscrew", params=(("reactive", False),)),
        Condition("reactive", "unscrew", params=(("reactive", True),)),
        Condition("not_reactive+noise", "unscrew", params=(("reactive", False),), **_NOISY),
        Condition("reactive+noise", "unscrew", params=(("reactive", True),), **_NOISY),
    ), "held_{object}"),
    # Sec. 3.4.3: Table 3.6 and Fig. 3.27, the empty_box plan (plans/empty_box.yaml) with each strategy
    Experiment("empty_box", BOX, tuple(Condition(s, "empty_box", params=(("strategy", s),))
                                       for s in ("random", "exploration", "vision")), "empty_box"),
)}
#: experiment -> its conditions.
EXPERIMENTS: dict[str, tuple[Condition, ...]] = {name: e.conditions for name, e in SPECS.items()}


@dataclasses.dataclass(frozen=True)
class Trial:
    """One trial: which run of which object under which condition, and its seeds.

    Attributes:
        experiment: a name of :data:`SPECS`.
        condition: the condition's name.
        object: one of the experiment's objects.
        index: 0-based repetition of (condition, object).
        scenario_seed: seed of the trial's scenario (the object's pose on the table).
        approach_seed: the perceptual primitive's seed (the random cluster pick and the error's draw).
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
        return SPECS[self.experiment].scenario.format(object=self.object)

    @property
    def spec(self) -> Condition:
        return condition_of(self.experiment, self.condition)

    def file_stem(self) -> str:
        """The id as a file name (no ``/`` nor ``+``)."""
        return self.id.replace("/", "_").replace("+", "_plus_")


def experiment_of(name: str) -> Experiment:
    if name not in SPECS:
        raise ValueError(f"no experiment {name!r} (known: {', '.join(SPECS)})")
    return SPECS[name]


def condition_of(experiment: str, name: str) -> Condition:
    return experiment_of(experiment).condition(name)


def derive_seed(run_seed: int, *parts: object) -> int:
    """A seed in [0, 2**31) from the run's seed and ``parts``, the same on every machine and Python."""
    text = "/".join(str(p) for p in (run_seed, *parts))
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "big") % 2**31


def make_trial(experiment: str, condition: str, obj: str, index: int, run_seed: int) -> Trial:
    """The trial, its seeds drawn from (run seed, object, index) only (see the module's docstring)."""
    spec = experiment_of(experiment)
    cond = spec.condition(condition)  # raises on a bad name
    allowed = cond.objects or spec.objects
    if obj not in allowed:
        raise ValueError(f"object {obj!r} is not one of {', '.join(allowed)} (experiment {experiment}, "
                         f"condition {condition})")
    if index < 0:
        raise ValueError(f"trial index {index} is negative")
    return Trial(experiment, condition, obj, index, derive_seed(run_seed, "scenario", obj, index),
                 derive_seed(run_seed, "approach", obj, index))


def trials(experiment: str, n: int = TRIALS_PER_CELL, run_seed: int = 0,
           objects: tuple[str, ...] | None = None, conditions: tuple[str, ...] | None = None) -> list[Trial]:
    """Every trial of ``experiment``: ``n`` per (condition, object) (a condition's ``trials_scale`` times
    ``n`` on its own objects), interleaved so that the first trials already cover every condition and
    object (a run cut short stays balanced).

    Raises:
        ValueError: an unknown experiment, object or condition, or ``n`` < 1.
    """
    spec = experiment_of(experiment)
    if n < 1:
        raise ValueError(f"--trials {n}: at least one trial per object and condition")
    for o in objects or ():
        if o not in spec.objects:
            raise ValueError(f"object {o!r} is not one of {', '.join(spec.objects)} "
                             f"(experiment {experiment})")
    conds = [spec.condition(c) for c in (conditions or [c.name for c in spec.conditions])]
    cells = [(c, o) for o in (objects or spec.objects) for c in conds if o in (c.objects or spec.objects)]
    longest = max((c.trials_for(n) for c, _ in cells), default=0)
    return [make_trial(experiment, c.name, o, k, run_seed) for k in range(longest) for c, o in cells
            if k < c.trials_for(n)]


def trial_by_id(trial_id: str, run_seed: int) -> Trial:
    """The trial named ``experiment/condition/object/index`` (as :attr:`Trial.id`) of the run ``run_seed``."""
    parts = trial_id.split("/")
    if len(parts) != 4 or not parts[3].isdigit():
        raise ValueError(f"trial id {trial_id!r}: expected experiment/condition/object/index, "
                         "e.g. grasp/robust+error/stapler/03")
    experiment, condition, obj, index = parts
    if experiment not in SPECS:
        raise ValueError(f"trial id {trial_id!r}: no experiment {experiment!r}")
    return make_trial(experiment, condition, obj, int(index), run_seed)
