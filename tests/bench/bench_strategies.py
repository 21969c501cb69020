"""Benchmark (``make bench``): one in-process empty_box run per approach-vector strategy (Sec. 3.4.3).

The same seed for each, the supervisor of :mod:`services.experiment.empty_box` ending a run once the box is
empty (the chapter's Table 3.6 gives attempts and time per strategy: vision 7.1 / 101 s, random 30.5 / 284 s,
exploration 32.8 / 335 s).  Prints wall and sim time, attempts and objects removed per strategy, and the
blind strategies' times against vision's.  Tens of minutes on two shared cores; ``MP_BENCH_STRATEGIES``
(comma separated) runs fewer.
"""

from __future__ import annotations

import os
import sys

from services.experiment.empty_box import run_empty_box

SEED = 1
STRATEGIES = ("vision", "random", "exploration")


def run() -> dict:
    chosen = [s for s in os.environ.get("MP_BENCH_STRATEGIES", ",".join(STRATEGIES)).split(",") if s]
    out: dict = {}
    wall: dict[str, float] = {}
    for strategy in chosen:
        r = run_empty_box(SEED, strategy)
        wall[strategy] = r["wall_s"]
        tag = f"empty_box seed {SEED} {strategy}"
        out[f"{tag}: wall time, s"] = r["wall_s"]
        out[f"{tag}: sim time, s"] = r["sim_s"]
        out[f"{tag}: attempts"] = r["attempts"]
        out[f"{tag}: objects removed of {r['objects']}"] = r["removed"]
        print(f"  {tag}: {r['outcome']} ({r['message'][:100]})", flush=True)
    for strategy in chosen:
        if strategy != "vision" and "vision" in wall:
            out[f"{strategy} / vision wall time (x)"] = wall[strategy] / wall["vision"]
    return out


if __name__ == "__main__":
    for k, v in run().items():
        print(f"  {k:62s} {v:12.3f}" if isinstance(v, float) else f"  {k:62s} {v!s:>12}")
    sys.exit(0)
