"""The unscrew experiment (Sec. 3.4.2) without a cell: its trials, its verdict, its report beside Tables 3.4
and 3.5.  The run over real services is in ``tests/test_experiment_grasp.py``'s slow suite."""

from __future__ import annotations

import collections

import numpy as np
import pytest

from common.geometry import down_rotation, quat_to_rot, rot_to_quat
from common.messages import CapTruth, ObjectTruth, TruthState
from services.executor.primitives.transport import TransportParams
from services.experiment import protocol, results
from services.experiment.trial import CAP_LIFT_M, CAP_PLACE_M, cap_away_params, cap_state, unscrew_verdict

TABLE_Z_M = 0.75
PLACE_M = (0.45, -0.20, 0.95)
IDENTITY = (1.0, 0.0, 0.0, 0.0)


def test_the_unscrew_experiment_is_the_chapters_160_runs_and_15_noisy_pairs_on_bottle_2():
    ts = protocol.trials("unscrew")
    count = collections.Counter((t.condition, t.object) for t in ts)
    assert {o for c, o in count if not c.endswith("+noise")} == set(protocol.BOTTLES)
    assert all(n == 10 for (c, _), n in count.items() if not c.endswith("+noise"))
    assert count[("reactive+noise", "bottle_2")] == count[("not_reactive+noise", "bottle_2")] == 15
    assert {o for c, o in count if c.endswith("+noise")} == {"bottle_2"}
    assert len(ts) == 160 + 30
    reactive = {c.name: c.params_dict()["reactive"] for c in protocol.EXPERIMENTS["unscrew"]}
    assert reactive == {"not_reactive": False, "reactive": True, "not_reactive+noise": False,
                        "reactive+noise": True}
    assert {c.error for c in protocol.EXPERIMENTS["unscrew"] if c.name.endswith("+noise")} == {"sec_3_4_2"}
    assert ts[0].scenario == "held_bottle_1"
    # a fast run: one per bottle and condition, two noisy pairs (15 per 10, rounded up)
    assert collections.Counter(t.condition for t in protocol.trials("unscrew", 1))["reactive+noise"] == 2


def test_the_noisy_conditions_run_only_on_their_bottle():
    with pytest.raises(ValueError, match="bottle_3.*not one of bottle_2"):
        protocol.make_trial("unscrew", "reactive+noise", "bottle_3", 0, 0)
    with pytest.raises(ValueError, match="ball.*not one of bottle_1"):
        protocol.trials("unscrew", 1, objects=("ball",))
    only = protocol.trials("unscrew", 1, objects=("bottle_5",))
    assert {t.condition for t in only} == {"reactive", "not_reactive"}


def _truth(cap_xyz, bottle_xy=(0.45, 0.15), free=True, rise_m=0.05) -> TruthState:
    return TruthState(stamp_ns=1, objects=(ObjectTruth("obj_bottle_2", (*bottle_xy, 0.75, *IDENTITY)),
                                           ObjectTruth("cap_bottle_2", (*cap_xyz, *IDENTITY))),
                      caps=(CapTruth("cap_bottle_2", 8.0, 1.25, free, rise_m),))


def test_the_cap_is_placed_only_when_let_go_on_the_table_where_it_was_carried():
    on = cap_state(_truth((0.45, 0.15, 0.95), free=False, rise_m=0.0))
    off = cap_state(_truth((0.45, 0.15, 1.0)))
    placed = cap_state(_truth((0.46, -0.21, 0.755)))
    fell_near = cap_state(_truth((0.45, 0.05, 0.755)))  # on the table, 10 cm from the bottle, not carried
    assert off["away_m"] == pytest.approx(0.0) and placed["away_m"] == pytest.approx(0.36, abs=0.01)
    assert unscrew_verdict(on, on, PLACE_M, TABLE_Z_M) == (False, "cap_on")
    assert unscrew_verdict(off, placed, PLACE_M, TABLE_Z_M) == (True, "cap_placed")
    assert unscrew_verdict(off, fell_near, PLACE_M, TABLE_Z_M) == (True, "cap_unscrewed")
    assert unscrew_verdict(off, off, PLACE_M, TABLE_Z_M) == (True, "cap_unscrewed")  # still in the hand
    with pytest.raises(ValueError, match="no cap"):
        cap_state(TruthState(stamp_ns=1, objects=(), caps=()))


def _record(condition: str, bottle: str, index: int, outcome: str, time_s: float, moves: int) -> dict:
    t = protocol.make_trial("unscrew", condition, bottle, index, 0)
    return results.record(t, 0, {"outcome": outcome, "success": outcome == "cap_placed",
                                 "metrics": {"time_s": time_s, "twist_moves": moves, "wall_s": 60.0,
                                             "sim_s": 45.0}, "trace": f"traces/{t.file_stem()}.mcap"}, 1)


def test_the_freed_cap_goes_straight_up_before_the_planned_carry():
    """The carry's first leg lifts the cap straight up from where the unscrew left the hand (the on-line
    controller: the planned joint path dips as it swings), the hand down at the yaw it holds the cap."""
    hand_down = down_rotation(0.4)
    pose = (0.53, 0.06, 1.11, *rot_to_quat(hand_down).tolist())
    p = TransportParams(**cap_away_params(pose))
    p.validate()
    lift, target = np.array(p.waypoints[0]), np.array(p.target)
    np.testing.assert_allclose(lift[:3], [0.53, 0.06, 1.11 + CAP_LIFT_M], atol=1e-12)
    np.testing.assert_allclose(target[:3], CAP_PLACE_M, atol=1e-12)
    assert p.online_legs == 1 and len(p.waypoints) == 1
    for q in (lift[3:], target[3:]):  # the hand points down, at the held yaw
        np.testing.assert_allclose(quat_to_rot(q)[:, 2], [0, 0, -1], atol=1e-9)
        assert float(quat_to_rot(q)[:, 0] @ hand_down[:, 0]) == pytest.approx(1.0, abs=1e-9)


def test_the_report_puts_tables_3_4_and_3_5_beside_the_chapters_and_draws_fig_3_20_to_3_23(tmp_path):
    recs = [_record("reactive", "bottle_1", 0, "cap_placed", 40.0, 12),
            _record("reactive", "bottle_1", 1, "cap_unscrewed", 50.0, 14),
            _record("not_reactive", "bottle_1", 0, "cap_on", 60.0, 20),
            _record("not_reactive", "bottle_1", 1, "cap_placed", 30.0, 10),
            _record("reactive+noise", "bottle_2", 0, "cap_placed", 20.0, 8)]
    header = {"experiment": "unscrew", "cells": 1, "command": "mp experiment unscrew", "commit": "abc123"}
    results.save(tmp_path / results.RESULTS_FILE, header, recs)
    report = results.write_report(tmp_path).read_text()
    assert "mp experiment unscrew\n\nat commit `abc123`." in report
    table_3_4 = report.split("## Table 3.4", 1)[1].split("\n## ", 1)[0]
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in table_3_4.splitlines() if line.startswith("| ") and "condition" not in line}
    assert rows["reactive"] == ["1/2 (50.0%)", "2/2 (100.0%)", "45.0", "13.00",
                                "71/80 (88.6%)", "78/80 (97.5%)", "172.42", "10.06"]
    assert rows["not_reactive"][:4] == ["1/2 (50.0%)", "1/2 (50.0%)", "45.0", "15.00"]
    table_3_5 = report.split("## Table 3.5", 1)[1].split("\n## ", 1)[0]
    assert "| reactive+noise | 1/1 (100.0%) | 1/1 (100.0%) | 20.0 | 8.00 | 12/15 (80.0%)" in table_3_5
    assert "| not_reactive+noise | - | - | - | - | 9/15 (60.0%)" in table_3_5
    for png in ("fig_3_20.png", "fig_3_21.png", "fig_3_22.png", "fig_3_23.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"]({png})" in report


# ------------------------------------------------------------------ empty_box (Sec. 3.4.3), its report


def _box_record(strategy: str, index: int, per_attempt: list[tuple[int, bool]], time_s: float) -> dict:
    t = protocol.make_trial("empty_box", strategy, "box", index, 0)
    removed = sum(r for _, r in per_attempt)
    return results.record(t, 0, {"outcome": "emptied" if removed == 5 else "not_emptied",
                                 "success": removed == 5,
                                 "metrics": {"attempts": len(per_attempt), "removed": removed,
                                             "time_s": time_s, "per_attempt": per_attempt, "wall_s": 100.0,
                                             "sim_s": time_s},
                                 "trace": None}, 1)


def test_the_empty_box_experiment_is_ten_runs_of_each_strategy_on_the_box():
    ts = protocol.trials("empty_box")
    assert collections.Counter(t.condition for t in ts) == {"random": 10, "exploration": 10, "vision": 10}
    assert {t.scenario for t in ts} == {"empty_box"} and {t.object for t in ts} == {"box"}
    assert {t.spec.params_dict()["strategy"] for t in ts} == {"random", "exploration", "vision"}
    assert len({t.scenario_seed for t in ts}) == 10  # the strategies of run k see the same layout


def test_the_report_puts_table_3_6_beside_the_chapters_and_fig_3_27_counts_attempts_per_object(tmp_path):
    clean = [(5, True), (4, True), (3, True), (2, True), (1, True)]
    recs = [_box_record("vision", 0, clean, 100.0),
            _box_record("vision", 1, [(5, False), (5, True), (4, True), (3, True), (2, True), (1, False),
                                      (1, True)], 140.0),
            _box_record("random", 0, [(5, False)] * 3 + [(5, True), (4, True), (3, True), (2, True),
                                                       (1, False), (1, False)], 300.0)]
    results.save(tmp_path / results.RESULTS_FILE, {"experiment": "empty_box", "cells": 1}, recs)
    report = results.write_report(tmp_path).read_text()
    assert "| vision | 2 | 6.0 | 120.0 | 100% | 5.0 | 7.1 | 101.4 | 100% |" in report
    assert "| random | 1 | 9.0 | 300.0 | 0% | 4.0 | 30.5 | 284.1 | 100% |" in report
    assert "| exploration | 0 | - | - | - | - | 32.8 | 334.8 | 100% |" in report
    stats = results.attempts_per_object(recs)
    assert stats["vision"][5] == (1.5, 0.5, 2) and stats["vision"][1] == (1.5, 0.5, 2)
    assert stats["random"][5] == (4.0, 0.0, 1) and 1 not in stats["random"]  # never took the last one out
    for png in ("fig_3_27.png", "table_3_6.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
