"""Results of a run: ``results.json`` (one record per trial), ``report.md`` beside the chapter's own figures,
and PNG plots like the chapter's (Fig. 3.16).

The chapter's numbers are copied from its text (Sec. 3.4.1, Table 3.3) into :data:`CHAPTER_TABLE_3_3`;
its per-object bars (Fig. 3.16) are not in the text, only what the discussion says of them
(:data:`CHAPTER_FIG_3_16_NOTES`).
"""

from __future__ import annotations

import json
import math
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

from services.experiment import protocol

RESULTS_FILE = "results.json"
REPORT_FILE = "report.md"
FORMAT = 1

#: Table 3.3 (Sec. 3.4.1): "Grasping experiments overall results after 100 attempts":
#: condition -> (stable grasps, failures).
CHAPTER_TABLE_3_3 = {"naive": (88, 12), "robust": (99, 1), "naive+error": (19, 81), "robust+error": (59, 41)}
#: What the text says of Fig. 3.16 (the bars themselves are only in the figure).
CHAPTER_FIG_3_16_NOTES = (
    "Under controlled conditions both controllers are able to perform 10 successful grasps out of 10 "
    "attempts on eight of the objects.",
    "For some objects, e.g. speaker and weight, the performance of the naive controller is dramatically "
    "reduced (5/20) while the robust controller keeps its good performance almost intact (19/20).",
    "Under error conditions the performance of the naive controller drops to 19% while the robust "
    "primitive holds a 59% of robust grasps achieved.",
)
#: Outcomes that are the trial's verdict (the rest: ``error``, a trial that could not be run).
VERDICTS = ("stable", "moved_in_hand", "not_lifted", "lift_failed", "approach_failed", "no_approach")


def record(trial: protocol.Trial, run_seed: int, result: dict[str, Any], attempts: int) -> dict[str, Any]:
    """One trial's record: what it was (experiment, condition, object, seeds), how it ended (outcome,
    success, metrics, steps), where its trace is, and how many times it was started (``attempts``: 1 plus
    the restarts of its cell under it)."""
    spec = trial.spec
    return {"id": trial.id, "experiment": trial.experiment, "condition": trial.condition,
            "object": trial.object, "index": trial.index, "run_seed": run_seed,
            "seed": trial.scenario_seed, "approach_seed": trial.approach_seed, "scenario": trial.scenario,
            "primitive": spec.primitive, "error": spec.error, "params": spec.params_dict(),
            "outcome": result["outcome"], "success": bool(result["success"]),
            "metrics": result.get("metrics", {}), "steps": result.get("steps", []),
            "trace": result.get("trace"), "cell": result.get("cell"), "attempts": attempts,
            "restarts": max(attempts - 1, 0), "message": result.get("message", "")}


def error_record(trial: protocol.Trial, run_seed: int, message: str, attempts: int) -> dict[str, Any]:
    """The record of a trial that could not be run (its cell died ``attempts`` times under it)."""
    return record(trial, run_seed, {"outcome": "error", "success": False, "message": message}, attempts)


def save(path: Path, header: dict[str, Any], records: list[dict[str, Any]]) -> None:
    """Write ``results.json`` whole (a temporary file renamed: a reader never sees half of it)."""
    doc = {"format": FORMAT, **header, "trials": sorted(records, key=lambda r: r["id"])}
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1, default=_jsonable) + "\n")
    tmp.replace(path)


def _jsonable(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if hasattr(v, "tolist"):
        return v.tolist()
    raise TypeError(f"{type(v).__name__} is not JSON serialisable")


def load(path: Path) -> dict[str, Any]:
    """A results file; ValueError naming what is wrong with it."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: cannot read results: {e}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("trials"), list):
        raise ValueError(f"{path}: not a results file (no 'trials' list)")
    for i, r in enumerate(doc["trials"]):
        missing = [k for k in ("id", "experiment", "condition", "object", "seed", "outcome", "success",
                               "metrics", "trace") if k not in r]
        if missing:
            raise ValueError(f"{path}: trial {i} ({r.get('id', '?')}) lacks {', '.join(missing)}")
    return doc


# ------------------------------------------------------------------ summaries


def tally(records: list[dict[str, Any]]) -> dict[str, dict[str, int]]:
    """condition -> {stable, failures, errors, n} (errors: trials that could not be run; not failures)."""
    out: dict[str, dict[str, int]] = defaultdict(lambda: {"stable": 0, "failures": 0, "errors": 0, "n": 0})
    for r in records:
        t = out[r["condition"]]
        t["n"] += 1
        if r["outcome"] == "error":
            t["errors"] += 1
        elif r["success"]:
            t["stable"] += 1
        else:
            t["failures"] += 1
    return dict(out)


def per_object(records: list[dict[str, Any]]) -> dict[str, dict[str, tuple[int, int]]]:
    """object -> condition -> (stable, judged trials)."""
    out: dict[str, dict[str, list[int]]] = defaultdict(lambda: defaultdict(lambda: [0, 0]))
    for r in records:
        if r["outcome"] == "error":
            continue
        c = out[r["object"]][r["condition"]]
        c[0] += int(bool(r["success"]))
        c[1] += 1
    return {o: {c: (v[0], v[1]) for c, v in cs.items()} for o, cs in out.items()}


def pct(stable: int, n: int) -> str:
    return f"{100.0 * stable / n:.0f}%" if n else "-"


def _conditions(experiment: str, records: list[dict[str, Any]]) -> list[str]:
    known = [c.name for c in protocol.EXPERIMENTS.get(experiment, ())]
    seen = {r["condition"] for r in records}
    return [c for c in known if c in seen] + sorted(seen - set(known))


def _objects(records: list[dict[str, Any]]) -> list[str]:
    seen = {r["object"] for r in records}
    return [o for o in protocol.OBJECTS if o in seen] + sorted(seen - set(protocol.OBJECTS))


def timing(records: list[dict[str, Any]]) -> dict[str, float]:
    """Mean wall and sim seconds per judged trial, and their ratio (real-time factor: sim s per wall s)."""
    judged = [r for r in records if r["outcome"] != "error" and r["metrics"].get("wall_s")]
    if not judged:
        return {}
    wall = sum(r["metrics"]["wall_s"] for r in judged) / len(judged)
    sim = sum(r["metrics"].get("sim_s") or 0.0 for r in judged) / len(judged)
    return {"wall_s": wall, "sim_s": sim, "rtf": sim / wall if wall > 0 else float("nan")}


# ------------------------------------------------------------------ report


def render_report(doc: dict[str, Any], plots: list[str] | None = None) -> str:
    """``report.md`` of a results document."""
    records = doc["trials"]
    experiment = doc.get("experiment") or (records[0]["experiment"] if records else "?")
    conds = _conditions(experiment, records)
    counts = tally(records)
    lines = [f"# Experiment `{experiment}`", ""]
    if doc.get("command"):
        lines += ["Made by:", "", f"    {doc['command']}", ""]
    t = timing(records)
    restarts = doc.get("restarts", sum(r.get("restarts", 0) for r in records))
    lines += [f"- trials: {len(records)}"
              + (f" of {doc['planned']}" if doc.get("planned") and doc["planned"] != len(records) else "")
              + f", on {doc.get('cells', '?')} cell(s); run seed {doc.get('run_seed', '?')}",
              f"- cell restarts (a cell that died under a trial, the trial run again): {restarts}",
              ]
    if t:
        lines.append(f"- per trial: {t['wall_s']:.1f} s wall, {t['sim_s']:.1f} s sim "
                     f"(real-time factor {t['rtf']:.2f})")
    if doc.get("wall_s"):
        lines.append(f"- run: {doc['wall_s'] / 60:.1f} min wall")
    lines += ["", _criterion(), ""]
    if experiment == "grasp":
        lines += _table_3_3(conds, counts)
        lines += _fig_3_16(records, conds)
    else:
        lines += _overall(conds, counts, f"Overall ({experiment})")
        lines += _per_object_table(records, conds)
    lines += _outcomes(records, conds)
    for p in plots or []:
        lines += [f"![{p}]({p})", ""]
    lines += ["Any trial runs again alone: `mp experiment "
              f"{experiment} --seed {doc.get('run_seed', 0)} --trial ID` (ID as in results.json, e.g. "
              f"`{records[0]['id'] if records else 'grasp/robust/cylinder/00'}`): the same object pose (the "
              "scenario seed) and the same approach seed (`approach_vector` draws its error from that seed "
              "and the sim stamp it starts at, so the error itself is recorded per trial, `error_m` and "
              "`error_deg`, not replayed).  Each trial's MCAP trace is `traces/<stem>.mcap` "
              "(`mp trace info FILE`).", ""]
    return "\n".join(lines)


def _criterion() -> str:
    return (f"Success (\"stable\", Sec. 3.4.1: the object, when lifted, does not move in the hand) is "
            f"measured from the sim's ground truth: after the grasp the hand rises "
            f"{protocol.LIFT_M * 100:.0f} cm and holds still {protocol.HOLD_S:g} s; the grasp is stable when "
            f"the object's origin, in the hand frame, stays within {protocol.STABLE_REL_M * 100:.0f} cm of "
            f"where it was when the lift began (the hand rising at least {protocol.LIFT_MIN_M * 100:.0f} cm)."
            "  The error condition adds `approach_vector`'s `sec_3_4_1` error: U(0, 5) cm on each axis and "
            "U(0, 15) deg about each axis, each with a random sign.")


def _table_3_3(conds: list[str], counts: dict) -> list[str]:
    lines = ["## Table 3.3: overall results", "",
             "| condition | stable | failures | %success | chapter: stable | failures | %success |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for c in conds:
        k = counts[c]
        ch = CHAPTER_TABLE_3_3.get(c)
        theirs = f"{ch[0]} | {ch[1]} | {pct(ch[0], sum(ch))}" if ch else "- | - | -"
        err = f" (+{k['errors']} not run)" if k["errors"] else ""
        rate = pct(k["stable"], k["stable"] + k["failures"])
        lines.append(f"| {c} | {k['stable']} | {k['failures']}{err} | {rate} | {theirs} |")
    return [*lines, "", "The chapter's figures are after 100 attempts per condition (10 objects x 10).", ""]


def _overall(conds: list[str], counts: dict, title: str) -> list[str]:
    lines = [f"## {title}", "", "| condition | stable | failures | %success |", "|---|---:|---:|---:|"]
    for c in conds:
        k = counts[c]
        rate = pct(k["stable"], k["stable"] + k["failures"])
        lines.append(f"| {c} | {k['stable']} | {k['failures']} | {rate} |")
    return [*lines, ""]


def _per_object_table(records: list[dict[str, Any]], conds: list[str]) -> list[str]:
    table = per_object(records)
    lines = ["## Per object (stable / trials)", "", "| object | " + " | ".join(conds) + " |",
             "|---|" + "---:|" * len(conds)]
    for o in _objects(records):
        cells = [f"{table[o][c][0]}/{table[o][c][1]}" if c in table.get(o, {}) else "-" for c in conds]
        lines.append(f"| {o} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def _fig_3_16(records: list[dict[str, Any]], conds: list[str]) -> list[str]:
    lines = ["## Fig. 3.16: per object", ""]
    lines += _per_object_table(records, conds)[2:]
    lines += ["The chapter's Fig. 3.16, as its text describes it (the bars are only in the figure):", ""]
    lines += [f"> {n}" for n in CHAPTER_FIG_3_16_NOTES]
    return [*lines, ""]


def _outcomes(records: list[dict[str, Any]], conds: list[str]) -> list[str]:
    by: dict[str, Counter] = defaultdict(Counter)
    for r in records:
        by[r["condition"]][r["outcome"]] += 1
    kinds = [k for k in (*VERDICTS, "error") if any(by[c][k] for c in conds)]
    lines = ["## Outcomes", "", "| condition | " + " | ".join(kinds) + " |", "|---|" + "---:|" * len(kinds)]
    for c in conds:
        lines.append(f"| {c} | " + " | ".join(str(by[c][k]) for k in kinds) + " |")
    return [*lines, "",
            "`moved_in_hand`: lifted but moved more than the threshold in the hand (slipped, turned, dropped "
            "during the lift); `not_lifted`: stayed on the table; `lift_failed`: the hand did not rise; "
            "`approach_failed` / `no_approach`: the hand never reached the approach vector / perception "
            "gave none; `error`: the trial could not be run.", ""]


# ------------------------------------------------------------------ plots


def plot(doc: dict[str, Any], out_dir: Path) -> list[str]:
    """PNG plots of a results document in ``out_dir``; their file names.

    ``grasp``: Fig. 3.16 (a) and (b), stable grasps per object of the naive (blue) and robust (red)
    controller without and with the error, and Table 3.3 as bars beside the chapter's.  ``ablation``: the
    success rate per condition.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    records = doc["trials"]
    experiment = doc.get("experiment") or (records[0]["experiment"] if records else "")
    table = per_object(records)
    objects = _objects(records)
    names: list[str] = []
    if experiment == "grasp":
        for tag, (naive, robust), title in (
                ("a", ("naive", "robust"), "Grasping performance without error"),
                ("b", ("naive+error", "robust+error"), "Grasping performance with error")):
            fig, ax = plt.subplots(figsize=(9, 4))
            x = range(len(objects))
            for off, cond, colour in ((-0.2, naive, "tab:blue"), (0.2, robust, "tab:red")):
                ax.bar([i + off for i in x], [table.get(o, {}).get(cond, (0, 0))[0] for o in objects], 0.4,
                       color=colour, label=cond)
            n = max((v[1] for cs in table.values() for v in cs.values()), default=0)
            ax.set_xticks(list(x), objects, rotation=30, ha="right")
            ax.set_ylabel(f"stable grasps (of {n})")
            ax.set_ylim(0, max(n, 1))
            ax.yaxis.set_major_locator(MaxNLocator(integer=True))
            ax.set_title(f"Fig. 3.16 ({tag}): {title}")
            ax.legend()
            fig.tight_layout()
            name = f"fig_3_16{tag}.png"
            fig.savefig(out_dir / name, dpi=100)
            plt.close(fig)
            names.append(name)
    counts = tally(records)
    conds = _conditions(experiment, records)
    fig, ax = plt.subplots(figsize=(8, 4))
    ours = [100.0 * counts[c]["stable"] / max(counts[c]["stable"] + counts[c]["failures"], 1) for c in conds]
    if experiment == "grasp":
        theirs = [pct_value(CHAPTER_TABLE_3_3.get(c)) for c in conds]
        ax.bar([i - 0.2 for i in range(len(conds))], ours, 0.4, label="this run", color="tab:green")
        ax.bar([i + 0.2 for i in range(len(conds))], theirs, 0.4, label="chapter (Table 3.3)",
               color="tab:gray")
        ax.legend()
        name = "table_3_3.png"
    else:
        ax.bar(range(len(conds)), ours, 0.6, color="tab:green")
        name = f"{experiment}.png"
    ax.set_xticks(range(len(conds)), conds, rotation=20, ha="right")
    ax.set_ylabel("% stable grasps")
    ax.set_ylim(0, 100)
    ax.set_title(f"{experiment}: success rate per condition")
    fig.tight_layout()
    fig.savefig(out_dir / name, dpi=100)
    plt.close(fig)
    names.append(name)
    return names


def pct_value(pair: tuple[int, int] | None) -> float:
    return 100.0 * pair[0] / sum(pair) if pair else 0.0


def write_report(out_dir: Path) -> Path:
    """``report.md`` and the plots of ``out_dir/results.json``; the report's path."""
    doc = load(out_dir / RESULTS_FILE)
    names = plot(doc, out_dir)
    path = out_dir / REPORT_FILE
    path.write_text(render_report(doc, names))
    return path


def now_iso() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
