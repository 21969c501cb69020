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

import numpy as np

from common.geometry import quat_to_rot
from services.executor.primitives.perception import FINGERTIP_M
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
#: Tables 3.4 and 3.5 (Sec. 3.4.2), as the chapter prints them: condition -> (success rate, cap unscrewed
#: rate, time s, twist moves).
CHAPTER_TABLE_3_4 = {"not_reactive": ("70/80 (87.5%)", "75/80 (93.8%)", 156.47, 8.98),
                     "reactive": ("71/80 (88.6%)", "78/80 (97.5%)", 172.42, 10.06)}
CHAPTER_TABLE_3_5 = {"not_reactive+noise": ("9/15 (60.0%)", "10/15 (66.7%)", 57.5, 3.4),
                     "reactive+noise": ("12/15 (80.0%)", "13/15 (86.7%)", 66.9, 3.77)}
#: Outcomes that are the trial's verdict (the rest: ``error``, a trial that could not be run).
GRASP_VERDICTS = ("stable", "moved_in_hand", "not_lifted", "lift_failed", "approach_failed", "no_approach")
UNSCREW_VERDICTS = ("cap_placed", "cap_unscrewed", "cap_on", "no_bottle", "no_cap", "approach_failed")
BOX_VERDICTS = ("emptied", "not_emptied")
VERDICTS = tuple(dict.fromkeys(GRASP_VERDICTS + UNSCREW_VERDICTS + BOX_VERDICTS))
#: Table 3.6 (Sec. 3.4.3), "averaged results after 10 runs of each strategy": strategy -> (attempts, time s,
#: success rate %).
CHAPTER_TABLE_3_6 = {"random": (30.5, 284.1, 100.0), "exploration": (32.8, 334.8, 100.0),
                     "vision": (7.1, 101.4, 100.0)}
#: The right hand's fingertips below its frame along the approach, open (m; the Barrett-like hand's, the
#: length ``approach_vector`` places ``clearance_m`` over the object).
GRASP_FINGERTIP_M = FINGERTIP_M["barrett"]
#: Bands of the approach's offset from the object (m) in the report's breakdown of the error conditions.
OFFSET_BANDS_M = (0.0, 0.02, 0.04, 0.06)
#: The unscrew outcomes in which the cap came off its thread.
UNSCREWED = ("cap_placed", "cap_unscrewed")


def record(trial: protocol.Trial, run_seed: int, result: dict[str, Any], attempts: int) -> dict[str, Any]:
    """One trial's record: what it was (experiment, condition, object, seeds), how it ended (outcome,
    success, metrics, steps), where its trace is, and how many times it was started (``attempts``: 1 plus
    the restarts of its cell under it)."""
    spec = trial.spec
    return {"id": trial.id, "experiment": trial.experiment, "condition": trial.condition,
            "object": trial.object, "index": trial.index, "run_seed": run_seed,
            "seed": trial.scenario_seed, "approach_seed": trial.approach_seed, "scenario": trial.scenario,
            "primitive": spec.primitive, "error": spec.error, "error_about": spec.error_about,
            "params": spec.params_dict(),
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


#: The experiments reported with Table 3.3 and Fig. 3.16: grasp, and its error conditions turned about the
#: object (their figures beside the chapter's error conditions).
GRASP_TABLES = ("grasp", "grasp_error_at_object")


def _conditions(experiment: str, records: list[dict[str, Any]]) -> list[str]:
    known = [c.name for c in protocol.EXPERIMENTS.get(experiment, ())]
    seen = {r["condition"] for r in records}
    return [c for c in known if c in seen] + sorted(seen - set(known))


def _objects(records: list[dict[str, Any]]) -> list[str]:
    seen = {r["object"] for r in records}
    known = list(dict.fromkeys(o for e in protocol.SPECS.values() for o in e.objects))
    return [o for o in known if o in seen] + sorted(seen - set(known))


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
    parts = doc.get("parts") or []
    if len(parts) > 1:  # a run gone on with (--resume), perhaps on newer code
        lines += [f"Made in {len(parts)} parts (`--resume`):", ""]
        for i, part in enumerate(parts, 1):
            lines += [f"{i}. {part.get('trials', '?')} trials, started {part.get('started', '?')}, at commit "
                      f"`{part.get('commit') or '?'}`:", "", f"       {part.get('command', '?')}", ""]
    elif doc.get("command"):
        lines += ["Made by:", "", f"    {doc['command']}", ""]
        if doc.get("commit"):
            lines += [f"at commit `{doc['commit']}`.", ""]
    t = timing(records)
    restarts = doc.get("restarts", sum(r.get("restarts", 0) for r in records))
    lines += [f"- trials: {len(records)}"
              + (f" of {doc['planned']}" if doc.get("planned") and doc["planned"] != len(records) else "")
              + f", on {doc.get('cells', '?')} cell(s); run seed {doc.get('run_seed', '?')}; control period "
              + f"{doc.get('period_ms', protocol.PERIOD_MS)} ms",
              f"- cell restarts (a cell that died under a trial, the trial run again): {restarts}",
              ]
    if t:
        lines.append(f"- per trial: {t['wall_s']:.1f} s wall, {t['sim_s']:.1f} s sim "
                     f"(real-time factor {t['rtf']:.2f})")
    if doc.get("wall_s"):
        lines.append(f"- run: {doc['wall_s'] / 60:.1f} min wall")
    lines += ["", _criterion(experiment), ""]
    if experiment == "unscrew":
        lines += _unscrew_tables(records, conds)
    elif experiment == "empty_box":
        lines += _box_tables(records, conds)
    elif experiment in GRASP_TABLES:
        lines += _table_3_3(conds, counts)
        lines += _fig_3_16(records, conds)
        lines += _by_offset(records, conds)
    else:
        lines += _overall(conds, counts, f"Overall ({experiment})")
        lines += _per_object_table(records, conds)
    lines += _outcomes(records, conds)
    for p in plots or []:
        lines += [f"![{p}]({p})", ""]
    lines += ["Any trial runs again alone: `mp experiment "
              f"{experiment} --seed {doc.get('run_seed', 0)} --trial ID` (ID as in results.json, e.g. "
              f"`{records[0]['id'] if records else 'grasp/robust/cylinder/00'}`): the same object pose (the "
              "scenario seed) and the same approach error, drawn from the trial's approach seed (runs made "
              "before Dec. 22, 2026 drew it with the sim's stamp as well, and do not replay it; every run "
              "records it in the look's outputs, `error_m` and `error_rad`).  Each trial's MCAP trace is "
              "`traces/<stem>.mcap` "
              "(`mp trace info FILE`).", ""]
    return "\n".join(lines)


def _criterion(experiment: str) -> str:
    if experiment == "empty_box":
        return ("Sec. 3.4.3's measures: *attempts*, the grasp attempts of a run; *time*, its sim seconds "
                "from the reset to the end; *success*, the box empty at the end (the truth: no object's "
                "middle, the centre of its bounding box, inside the box).  The plan "
                "`plans/empty_box.yaml` runs with each strategy; a "
                "supervisor (the harness, reading the truth between the plan's nodes, never passing it to"
                " the plan) ends the run once the box is empty, as the chapter's human supervisor does "
                "for the random strategy.  Each run's layout is the scenario `empty_box` drawn with the "
                "trial's seed.")
    if experiment == "unscrew":
        return ("Sec. 3.4.2's measures, from the sim's ground truth: *cap unscrewed* when the cap came "
                "off its thread (the sim's cap mechanism frees it), after the unscrew or at the end; "
                "*success* when the robot also put it on the table itself: let go within "
                f"{protocol.CAP_ON_TABLE_TOL_M * 100:.0f} cm of the table top, within "
                f"{protocol.CAP_PLACE_TOL_M * 100:.0f} cm of where the hand carried it and "
                f"{protocol.CAP_AWAY_M * 100:.0f} cm at least from the bottle.  *Time*: the unscrew "
                "primitive's execution (sim s); *moves*: its twists.  The bottle stands on the table's left "
                "half held by a fixture (the scenario `held_bottle_<k>`, a stiff weld: 0.4 mm under 5 N) in "
                "place of the chapter's left hand; perception finds the bottle (`detect_objects`) and its "
                "cap (`detect_cap`, the top part of the cluster); the right arm comes over the cap, unscrews "
                "it, carries it over the table's right half, places and releases it.  The noise condition "
                "adds `detect_cap`'s `sec_3_4_2` noise to the cap's approach: U(-1.5, 1.5) cm on each axis.")
    return (f"Success (\"stable\", Sec. 3.4.1: the object, when lifted, does not move in the hand) is "
            f"measured from the sim's ground truth: after the grasp the hand rises "
            f"{protocol.LIFT_M * 100:.0f} cm and holds still {protocol.HOLD_S:g} s; the grasp is stable when "
            f"the object's origin, in the hand frame, stays within {protocol.STABLE_REL_M * 100:.0f} cm of "
            f"where it was when the lift began (the hand rising at least {protocol.LIFT_MIN_M * 100:.0f} cm)."
            "  The error condition adds `approach_vector`'s `sec_3_4_1` error: U(0, 5) cm on each axis and "
            "U(0, 15) deg about each axis, each with a random sign, "
            + ("the rotation turning the hand about the point on its axis nearest the object's centroid "
               "(`error_about: object`; the draws are the `grasp` experiment's, trial by trial)."
               if experiment == "grasp_error_at_object" else
               "the rotation turning the hand about its own origin, the palm (`error_about: hand`; the "
               "chapter does not say about which point).")
            )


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


def unscrew_summary(records: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """condition -> {n, success, unscrewed, time_s, moves} (means over the judged trials; errors left out)."""
    out: dict[str, dict[str, float]] = {}
    by: dict[str, list] = defaultdict(list)
    for r in records:
        if r["outcome"] != "error":
            by[r["condition"]].append(r)
    for c, rs in by.items():
        times = [r["metrics"]["time_s"] for r in rs if r["metrics"].get("time_s") is not None]
        moves = [r["metrics"]["twist_moves"] for r in rs if r["metrics"].get("twist_moves") is not None]
        out[c] = {"n": len(rs), "success": sum(bool(r["success"]) for r in rs),
                  "unscrewed": sum(r["outcome"] in UNSCREWED for r in rs),
                  "time_s": sum(times) / len(times) if times else math.nan,
                  "moves": sum(moves) / len(moves) if moves else math.nan}
    return out


def _frac(k: float, n: float) -> str:
    return f"{k:.0f}/{n:.0f} ({100.0 * k / n:.1f}%)" if n else "-"


def _unscrew_tables(records: list[dict[str, Any]], conds: list[str]) -> list[str]:
    summary = unscrew_summary(records)
    lines: list[str] = []
    for title, chapter in (("Table 3.4: the eight bottles", CHAPTER_TABLE_3_4),
                           ("Table 3.5: bottle 2 with the extra noise", CHAPTER_TABLE_3_5)):
        noisy = chapter is CHAPTER_TABLE_3_5
        others = [c for c in conds if c not in CHAPTER_TABLE_3_4 and c not in CHAPTER_TABLE_3_5
                  and c.endswith("+noise") == noisy]
        rows = [*chapter, *others]
        if not any(c in summary for c in rows):
            continue
        lines += [f"## {title}", "",
                  "| condition | success | cap unscrewed | time (s) | moves | chapter: success "
                  "| cap unscrewed | time (s) | moves |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for c in rows:
            k = summary.get(c)
            ours = (f"{_frac(k['success'], k['n'])} | {_frac(k['unscrewed'], k['n'])} | {k['time_s']:.1f} | "
                    f"{k['moves']:.2f}") if k else "- | - | - | -"
            ch = chapter.get(c)
            theirs = f"{ch[0]} | {ch[1]} | {ch[2]} | {ch[3]}" if ch else "- | - | - | -"
            lines.append(f"| {c} | {ours} | {theirs} |")
        lines.append("")
    lines += ["## Fig. 3.20 to 3.23: per bottle", "",
              "success / cap unscrewed / mean time (s) / mean moves, per condition:", "",
              "| bottle | " + " | ".join(conds) + " |", "|---|" + "---:|" * len(conds)]
    for o in _objects(records):
        cells = []
        for c in conds:
            rs = [r for r in records if r["object"] == o and r["condition"] == c and r["outcome"] != "error"]
            k = unscrew_summary(rs).get(c)
            cells.append(f"{k['success']:.0f}/{k['unscrewed']:.0f}/{k['n']:.0f}, {k['time_s']:.0f} s, "
                         f"{k['moves']:.1f}" if k else "-")
        lines.append(f"| {o} | " + " | ".join(cells) + " |")
    return [*lines, "", "(cells: placed / unscrewed / trials, time, moves)", ""]


def box_summary(records: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """strategy -> {n, emptied, attempts, time_s} (means over the judged runs)."""
    by: dict[str, list] = defaultdict(list)
    for r in records:
        if r["outcome"] != "error":
            by[r["condition"]].append(r)
    return {c: {"n": len(rs), "emptied": sum(r["outcome"] == "emptied" for r in rs),
                "attempts": sum(r["metrics"]["attempts"] for r in rs) / len(rs),
                "time_s": sum(r["metrics"]["time_s"] for r in rs) / len(rs),
                "removed": sum(r["metrics"]["removed"] for r in rs) / len(rs)} for c, rs in by.items()}


def attempts_per_object(records: list[dict[str, Any]]) -> dict[str, dict[int, tuple[float, float, int]]]:
    """Fig. 3.27: strategy -> objects remaining -> (mean, std, runs) of the attempts made while that many
    were in the box, over the runs that took one out from there."""
    out: dict[str, dict[int, list[int]]] = defaultdict(lambda: defaultdict(list))
    for r in records:
        if r["outcome"] == "error":
            continue
        tries: Counter = Counter()
        out_from: set[int] = set()
        for before, removed in r["metrics"].get("per_attempt", []):
            tries[before] += 1
            if removed:
                out_from.add(before)
        for m in out_from:
            out[r["condition"]][m].append(tries[m])
    stats = {}
    for c, by_m in out.items():
        stats[c] = {}
        for m, v in by_m.items():
            mean = sum(v) / len(v)
            std = math.sqrt(sum((x - mean) ** 2 for x in v) / len(v))
            stats[c][m] = (mean, std, len(v))
    return stats


def _box_tables(records: list[dict[str, Any]], conds: list[str]) -> list[str]:
    summary = box_summary(records)
    lines = ["## Table 3.6: averaged results", "",
             "| strategy | runs | attempts | time (s) | success | objects out | chapter: attempts | time (s) "
             "| success |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for c in [*CHAPTER_TABLE_3_6, *(c for c in conds if c not in CHAPTER_TABLE_3_6)]:
        k = summary.get(c)
        ours = (f"{k['n']} | {k['attempts']:.1f} | {k['time_s']:.1f} | {pct(k['emptied'], k['n'])} | "
                f"{k['removed']:.1f}") if k else "0 | - | - | - | -"
        ch = CHAPTER_TABLE_3_6.get(c)
        theirs = f"{ch[0]} | {ch[1]} | {ch[2]:.0f}%" if ch else "- | - | -"
        lines.append(f"| {c} | {ours} | {theirs} |")
    stats = attempts_per_object(records)
    counts = sorted({m for by_m in stats.values() for m in by_m}, reverse=True)
    lines += ["", "## Fig. 3.27: attempts per object against objects remaining", "",
              "mean +- std (runs) of the attempts made while that many objects were in the box:", "",
              "| strategy | " + " | ".join(f"{m} left" for m in counts) + " |",
              "|---|" + "---:|" * len(counts)]
    for c in conds:
        cells = [f"{stats[c][m][0]:.1f} +- {stats[c][m][1]:.1f} ({stats[c][m][2]})" if m in stats.get(c, {})
                 else "-" for m in counts]
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    return [*lines, "", "The chapter's Fig. 3.27 gives these as bars (its text: the random strategy's "
            "standard deviation with one object left is 39.32 attempts).", ""]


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


def approach_offset_m(record: dict[str, Any]) -> float | None:
    """How far the trial's approach pointed from the object: the horizontal distance (m), at the height of
    the object's top, from the perceived centroid to the line along the approach through the open
    fingertips' centre (its error included); None for a trial without a look's outputs."""
    steps = record.get("steps") or []
    out = steps[0].get("outputs") if steps and steps[0].get("step") == "look" else None
    if not out or "approach" not in out or "centroid" not in out or "top_z" not in out:
        return None
    a = np.asarray(out["approach"], dtype=float)
    z = quat_to_rot(a[3:])[:, 2]
    if abs(z[2]) < 1e-6:
        return None
    tips = a[:3] + GRASP_FINGERTIP_M * z
    at_top = tips + (float(out["top_z"]) - tips[2]) / z[2] * z
    return float(np.linalg.norm(at_top[:2] - np.asarray(out["centroid"][:2], dtype=float)))


def _by_offset(records: list[dict[str, Any]], conds: list[str]) -> list[str]:
    """Success of the error conditions by how far the approach pointed from the object."""
    err = [c for c in conds if c.endswith("+error")]
    bands = [*zip(OFFSET_BANDS_M, (*OFFSET_BANDS_M[1:], math.inf), strict=True)]
    cells: dict[tuple[str, int], list[bool]] = defaultdict(list)
    for r in records:
        off = approach_offset_m(r) if r["condition"] in err else None
        if off is None or r["outcome"] in ("approach_failed", "no_approach", "error"):
            continue
        band = max(i for i, (lo, _) in enumerate(bands) if off >= lo)
        cells[(r["condition"], band)].append(bool(r["success"]))
    if not cells:
        return []
    name = [f"{lo * 100:.0f}-{hi * 100:.0f} cm" if hi < math.inf else f"{lo * 100:.0f} cm and more"
            for lo, hi in bands]
    lines = ["## Under the error: success by where the approach pointed", "",
             "| offset | " + " | ".join(err) + " |", "|---|" + "---:|" * len(err)]
    for i, label in enumerate(name):
        row = [f"{sum(cells[(c, i)])}/{len(cells[(c, i)])}" if cells[(c, i)] else "-" for c in err]
        lines.append(f"| {label} | " + " | ".join(row) + " |")
    return [*lines, "", "The offset: the horizontal distance, at the height of the object's top, from the "
            "perceived centroid to the line along the approach (its error included) through the open "
            "fingertips' centre; the trials that reached their approach.", ""]


def _outcomes(records: list[dict[str, Any]], conds: list[str]) -> list[str]:
    by: dict[str, Counter] = defaultdict(Counter)
    for r in records:
        by[r["condition"]][r["outcome"]] += 1
    kinds = [k for k in (*VERDICTS, "error") if any(by[c][k] for c in conds)]
    lines = ["## Outcomes", "", "| condition | " + " | ".join(kinds) + " |", "|---|" + "---:|" * len(kinds)]
    for c in conds:
        lines.append(f"| {c} | " + " | ".join(str(by[c][k]) for k in kinds) + " |")
    return [*lines, "", " ".join(OUTCOME_MEANINGS[k] for k in kinds if k in OUTCOME_MEANINGS), ""]


#: What each outcome means, for the report's legend.
OUTCOME_MEANINGS = {
    "stable": "`stable`: lifted and held still in the hand (success);",
    "moved_in_hand": "`moved_in_hand`: lifted but moved more than the threshold in the hand (slipped, "
                     "turned, dropped during the lift);",
    "not_lifted": "`not_lifted`: stayed on the table;",
    "lift_failed": "`lift_failed`: the hand did not rise (no lift to judge);",
    "approach_failed": "`approach_failed`: the hand never reached the approach (a collision or a planning "
                       "failure on the way);",
    "no_approach": "`no_approach`: perception gave none;",
    "cap_placed": "`cap_placed`: unscrewed and put on the table (success);",
    "cap_unscrewed": "`cap_unscrewed`: off its thread, not put down where carried;",
    "cap_on": "`cap_on`: still on its thread;",
    "no_bottle": "`no_bottle`: perception found no object;",
    "no_cap": "`no_cap`: perception found no cap;",
    "emptied": "`emptied`: no object left in the box (success);",
    "not_emptied": "`not_emptied`: objects left when the plan ended;",
    "error": "`error`: the trial could not be run.",
}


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
    if experiment == "unscrew":
        return _plot_unscrew(records, out_dir, plt)
    if experiment == "empty_box":
        return _plot_box(records, out_dir, plt)
    table = per_object(records)
    objects = _objects(records)
    counts = tally(records)
    conds = _conditions(experiment, records)
    names: list[str] = []
    if experiment in GRASP_TABLES:
        for tag, (naive, robust), title in (
                ("a", ("naive", "robust"), "Grasping performance without error"),
                ("b", ("naive+error", "robust+error"), "Grasping performance with error")):
            if naive not in conds and robust not in conds:  # (a run of some conditions only)
                continue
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
    fig, ax = plt.subplots(figsize=(8, 4))
    ours = [100.0 * counts[c]["stable"] / max(counts[c]["stable"] + counts[c]["failures"], 1) for c in conds]
    if experiment in GRASP_TABLES:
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


#: Fig. 3.20 to 3.23: file, title, the per-bottle value (of :func:`unscrew_summary`) and its axis label.
UNSCREW_FIGURES = (
    ("fig_3_20.png", "Fig. 3.20: task success rate per bottle", "success", "success rate (%)"),
    ("fig_3_21.png", "Fig. 3.21: cap unscrewed rate per bottle", "unscrewed", "cap unscrewed rate (%)"),
    ("fig_3_22.png", "Fig. 3.22: unscrew time per bottle", "time_s", "time (s, sim)"),
    ("fig_3_23.png", "Fig. 3.23: twist moves per bottle", "moves", "twist moves"),
)


def _plot_unscrew(records: list[dict[str, Any]], out_dir: Path, plt) -> list[str]:
    """Fig. 3.20 to 3.23 as the chapter draws them: per bottle, the reactive adaptation enabled (grey) and
    disabled (green), over the runs without the extra noise."""
    bottles = _objects([r for r in records if not r["condition"].endswith("+noise")])
    per = {o: unscrew_summary([r for r in records if r["object"] == o and r["outcome"] != "error"])
           for o in bottles}
    names = []
    for name, title, key, label in UNSCREW_FIGURES:
        fig, ax = plt.subplots(figsize=(9, 4))
        for off, cond, colour in ((-0.2, "reactive", "tab:gray"), (0.2, "not_reactive", "tab:green")):
            values = []
            for o in bottles:
                k = per[o].get(cond)
                v = math.nan if k is None else k[key]
                values.append(100.0 * v / k["n"] if k and key in ("success", "unscrewed") else v)
            ax.bar([i + off for i in range(len(bottles))], values, 0.4, color=colour,
                   label=f"{cond.replace('_', ' ')}")
        ax.set_xticks(range(len(bottles)), [o.replace("bottle_", "object ") for o in bottles])
        ax.set_ylabel(label)
        if key in ("success", "unscrewed"):
            ax.set_ylim(0, 100)
        ax.set_title(title)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out_dir / name, dpi=100)
        plt.close(fig)
        names.append(name)
    return names


def _plot_box(records: list[dict[str, Any]], out_dir: Path, plt) -> list[str]:
    """Fig. 3.27 (attempts per object against objects remaining, per strategy, with the std) and Table 3.6's
    attempts and times beside the chapter's."""
    stats = attempts_per_object(records)
    conds = _conditions("empty_box", records)
    counts = sorted({m for by_m in stats.values() for m in by_m}, reverse=True)
    fig, ax = plt.subplots(figsize=(8, 4))
    width = 0.8 / max(len(conds), 1)
    for i, c in enumerate(conds):
        xs = [j + (i - (len(conds) - 1) / 2) * width for j in range(len(counts))]
        ax.bar(xs, [stats.get(c, {}).get(m, (math.nan,))[0] for m in counts], width,
               yerr=[stats.get(c, {}).get(m, (0, 0))[1] for m in counts], capsize=3, label=c)
    ax.set_xticks(range(len(counts)), [str(m) for m in counts])
    ax.set_xlabel("objects remaining in the box")
    ax.set_ylabel("attempts to take one out")
    ax.set_title("Fig. 3.27: attempts per object")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out_dir / "fig_3_27.png", dpi=100)
    plt.close(fig)
    summary = box_summary(records)
    fig, axes = plt.subplots(1, 2, figsize=(9, 4))
    for ax, key, idx, label in ((axes[0], "attempts", 0, "attempts"), (axes[1], "time_s", 1, "time (s)")):
        xs = range(len(conds))
        ax.bar([x - 0.2 for x in xs], [summary.get(c, {}).get(key, math.nan) for c in conds], 0.4,
               label="this run", color="tab:green")
        ax.bar([x + 0.2 for x in xs], [CHAPTER_TABLE_3_6.get(c, (math.nan,) * 3)[idx] for c in conds], 0.4,
               label="chapter (Table 3.6)", color="tab:gray")
        ax.set_xticks(list(xs), conds)
        ax.set_ylabel(label)
        ax.legend()
    fig.suptitle("Table 3.6: emptying the box, per strategy")
    fig.tight_layout()
    fig.savefig(out_dir / "table_3_6.png", dpi=100)
    plt.close(fig)
    return ["fig_3_27.png", "table_3_6.png"]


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
