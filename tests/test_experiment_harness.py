"""The experiment harness without a cell: trial lists, seeds, the verdict, records, the report, restarts.

The run over real services is ``tests/test_experiment_grasp.py`` (slow); here the cell is faked where a
test is about what the harness does around it (restart accounting), never where it is about a grasp.
"""

from __future__ import annotations

import io
import json
import math
import threading

import numpy as np
import pytest

from common.geometry import quat_to_rot, rot_to_quat
from services.experiment import protocol, results
from services.experiment.cli import select_trials
from services.experiment.harness import Harness, Progress, eta_text, wall_estimate_s
from services.experiment.trial import CellDied, TrialRecorder, in_hand, judge, stop_live_recorders, verdict
from tests.zenoh_helpers import peer, router

#: A lift of the test's synthetic grasps, m.
LIFT_M = 0.10
#: Positions compared after a round trip through frames, m.
POSE_TOL_M = 1e-9


# ------------------------------------------------------------------ trials and seeds


def test_the_grasp_experiment_is_the_chapters_400_trials():
    ts = protocol.trials("grasp")
    assert len(ts) == 4 * 10 * 10
    assert len({t.id for t in ts}) == len(ts)
    by = {(t.condition, t.object) for t in ts}
    assert len(by) == 40
    assert {t.condition for t in ts} == {"naive", "robust", "naive+error", "robust+error"}
    assert {t.object for t in ts} == set(protocol.OBJECTS)
    assert all(sum(1 for t in ts if (t.condition, t.object) == k) == 10 for k in by)
    # interleaved: the first 40 cover every condition and object once
    assert {(t.condition, t.object) for t in ts[:40]} == by


def test_the_error_conditions_use_the_chapters_error_and_ablation_isolates_each_correction():
    grasp = {c.name: c for c in protocol.EXPERIMENTS["grasp"]}
    assert grasp["naive"].primitive == "naive_grasp" and grasp["naive"].error == "none"
    assert grasp["robust+error"].primitive == "grasp" and grasp["robust+error"].error == "sec_3_4_1"
    for c in protocol.CORRECTIONS:
        only = protocol.condition_of("ablation", f"{c}_only")
        assert only.error == "sec_3_4_1"
        assert only.params_dict() == {k: k == c for k in protocol.CORRECTIONS}


def test_the_error_turned_about_the_object_is_the_grasp_experiments_error_trial_by_trial(tmp_path):
    from services.experiment.trial import trial_error

    ts = protocol.trials("grasp_error_at_object")
    assert len(ts) == 2 * 10 * 10 and {t.condition for t in ts} == {"naive+error", "robust+error"}
    assert all(t.spec.error == "sec_3_4_1" and t.spec.error_about == "object" for t in ts)
    grasp = {(t.condition, t.object, t.index): t for t in protocol.trials("grasp")}
    for t in ts[:20]:
        twin = grasp[(t.condition, t.object, t.index)]
        assert twin.spec.error_about == "hand"
        assert (t.scenario_seed, t.approach_seed) == (twin.scenario_seed, twin.approach_seed)
        assert trial_error(t) == trial_error(twin)  # the same draw, turned about another point
    recs = [results.record(t, 0, _result("stable" if t.index % 2 else "not_lifted"), 1) for t in ts[:40]]
    assert {r["error_about"] for r in recs} == {"object"}
    doc = {"format": results.FORMAT, "experiment": "grasp_error_at_object", "trials": recs}
    report = results.render_report(doc, results.plot(doc, tmp_path))
    assert "## Table 3.3: overall results" in report and "about the point on its axis nearest" in report
    assert "| robust+error | 10 | 10 | 50% | 59 | 41 | 59% |" in report
    assert sorted(p.name for p in tmp_path.glob("*.png")) == ["fig_3_16b.png", "table_3_3.png"]


def test_seeds_are_paired_across_conditions_and_differ_across_trials_objects_and_runs():
    ts = protocol.trials("grasp", 3, run_seed=7)
    for obj in protocol.OBJECTS:
        for k in range(3):
            same = {(t.scenario_seed, t.approach_seed) for t in ts if t.object == obj and t.index == k}
            assert len(same) == 1  # naive and robust, with and without error: the same object pose and seed
    pairs = {(t.object, t.index): t.scenario_seed for t in ts}
    assert len(set(pairs.values())) == len(pairs)
    other = protocol.trials("grasp", 3, run_seed=8)
    assert all(a.scenario_seed != b.scenario_seed for a, b in zip(ts, other, strict=True))
    again = protocol.trials("grasp", 3, run_seed=7)
    seeds = [(t.scenario_seed, t.approach_seed) for t in ts]
    assert [(t.scenario_seed, t.approach_seed) for t in again] == seeds
    assert all(0 <= t.scenario_seed < 2**31 and 0 <= t.approach_seed < 2**31 for t in ts)


def test_a_trial_id_makes_the_same_trial_again_and_bad_ids_are_named():
    t = protocol.trials("grasp", 5, run_seed=3)[17]
    assert protocol.trial_by_id(t.id, 3) == t
    for bad, what in (("grasp/robust/stapler", "expected"), ("nope/robust/stapler/01", "nope"),
                      ("grasp/sideways/stapler/01", "sideways"), ("grasp/robust/anvil/01", "anvil")):
        with pytest.raises(ValueError, match=what):
            protocol.trial_by_id(bad, 0)
    with pytest.raises(ValueError, match="--trials 0"):
        protocol.trials("grasp", 0)


def test_the_cli_selects_subsets_and_refuses_a_trial_of_another_experiment():
    class Args:
        name, trials, seed, objects, conditions, trial = "grasp", 2, 0, "cylinder,stapler", "robust", []

    chosen = select_trials(Args)
    assert [(t.condition, t.object, t.index) for t in chosen] == [
        ("robust", "cylinder", 0), ("robust", "stapler", 0), ("robust", "cylinder", 1),
        ("robust", "stapler", 1)]
    Args.trial = ["ablation/sliding_only/ball/00"]
    with pytest.raises(ValueError, match="not of experiment grasp"):
        select_trials(Args)


def test_the_cli_refuses_a_value_out_of_bounds_naming_it(tmp_path, capsys):
    from common import cli

    for flag in ("--looks", "--cells", "--max-attempts"):
        assert cli.main(["experiment", "empty_box", flag, "0", "-o", str(tmp_path / "run")]) == 2
        assert f"{flag} 0" in capsys.readouterr().err
    for period in ("1", "11"):
        assert cli.main(["experiment", "grasp", "--period-ms", period, "-o", str(tmp_path / "run")]) == 2
        assert f"--period-ms {period}: not in [2, 10] ms" in capsys.readouterr().err
    for budget in ("0", "-5", "nan"):
        assert cli.main(["experiment", "grasp", "--budget-min", budget, "-o", str(tmp_path / "run")]) == 2
        assert f"--budget-min {float(budget)}: not a positive number of minutes" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()  # refused before anything was written


# ------------------------------------------------------------------ the verdict


def _pose(pos, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])  # pointing down
    return np.array([*pos, *rot_to_quat(rot)])


def _lift(obj_of, n: int = 20, turn: float = 0.0):
    """(stamp, hand, object) samples of a lift: the hand rises LIFT_M turning ``turn`` rad about z;
    ``obj_of(hand_pos, k)`` places the object."""
    out = []
    for k in range(n):
        hand_pos = np.array([0.5, 0.1, 1.0 + LIFT_M * k / (n - 1)])
        hand = _pose(hand_pos, turn * k / (n - 1))
        out.append((k, hand, obj_of(hand, k)))
    return out


def test_in_hand_undoes_the_hand_pose():
    hand = _pose([0.4, -0.2, 1.1], 0.7)
    point = np.array([0.01, 0.02, 0.15])
    from common.geometry import quat_to_rot

    obj = np.array([*(hand[:3] + quat_to_rot(hand[3:]) @ point), 1.0, 0.0, 0.0, 0.0])
    assert np.allclose(in_hand(hand, obj), point, atol=POSE_TOL_M)


def test_an_object_that_rises_and_turns_with_the_hand_is_stable():
    from common.geometry import quat_to_rot

    offset = np.array([0.0, 0.0, 0.16])
    pairs = _lift(lambda h, k: np.array([*(h[:3] + quat_to_rot(h[3:]) @ offset), 1, 0, 0, 0]), turn=0.5)
    m = judge(pairs)
    assert m["rel_motion_m"] < 1e-9 and abs(m["hand_rise_m"] - LIFT_M) < 1e-9
    assert verdict(m) == (True, "stable")


def test_slipping_staying_and_a_failed_lift_are_told_apart():
    slip = judge(_lift(lambda h, k: np.array([*(h[:3] + [0, 0, -0.16 - 0.002 * k]), 1, 0, 0, 0])))
    assert slip["rel_motion_m"] > protocol.STABLE_REL_M
    assert verdict(slip) == (False, "moved_in_hand")
    stayed = judge(_lift(lambda h, k: np.array([0.5, 0.1, 0.78, 1, 0, 0, 0])))
    assert abs(stayed["object_rise_m"]) < 1e-12
    assert verdict(stayed) == (False, "not_lifted")
    still = [(k, _pose([0.5, 0.1, 1.0], 0.0), np.array([0.5, 0.1, 0.84, 1, 0, 0, 0])) for k in range(5)]
    assert verdict(judge(still)) == (False, "lift_failed")
    with pytest.raises(ValueError, match="too few"):
        judge(still[:1])


# ------------------------------------------------------------------ records and the report


def _result(outcome: str, wall_s: float = 12.0, sim_s: float = 10.0) -> dict:
    return {"outcome": outcome, "success": outcome == "stable", "metrics": {"wall_s": wall_s, "sim_s": sim_s},
            "steps": [], "trace": f"traces/{outcome}.mcap", "cell": "exp0"}


def _fixture_doc() -> dict:
    """A grasp run: 2 objects x 4 conditions x 2 trials, with known outcomes."""
    outcome = {"naive": ["stable", "moved_in_hand"], "robust": ["stable", "stable"],
               "naive+error": ["not_lifted", "not_lifted"], "robust+error": ["stable", "moved_in_hand"]}
    recs = [results.record(t, 0, _result(outcome[t.condition][t.index]), 1)
            for t in protocol.trials("grasp", 2, 0, ("stapler", "weight"))]
    return {"format": results.FORMAT, "experiment": "grasp", "command": "mp experiment grasp --trials 2",
            "run_seed": 0, "cells": 1, "planned": len(recs), "restarts": 0, "trials": recs}


def table_rows(report: str, section: str) -> dict[str, list[str]]:
    """The rows of the first table under ``section`` of a markdown report: first cell -> the others."""
    text = report.split(section, 1)[1].split("\n## ", 1)[0]
    return {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in text.splitlines() if line.startswith("| ") and not line.startswith("| condition")
            and not line.startswith("| object")}


def test_a_record_names_the_trial_its_seeds_outcome_metrics_and_trace():
    t = protocol.make_trial("grasp", "robust+error", "mug", 4, 11)
    r = results.record(t, 11, _result("stable"), attempts=2)
    assert (r["id"], r["experiment"], r["condition"], r["object"]) == (t.id, "grasp", "robust+error", "mug")
    assert (r["seed"], r["approach_seed"], r["run_seed"]) == (t.scenario_seed, t.approach_seed, 11)
    assert r["success"] is True and r["outcome"] == "stable" and r["metrics"]["wall_s"] == 12.0
    assert r["trace"] == "traces/stable.mcap" and (r["attempts"], r["restarts"]) == (2, 1)
    assert (r["primitive"], r["error"]) == ("grasp", "sec_3_4_1")


def test_the_report_puts_table_3_3_beside_the_chapters_and_draws_the_plots(tmp_path):
    doc = _fixture_doc()
    header = {k: v for k, v in doc.items() if k != "trials"}
    results.save(tmp_path / results.RESULTS_FILE, header, doc["trials"])
    report = results.write_report(tmp_path).read_text()
    rows = table_rows(report, "## Table 3.3")
    assert rows["robust"] == ["4", "0", "100%", "99", "1", "99%"]
    assert rows["naive"] == ["2", "2", "50%", "88", "12", "88%"]
    assert rows["naive+error"] == ["0", "4", "0%", "19", "81", "19%"]
    assert rows["robust+error"] == ["2", "2", "50%", "59", "41", "59%"]
    per_object = table_rows(report, "## Fig. 3.16")
    assert per_object["stapler"] == ["1/2", "2/2", "0/2", "1/2"]  # in the conditions' order
    assert table_rows(report, "## Outcomes")["naive+error"] == ["0", "0", "4"]  # stable, moved, not lifted
    assert "mp experiment grasp --trials 2" in report
    assert "real-time factor 0.83" in report  # 10 s sim over 12 s wall
    for png in ("fig_3_16a.png", "fig_3_16b.png", "table_3_3.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"]({png})" in report


def _looked(record: dict, approach_xyz, quat, centroid_xy, top_z: float = 0.8) -> dict:
    """``record`` with a look step whose outputs are that approach pose and that object."""
    out = {"approach": [*approach_xyz, *quat], "centroid": [*centroid_xy, top_z - 0.02], "top_z": top_z}
    return {**record, "steps": [{"step": "look", "event": "found", "outputs": out}]}


def test_the_approach_offset_is_measured_at_the_objects_top_along_the_approach():
    r = results.record(protocol.make_trial("grasp", "robust+error", "mug", 0, 0), 0, _result("stable"), 1)
    down = (0.0, 1.0, 0.0, 0.0)  # hand z straight down
    tip_over = 0.8 + 0.015 + results.GRASP_FINGERTIP_M  # the fingertips 1.5 cm over the top
    assert results.approach_offset_m(_looked(r, (0.53, 0.04, tip_over), down, (0.5, 0.0))) \
        == pytest.approx(0.05)
    # tilted 10 deg about the base x, the hand over the centroid: the fingertips' centre is 14.4 cm x
    # sin(10 deg) off it, and the line goes on 1.5 cm further down to the top
    a = math.radians(10.0)
    tilted = (-math.sin(a / 2), math.cos(a / 2), 0.0, 0.0)  # (w, x, y, z) of Rx(pi + a)
    z = quat_to_rot(tilted)[:, 2]
    tips = np.array([0.5, 0.0, tip_over]) + results.GRASP_FINGERTIP_M * z
    expected = abs((tips + (0.8 - tips[2]) / z[2] * z)[1])
    got = results.approach_offset_m(_looked(r, (0.5, 0.0, tip_over), tilted, (0.5, 0.0)))
    assert got == pytest.approx(expected) and got > results.GRASP_FINGERTIP_M * math.sin(a)
    assert results.approach_offset_m(r) is None  # no look: nothing to measure


def test_the_report_breaks_the_error_conditions_down_by_the_approach_offset(tmp_path):
    doc = _fixture_doc()
    down = (0.0, 1.0, 0.0, 0.0)
    tip_over = 0.815 + results.GRASP_FINGERTIP_M
    for i, r in enumerate(doc["trials"]):  # robust+error: stable 1 cm off, moved_in_hand 5 cm off
        off = 0.01 if r["success"] else 0.05
        doc["trials"][i] = _looked(r, (0.5 + off, 0.0, tip_over), down, (0.5, 0.0))
    report = results.render_report(doc)
    rows = table_rows(report, "## Under the error")
    assert rows["0-2 cm"] == ["-", "2/2"] and rows["4-6 cm"] == ["0/4", "0/2"]  # naive+error, robust+error
    assert rows["2-4 cm"] == ["-", "-"]


def test_a_results_file_missing_a_field_is_named(tmp_path):
    doc = _fixture_doc()
    del doc["trials"][3]["trace"]
    (tmp_path / "results.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="lacks trace"):
        results.load(tmp_path / "results.json")
    (tmp_path / "results.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="not a results file"):
        results.load(tmp_path / "results.json")


# ------------------------------------------------------------------ restarts, with a fake cell


class FakeCell:
    """A cell that comes back at once when restarted (or never, with ``comes_back`` False)."""

    restartable = True

    def __init__(self, name: str, comes_back: bool = True):
        self.cell, self.comes_back, self.restarted = name, comes_back, 0

    def restart(self, _session) -> list[str]:
        self.restarted += 1
        return [] if self.comes_back else ["sim"]


class FakeRunner:
    """Dies under the trials in ``dies`` (trial id -> how many times), else judges every trial stable."""

    def __init__(self, cell: FakeCell, dies: dict[str, int], lock: threading.Lock, ran: list):
        self.cell, self.dies, self.lock, self.ran = cell, dies, lock, ran

    def run(self, trial: protocol.Trial) -> dict:
        with self.lock:
            self.ran.append((self.cell.cell, trial.id))
            if self.dies.get(trial.id, 0) > 0:
                self.dies[trial.id] -= 1
                raise CellDied(f"sim of {self.cell.cell} went away")
        return {**_result("stable"), "cell": self.cell.cell}

    def close(self) -> None:
        pass


def _harness(tmp_path, trials, cells, dies, max_attempts=3):
    lock, ran = threading.Lock(), []
    h = Harness(trials, cells, lambda c: FakeRunner(c, dies, lock, ran), None, tmp_path,
                {"experiment": "grasp"}, 0, Progress(len(trials), out=io.StringIO(), tty=False),
                max_attempts=max_attempts, say=lambda _t: None)
    return h, ran


def test_a_trial_whose_cell_dies_is_run_again_after_the_restart_and_counted(tmp_path):
    ts = protocol.trials("grasp", 1, 0, ("cylinder",))
    victim = ts[1].id
    cells = [FakeCell("exp0"), FakeCell("exp1")]
    h, ran = _harness(tmp_path, ts, cells, {victim: 1})
    recs = {r["id"]: r for r in h.run()}
    assert set(recs) == {t.id for t in ts} and all(r["success"] for r in recs.values())
    assert (recs[victim]["attempts"], recs[victim]["restarts"]) == (2, 1)
    assert sum(r["restarts"] for r in recs.values()) == 1 == h.restarts == sum(c.restarted for c in cells)
    assert [cell for cell, tid in ran if tid == victim] == [recs[victim]["cell"]] * 2  # again on its cell
    saved = results.load(tmp_path / results.RESULTS_FILE)
    assert saved["restarts"] == 1 and len(saved["trials"]) == len(ts)


def test_a_cell_that_keeps_dying_gives_an_error_record(tmp_path):
    ts = protocol.trials("grasp", 1, 0, ("ball",), ("robust",))
    h, _ = _harness(tmp_path, ts, [FakeCell("exp0")], {ts[0].id: 5}, max_attempts=3)
    (rec,) = h.run()
    assert rec["outcome"] == "error" and not rec["success"] and rec["attempts"] == 3 and h.restarts == 3
    assert "went away" in rec["message"]


class DeadCellRunner(FakeRunner):
    """exp0 dies under every trial; exp1 waits for exp0 to have taken one before judging its first."""

    tried = threading.Event()

    def run(self, trial: protocol.Trial) -> dict:
        if self.cell.cell == "exp0":
            self.tried.set()
            raise CellDied("exp0: sim went away")
        assert self.tried.wait(10.0)
        return {**_result("stable"), "cell": self.cell.cell}


def test_a_cell_that_does_not_come_back_hands_its_trial_to_the_others(tmp_path):
    ts = protocol.trials("grasp", 1, 0, ("ball", "mug"), ("naive",))
    lost, good = FakeCell("exp0", comes_back=False), FakeCell("exp1")
    lock, ran = threading.Lock(), []
    h = Harness(ts, [lost, good], lambda c: DeadCellRunner(c, {}, lock, ran), None, tmp_path, {}, 0,
                Progress(len(ts), out=io.StringIO(), tty=False), say=lambda _t: None)
    recs = h.run()
    assert sorted(r["id"] for r in recs) == sorted(t.id for t in ts)
    assert all(r["success"] and r["cell"] == "exp1" for r in recs)
    assert h.lost_cells == ["exp0"] and h.restarts == 1 and lost.restarted == 1 and good.restarted == 0


def test_progress_shows_done_successes_and_time_left():
    out = io.StringIO()
    p = Progress(4, out=out, tty=False)
    p.update({"id": "grasp/robust/ball/00", "success": True, "outcome": "stable"})
    p.update(restarts=1)
    p.update({"id": "grasp/naive/ball/00", "success": False, "outcome": "not_lifted"})
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("trial 1/4 grasp/robust/ball/00: stable; 1 successes so far, 0 restarts")
    assert lines[1].startswith("trial 2/4 grasp/naive/ball/00: not_lifted; 1 successes so far, 1 restarts")
    assert lines[1].endswith(" left") and "?" not in lines[1]
    tty = io.StringIO()
    bar = Progress(4, out=tty, tty=True, width=8)
    bar.update({"id": "x", "success": True, "outcome": "stable"})
    assert "\r\x1b[K[##......] 1/4 trials, 1 successes, 0 restarts" in tty.getvalue()
    assert eta_text(3725) == "1h02m" and eta_text(65) == "1m05s" and eta_text(math.nan) == "?"


class BrokenRunner(FakeRunner):
    def run(self, trial: protocol.Trial) -> dict:
        raise ValueError(f"reset to {trial.scenario} failed: no such scenario")


def test_a_trial_that_cannot_be_run_is_recorded_as_error_without_a_restart(tmp_path):
    ts = protocol.trials("grasp", 1, 0, ("tape",), ("robust",))
    cell = FakeCell("exp0")
    lock, ran = threading.Lock(), []
    h = Harness(ts, [cell], lambda c: BrokenRunner(c, {}, lock, ran), None, tmp_path, {}, 0,
                Progress(1, out=io.StringIO(), tty=False), say=lambda _t: None)
    (rec,) = h.run()
    assert rec["outcome"] == "error" and "no such scenario" in rec["message"]
    assert h.restarts == 0 and cell.restarted == 0 and rec["restarts"] == 0


# ------------------------------------------------------------------ a wall-time budget


def test_a_trials_wall_estimate_is_its_conditions_median_else_its_experiments_longest():
    ts = {t.condition: t for t in protocol.trials("grasp", 1, 0, ("ball",))}
    rec = [results.record(ts["robust"], 0, _result("stable", wall_s=w), 1) for w in (10.0, 30.0, 200.0)]
    rec += [results.record(ts["naive"], 0, _result("stable", wall_s=50.0), 1),
            results.error_record(ts["naive+error"], 0, "sim went away", 3)]
    other = protocol.trials("unscrew", 1, 0)[0]
    rec.append(results.record(other, 0, _result("stable", wall_s=900.0), 1))
    assert wall_estimate_s(rec, ts["robust"]) == 30.0  # the median: one long trial does not make it
    assert wall_estimate_s(rec, ts["naive"]) == 50.0
    assert wall_estimate_s(rec, ts["robust+error"]) == 50.0  # none of its own: the longest other's
    assert wall_estimate_s(rec[3:4], ts["naive+error"]) == 50.0  # an error record has no wall time
    assert wall_estimate_s([], ts["robust"]) is None and wall_estimate_s(rec[-1:], ts["robust"]) is None


class ClockRunner(FakeRunner):
    """Each trial takes ``walls[condition]`` seconds of a fake clock, its record's wall time too."""

    def __init__(self, cell, walls: dict[str, float], clock: list[float], lock, ran):
        super().__init__(cell, {}, lock, ran)
        self.walls, self.clock = walls, clock

    def run(self, trial: protocol.Trial) -> dict:
        with self.lock:
            self.ran.append((self.clock[0], trial.id))
            self.clock[0] += self.walls[trial.condition]
        return _result("stable", wall_s=self.walls[trial.condition])


def test_a_budget_starts_only_the_trials_expected_to_end_within_it_and_leaves_the_rest(tmp_path):
    ts = protocol.trials("grasp", 3, 0, ("ball",), ("robust", "naive"))  # robust, naive, robust, ...
    clock, lock, ran = [0.0], threading.Lock(), []
    out = io.StringIO()
    notes = []
    h = Harness(ts, [FakeCell("exp0")], lambda c: ClockRunner(c, {"robust": 100.0, "naive": 10.0}, clock,
                                                              lock, ran),
                None, tmp_path, {"experiment": "grasp"}, 0, Progress(len(ts), out=out, tty=False),
                say=notes.append, budget_s=235.0, clock=lambda: clock[0])
    recs = h.run()
    # robust 00 (no estimate), naive 00 (robust's 100 s for want of its own), robust 01 and naive 01 fit;
    # robust 02 (100 s, 15 s left) is left, and naive 02 (10 s) after it still fits
    assert [tid for _, tid in ran] == [t.id for t in ts if t.id != "grasp/robust/ball/02"]
    assert [t.id for t in h.left] == ["grasp/robust/ball/02"] and clock[0] <= 235.0
    assert notes == ["grasp/robust/ball/02 left for --resume: it takes about 1m40s, 0m15s of the budget "
                     "is left"]
    saved = results.load(tmp_path / results.RESULTS_FILE)
    assert sorted(r["id"] for r in saved["trials"]) == sorted(r["id"] for r in recs) and len(recs) == 5
    assert out.getvalue().splitlines()[-1].startswith("trial 5/5 ")  # the left one is not waited for


def test_with_the_budget_spent_no_trial_starts_even_one_with_no_estimate(tmp_path):
    ts = protocol.trials("grasp", 1, 0, ("ball",), ("robust",))
    clock, lock, ran = [0.0], threading.Lock(), []
    h = Harness(ts, [FakeCell("exp0")], lambda c: ClockRunner(c, {"robust": 1.0}, clock, lock, ran), None,
                tmp_path, {}, 0, Progress(1, out=io.StringIO(), tty=False), say=lambda _t: None,
                budget_s=-1.0, clock=lambda: clock[0])
    assert h.run() == [] and ran == [] and [t.id for t in h.left] == [ts[0].id]


# ------------------------------------------------------------------ a run gone on with (--resume)


class ResumeArgs:
    name, seed, output, period_ms, router = "grasp", 0, None, 4, None


def _first_part(tmp_path, ts, dies):
    """A first part of a run over ``ts``: the trials in ``dies`` end as error records."""
    header = {"experiment": "grasp", "run_seed": 0, "command": "mp experiment grasp --trials 1",
              "commit": "aaa", "started": "2026-12-18T00:00:00Z", "planned": len(ts)}
    h, _ = _harness(tmp_path, ts, [FakeCell("exp0")], dies, max_attempts=1)
    h.header = header
    h.run()
    return results.load(tmp_path / results.RESULTS_FILE)


def test_resume_keeps_the_recorded_trials_and_runs_the_rest_and_the_errors(tmp_path):
    from services.experiment.cli import resume

    first = protocol.trials("grasp", 1, 0, ("ball", "mug"), ("robust",))
    doc = _first_part(tmp_path, first, {first[1].id: 1})
    assert [r["outcome"] for r in sorted(doc["trials"], key=lambda r: r["id"])] == ["stable", "error"]
    args = ResumeArgs()
    args.output = tmp_path
    wider = protocol.trials("grasp", 2, 0, ("ball", "mug"), ("robust",))  # 2 per cell now: 2 more, 1 error
    header = {"experiment": "grasp", "run_seed": 0, "command": "mp experiment grasp --trials 2 --resume",
              "commit": "bbb", "started": "2026-12-19T00:00:00Z", "planned": len(wider)}
    header, kept, left = resume(args, tmp_path, header, wider)
    assert [r["id"] for r in kept] == [first[0].id]
    assert sorted(t.id for t in left) == sorted(t.id for t in wider if t.id != first[0].id)
    assert header["planned"] == 4 and header["started"] == "2026-12-18T00:00:00Z"
    assert [(p["commit"], p["trials"]) for p in header["parts"]] == [("aaa", 1), ("bbb", 0)]
    lock, ran = threading.Lock(), []
    h = Harness(left, [FakeCell("exp0")], lambda c: FakeRunner(c, {}, lock, ran), None, tmp_path, header, 0,
                Progress(len(left), out=io.StringIO(), tty=False), say=lambda _t: None, records=kept)
    h.run()
    assert sorted(tid for _, tid in ran) == sorted(t.id for t in left)  # the kept trial did not run again
    saved = results.load(tmp_path / results.RESULTS_FILE)
    assert sorted(r["id"] for r in saved["trials"]) == sorted(t.id for t in wider)
    assert all(r["success"] for r in saved["trials"])
    assert saved["wall_s"] >= doc["wall_s"] and "wall_s_before" not in saved
    report = results.render_report(saved)
    assert "Made in 2 parts" in report and "`aaa`" in report and "`bbb`" in report
    assert [p["trials"] for p in saved["parts"]] == [1, 3]  # each part: the trials it ran


def _second_part(tmp_path, ts):
    """A first part ran ``ts[0]``; (args, header, kept, left) of a second, at commit bbb, over ``ts``."""
    from services.experiment.cli import resume

    _first_part(tmp_path, ts[:1], {})
    args = ResumeArgs()
    args.output = tmp_path
    header = {"experiment": "grasp", "run_seed": 0, "command": "mp experiment grasp --resume",
              "commit": "bbb", "started": "2026-12-19T00:00:00Z", "planned": len(ts)}
    return (args, *resume(args, tmp_path, header, ts))


def test_a_part_stopped_short_counts_the_trials_it_ran_and_the_next_part_corrects_an_old_count(tmp_path):
    from services.experiment.cli import resume

    ts = protocol.trials("grasp", 1, 0, ("ball", "mug", "tape"), ("robust",))
    args, header, kept, left = _second_part(tmp_path, ts)
    lock, ran = threading.Lock(), []
    h = Harness(left, [FakeCell("exp0")], lambda c: FakeRunner(c, {}, lock, ran), None, tmp_path, header, 0,
                Progress(len(left), out=io.StringIO(), tty=False), say=lambda _t: None, records=kept)
    h.records.append(results.record(left[0], 0, FakeRunner(FakeCell("exp0"), {}, lock, []).run(left[0]), 1))
    h._save()  # stopped after one of its two
    saved = results.load(tmp_path / results.RESULTS_FILE)
    assert [(p["commit"], p["trials"]) for p in saved["parts"]] == [("aaa", 1), ("bbb", 1)]
    saved["parts"][-1]["trials"] = 2  # as a run saved before the count was kept wrote it: the trials given
    results.save(tmp_path / results.RESULTS_FILE, {k: v for k, v in saved.items() if k != "trials"},
                 saved["trials"])
    header["commit"] = "ccc"
    header, kept, left = resume(args, tmp_path, header, ts)
    assert [(p["commit"], p["trials"]) for p in header["parts"]] == [("aaa", 1), ("bbb", 1), ("ccc", 0)]
    assert len(kept) == 2 and len(left) == 1


def test_a_part_that_recorded_no_trial_is_not_listed_by_the_next(tmp_path):
    from services.experiment.cli import resume

    ts = protocol.trials("grasp", 1, 0, ("ball", "mug"), ("robust",))
    args, header, kept, _ = _second_part(tmp_path, ts)
    lock = threading.Lock()
    h = Harness([], [FakeCell("exp0")], lambda c: FakeRunner(c, {}, lock, []), None, tmp_path, header, 0,
                Progress(0, out=io.StringIO(), tty=False), say=lambda _t: None, records=kept)
    h._save()  # stopped before its first trial ended
    header = {**header, "commit": "ccc", "started": "2026-12-20T00:00:00Z"}
    header, _, left = resume(args, tmp_path, header, ts)
    assert [(p["commit"], p["trials"]) for p in header["parts"]] == [("aaa", 1), ("ccc", 0)]
    assert [t.id for t in left] == [ts[1].id] and header["wall_s_before"] > 0.0


def test_resume_refuses_another_experiment_or_seed_and_a_missing_run(tmp_path):
    from services.experiment.cli import resume

    ts = protocol.trials("grasp", 1, 0, ("ball",), ("robust",))
    _first_part(tmp_path, ts, {})
    args = ResumeArgs()
    with pytest.raises(ValueError, match="-o DIR"):
        resume(args, tmp_path, {}, ts)
    args.output, args.seed = tmp_path, 3
    with pytest.raises(ValueError, match="run_seed 0, not 3"):
        resume(args, tmp_path, {}, ts)
    args.seed, args.name = 0, "ablation"
    with pytest.raises(ValueError, match="experiment 'grasp', not 'ablation'"):
        resume(args, tmp_path, {}, ts)
    args.name, args.period_ms = "grasp", 8  # a run at 4 ms (the runs before the flag, too) goes on at 4 only
    with pytest.raises(ValueError, match="period_ms 4, not 8"):
        resume(args, tmp_path, {}, ts)
    args.period_ms = 4
    args.output, args.name = tmp_path / "nowhere", "grasp"
    with pytest.raises(ValueError, match="cannot read results"):
        resume(args, tmp_path / "nowhere", {}, ts)


# ------------------------------------------------------------------ the perceived object as an obstacle


def test_the_perceived_object_is_an_obstacle_holding_its_footprint_turned_any_way():
    from services.experiment.trial import OBJECT_OBSTACLE_MARGIN_M, object_obstacle

    centroid, extent, top, table = (0.5, -0.1, 0.79), (0.16, 0.06, 0.05), 0.81, 0.75
    ob = object_obstacle(centroid, extent, top, table)
    centre, half = np.array(ob["center"]), np.array(ob["half_size"])
    assert ob["type"] == "box" and centre[2] - half[2] == pytest.approx(table - OBJECT_OBSTACLE_MARGIN_M)
    assert centre[2] + half[2] == pytest.approx(top + OBJECT_OBSTACLE_MARGIN_M)
    for yaw in np.linspace(0.0, math.pi, 13):
        c, s = math.cos(yaw), math.sin(yaw)
        for sx in (-1, 1):
            for sy in (-1, 1):
                corner = np.array(centroid[:2]) + np.array([[c, -s], [s, c]]) @ [sx * 0.08, sy * 0.03]
                assert np.all(np.abs(corner - centre[:2]) <= half[:2] - OBJECT_OBSTACLE_MARGIN_M + 1e-12)


def test_the_nearer_waypoint_is_part_way_down_to_the_approach_in_the_same_orientation():
    from services.experiment.trial import nearer_waypoint

    approach = [0.34, -0.07, 1.16, 0.0, 1.0, 0.0, 0.0]
    above = [0.34, -0.07, 1.26, 0.0, 1.0, 0.0, 0.0]
    lower = nearer_waypoint(approach, above, 0.7)
    assert lower[:3] == pytest.approx([0.34, -0.07, 1.16 + 0.7 * 0.10])
    assert lower[3:] == above[3:]


# ------------------------------------------------------------------ a run interrupted mid-trial


def test_an_interrupted_run_stops_the_recorders_of_its_unfinished_trials(tmp_path):
    """The run's SIGINT or SIGTERM reaches neither a recorder (its own process group) nor the ``finally`` of
    a daemon worker thread: the CLI stops every live recorder, and its trace is finished whole."""
    with router() as endpoint, peer(endpoint) as session:
        rec = TrialRecorder(session, endpoint, "expstop", tmp_path / "traces", "grasp-robust-ball-00",
                            "empty", 0, tmp_path / "recorder.log")
        assert rec in TrialRecorder.live and rec.proc.poll() is None
        assert stop_live_recorders() == 1
        assert rec.proc.returncode is not None and not TrialRecorder.live
        trace = tmp_path / "traces" / "grasp-robust-ball-00.mcap"
        assert trace.read_bytes()[:8] == b"\x89MCAP0\r\n"
        assert not (tmp_path / "traces" / ".grasp-robust-ball-00").exists()
        assert rec.stop() == trace  # the worker's own stop, later: nothing more
        assert stop_live_recorders() == 0


# ------------------------------------------------------------------ the period the cells run at


class _Clock:
    """A cell's clock on the bus: ClockTicks at ``period_ms`` until closed."""

    def __init__(self, session, cell: str, period_ms: float):
        from common import keys
        from common.messages import ClockTick
        from common.service import Bus
        self.stop = threading.Event()
        bus = Bus(session)
        ns = int(period_ms * 1e6)

        def beat():
            k = 0
            while not self.stop.wait(0.01):
                bus.put(keys.clock(cell), ClockTick(stamp_ns=k * ns, tick=k, period_ns=ns, mode="lockstep"))
                k += 1
        self.thread = threading.Thread(target=beat, daemon=True)
        self.thread.start()

    def close(self):
        self.stop.set()
        self.thread.join()


class _Cell:
    def __init__(self, cell):
        self.cell = cell


def test_the_run_records_the_period_its_cells_run_at_not_the_flags(capsys):
    """Cells on a router run at the period their own ``mp experiment cells --period-ms`` gave them."""
    from services.experiment.cli import record_period
    with router() as ep, peer(ep) as session:
        clocks = [_Clock(session, "expA", 8), _Clock(session, "expB", 8)]
        try:
            header = {"period_ms": 4}
            args = ResumeArgs()
            assert record_period(session, [_Cell("expA"), _Cell("expB")], header, args) == ""
            assert header["period_ms"] == 8 and "the cells run at 8 ms" in capsys.readouterr().err
            resumed = {"period_ms": 4, "parts": [{}]}  # a run that ran at 4 ms goes on at 4 only
            assert "the run's period is 4 ms, the cells run at 8 ms" in record_period(
                session, [_Cell("expA")], resumed, args)
            clocks.append(_Clock(session, "expC", 4))
            problem = record_period(session, [_Cell("expA"), _Cell("expC")], {}, args)
            assert "different control periods" in problem
            assert "expA 8 ms" in problem and "expC 4 ms" in problem
        finally:
            for c in clocks:
                c.close()
