"""Building the sim's model: a cell (by name or MJCF path) with a scenario's objects and caps.

This is the one place the sim touches ``common.cell``, ``common.scenario`` and ``common.caps``.
"""

from __future__ import annotations

from pathlib import Path

import mujoco

from common import caps as caps_mod
from common import scenario as scenario_mod
from common.cell import build_cell

#: The scenario without objects; valid even when no scenario file defines it.
EMPTY = "empty"


def available() -> list[str]:
    """Names of the scenarios the sim can load (``models/scenarios/*.yaml``, and ``empty``)."""
    return sorted(set(scenario_mod.list_scenarios()) | {EMPTY})


def check_scenario(name: str) -> str | None:
    """None if ``name`` is a scenario, else an error naming the valid ones."""
    valid = available()
    if isinstance(name, str) and name in valid:
        return None
    return f"unknown scenario {name!r}; valid scenarios: {', '.join(valid)}"


def _is_path(cell: str) -> bool:
    return cell.endswith(".xml") or Path(cell).is_file()


def _draw(name: str, seed: int, spec: mujoco.MjSpec | None, cell: str) -> scenario_mod.Scenario | None:
    """The drawn scenario, or None for ``empty`` when no file defines it.

    The table is that of ``spec`` when given (an MJCF file), else that of the named cell.

    Raises:
        ValueError: unknown scenario (naming the valid ones), or one that cannot be drawn.
    """
    error = check_scenario(name)
    if error:
        raise ValueError(error)
    if name == EMPTY and EMPTY not in scenario_mod.list_scenarios():
        return None
    if spec is not None:
        return scenario_mod.load_scenario(name, seed=seed, table=scenario_mod.table_of_spec(spec))
    return scenario_mod.load_scenario(name, seed=seed, cell=cell)


def build(cell: str, scenario: str | None = None, seed: int = 0):
    """Compile the cell with a scenario.

    Args:
        cell: cell model name (``models/<cell>.xml``, hands attached by ``common.cell``) or an MJCF
            path (a test fixture; its table comes from its ``table_top``/``table_reach`` numerics).
        scenario: scenario name, None for ``empty``.
        seed: seed of the scenario's draw.

    Returns:
        (MjModel, scenario name, ``common.caps.CapMechanism`` or None when there are no caps).

    Raises:
        ValueError: unknown scenario, or one that does not fit the cell.
        FileNotFoundError: no such cell model.
    """
    name = EMPTY if scenario is None else scenario
    if _is_path(cell):
        spec = mujoco.MjSpec.from_file(str(cell))
        drawn = _draw(name, seed, spec, cell)
        if drawn is not None:
            scenario_mod.add_objects(spec, drawn)
        model = spec.compile()
    else:
        model = build_cell(cell, _draw(name, seed, None, cell))
    return model, name, make_caps(model)


def make_caps(model: mujoco.MjModel) -> caps_mod.CapMechanism | None:
    """The screw-cap mechanism of a model with bottles, else None."""
    return caps_mod.CapMechanism(model) if caps_mod.cap_instances(model) else None
