"""The primitive interface: parameters (validation naming field and value), registry, and the
in-process harness running a primitive against the real simulated cell."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from services.executor.primitive import (
    BaseEvent,
    Commands,
    CommonParams,
    Outcome,
    ParamError,
    Primitive,
    Registry,
    Tick,
    make_params,
    param,
    param_schema,
)

FORCE_TOL_N = 2.0  # peak force may pass the threshold by at most this much at 5 mm/s


@dataclasses.dataclass(frozen=True)
class DownParams:
    force_threshold_n: float = param(2.0, unit="N", lo=0.1, hi=50.0, doc="stop above this force")
    velocity_m_s: float = param(0.005, unit="m/s", lo=0.0001, hi=0.1)
    direction: tuple[float, ...] = param((0.0, 0.0, -1.0), length=3, lo=-1.0, hi=1.0)


class Down(Primitive):
    """A guarded move in the base frame: the smallest primitive, for the harness test."""
    name = "down"
    implementation = "down_test"
    Params = DownParams
    events = (*(e.value for e in BaseEvent), "contact")

    def update(self, tick: Tick) -> Commands | Outcome:
        force = float(np.linalg.norm(tick.arm.wrench_base[:3]))
        self.measurements["force_n"] = force
        if force >= self.params.force_threshold_n:
            return Outcome(event="contact", measurements={"force_n": force},
                           outputs={"contact_pose": tick.arm.ee_pose})
        v = np.array(self.params.direction) * self.params.velocity_m_s
        return Commands(twist=(*v.tolist(), 0.0, 0.0, 0.0))


def test_params_are_validated_by_name_and_range():
    p = make_params(DownParams, {"force_threshold_n": 3})
    assert p.force_threshold_n == 3.0 and p.direction == (0.0, 0.0, -1.0)
    with pytest.raises(ParamError, match=r"force_threshold_n = 80 N is out of range \[0.1, 50.0\]"):
        make_params(DownParams, {"force_threshold_n": 80})
    with pytest.raises(ParamError, match="unknown parameter.*'force'.*valid"):
        make_params(DownParams, {"force": 1.0})
    with pytest.raises(ParamError, match="direction.*expected 3 values"):
        make_params(DownParams, {"direction": [0, 1]})
    with pytest.raises(ParamError, match="not a finite number"):
        make_params(DownParams, {"velocity_m_s": float("nan")})
    with pytest.raises(ParamError, match="expected a number"):
        make_params(DownParams, {"velocity_m_s": "fast"})
    schema = {s["name"]: s for s in param_schema(DownParams)}
    assert schema["force_threshold_n"] == {"name": "force_threshold_n", "type": "float", "unit": "N",
                                           "default": 2.0, "min": 0.1, "max": 50.0, "choices": [],
                                           "doc": "stop above this force"}


def test_registry_names_the_valid_primitives():
    reg = Registry()
    reg.register(Down)
    with pytest.raises(KeyError, match=r"unknown primitive 'grsp'; this embodiment has: \['down'\]"):
        reg.get("grsp")
    with pytest.raises(ValueError, match="registered twice"):
        reg.register(Down)
    with pytest.raises(ParamError, match="timeout_s"):
        reg.create("down", {"timeout_s": -1}, embodiment=None)
    prim = reg.create("down", {"timeout_s": 5.0, "force_threshold_n": 2.5}, embodiment=None)
    assert prim.common == CommonParams(timeout_s=5.0) and prim.params.force_threshold_n == 2.5


@pytest.mark.slow  # ~53 s of wall time here: `make test` kept under 15 min
def test_harness_runs_a_primitive_against_the_real_cell():
    from services.executor.harness import InProcessCell

    cell = InProcessCell("empty")
    reg = Registry()
    reg.register(Down)
    prim = reg.create("down", {"timeout_s": 40.0}, cell.embodiment("right"))
    z0 = cell.tick_of("right").arm.ee_pose[2]
    run = cell.run("right", prim)
    assert run.outcome.event == "contact", run.outcome
    z1 = run.outcome.outputs["contact_pose"][2]
    assert z1 < z0 - 0.05  # it went down to the table
    forces = [np.linalg.norm(t.arm.wrench_base[:3]) for t in run.ticks]
    assert max(forces) < 2.0 + FORCE_TOL_N
    cell.settle(0.1)
    assert np.linalg.norm(cell.tick_of("right").arm.qd) < 1e-3  # left stopped


def test_off_tick_work_is_open_until_its_future_is_done():
    import concurrent.futures
    import threading

    from services.executor.queries import OffTick
    work = OffTick()
    assert not work.busy() and work.wait_idle(0.0)
    f: concurrent.futures.Future = concurrent.futures.Future()
    assert work.track(f) is f
    assert work.busy() and not work.wait_idle(0.05)
    threading.Timer(0.05, f.set_result, args=(1,)).start()
    assert work.wait_idle(5.0) and not work.busy()
    done: concurrent.futures.Future = concurrent.futures.Future()
    done.set_exception(RuntimeError("failed at once"))
    work.track(done)  # already done: never counted as open
    assert not work.busy()

