"""Smoke test of tests/bench/bench_primitives.py (``make bench``): its grasp part runs and reports rates."""

from __future__ import annotations

import numpy as np
import pytest

from tests.bench import bench_primitives, run_all


@pytest.mark.slow  # ~66 s of wall time here: `make test` kept under 15 min
def test_grasp_vs_naive_part_runs_with_one_approach():
    out = bench_primitives.grasp_success_rates(n=1)
    what = "grasp_cylinder"
    assert out[f"{what}: approaches"] == 1
    for label in ("grasp", "naive_grasp"):
        for key in ("successes", "success rate", "events", "mean sim s per attempt",
                    "mean wall s per attempt"):
            assert f"{what}: {label} {key}" in out, sorted(out)
        assert 0.0 <= out[f"{what}: {label} success rate"] <= 1.0
        assert out[f"{what}: {label} mean sim s per attempt"] > 0
    assert ("manipulation primitives (lockstep rate per primitive, robust vs naive grasp)",
            "tests.bench.bench_primitives") in run_all.BENCHES


def test_the_approach_errors_are_the_chapters_and_repeat():
    a, b = bench_primitives.approach_errors(20), bench_primitives.approach_errors(20)
    for (pa, ra), (pb, rb) in zip(a, b, strict=True):
        assert (pa == pb).all() and (ra == rb).all()
        assert (abs(pa) <= bench_primitives.POS_ERROR_M).all()
        assert np.abs(ra @ ra.T - np.eye(3)).max() < 1e-12
    signs = {tuple(p > 0) for p, _ in a}
    assert len(signs) > 1  # both signs are drawn
