"""``make bench``: every benchmark of the project, measured in one run, printed with their ratios.

This machine is shared and noisy: compare ratios measured in the same run, not
absolute figures across runs.
"""

from __future__ import annotations

import importlib
import sys
import time

BENCHES = [
    ("simulation (physics, camera)", "tests.bench.bench_sim"),
    ("distributed cell (lockstep rate, realtime latency)", "tests.bench.bench_cell"),
    ("recorder", "services.recorder.bench"),
    ("manipulation primitives (lockstep rate per primitive, robust vs naive grasp)",
     "tests.bench.bench_primitives"),
    ("make demo (one empty_box run of the whole cell, vision strategy)", "tests.bench.bench_demo"),
    ("empty_box per approach-vector strategy (in process, one seed)", "tests.bench.bench_strategies"),
    ("mp experiment grasp (trials per wall minute on 1 and 2 cells, real-time factor)",
     "tests.bench.bench_experiment"),
]


def _print(results: dict) -> None:
    for k, v in results.items():
        print(f"  {k:62s} {v:12.3f}" if isinstance(v, float) else f"  {k:62s} {v!s:>12}")


def main() -> int:
    failed = 0
    for title, module in BENCHES:
        print(f"== {title} ({module})", flush=True)
        t0 = time.time()
        try:
            mod = importlib.import_module(module)
            _print(mod.run())
        except Exception as e:  # one broken bench must not hide the others' figures
            failed += 1
            print(f"  FAILED: {type(e).__name__}: {e}")
        print(f"  ({time.time() - t0:.0f} s)", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
