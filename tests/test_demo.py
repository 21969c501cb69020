"""``make demo``: the whole cell from deploy/compose.yaml empties the box (issue 5, section 3).

The slow tests run ``python -m services.tools.demo`` headless as a subprocess (its own router port, cell,
runs folder and state file), read its summary's figures and its trace; the fast ones check what the demo
is built of: the plan's inputs from the known box, the verdict from the truth, the progress it shows.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from common import keys, tasks
from common.geometry import quat_to_rot
from common.messages import PlanEventMsg
from services.experiment.box_truth import box_judge, box_of
from services.recorder import foxglove
from services.recorder.reading import Trace
from services.recorder.trace_cli import summarize
from services.tools.box_inputs import box_inputs
from services.tools.demo import OBJECTS, PLAN, Progress, read_summary, summary_lines
from tests.zenoh_helpers import ROOT, free_port

#: The seed of the slow test, and how many of its objects the demo takes out at least today. Measured on
#: 2026-12-13 over the bus, lockstep: four runs of seed 1 took out 3, 1, 4 and 4 of 5 (runs differ: the
#: second ended at a failed back-off's transport, 38 N), seeds 2 and 3 took out 2 and 3.
#: The sponge and the flat toy hammer defeat the grasp. Raise it as the grasp improves; the goal is 5.
SEED, MIN_REMOVED = 1, 1
#: Wall seconds for one demo run (lockstep on two shared cores: 7 to 13 minutes measured).
DEMO_TIMEOUT_S = 3000
#: Looks allowed the CI's demo run (16 took 22 min of the slow suite, 12 took 12 min, Dec. 20; the test
#: asks for objects out, not for an empty box; 6 took 25 min of CI, Dec. 22).
CI_ATTEMPTS = 3
HAND_QUAT = (0.0, 1.0, 0.0, 0.0)  # pointing down, hand x along base x
POSE_TOL_M = 1e-9
UNIT_TOL = 1e-9


# ------------------------------------------------------------------ the plan's inputs and the verdict


def test_box_inputs_look_inside_the_box_and_place_beside_it():
    box = box_of(SEED)
    inputs = box_inputs(SEED, HAND_QUAT)
    x, y, z = box.pose[:3]
    ix, iy, h = box.inner_size
    lo, hi = np.array(inputs["box_min"]), np.array(inputs["box_max"])
    assert np.all(lo < hi)
    for corner in (lo, hi):  # inside the walls
        assert np.all(np.abs(corner[:2] - (x, y)) < (ix / 2, iy / 2)), corner
    assert lo[2] < z + box.wall < hi[2]  # the floor is inside the looked-at region
    assert inputs["over_z"] > z + h + box.wall  # fingertips over the walls' top
    place = inputs["place_approach"]
    assert abs(place[1] - y) > iy / 2 + box.wall  # beside the box, clear of its wall
    park = inputs["park"]  # high over the place, clear of the objects put down there
    assert park[:2] == place[:2] and park[3:] == place[3:] and park[2] >= place[2] + 0.1
    hand_z = quat_to_rot(place[3:])[:, 2]
    assert hand_z == pytest.approx((0.0, 0.0, -1.0), abs=UNIT_TOL)
    centres = [w["center"] for w in inputs["walls"]]
    assert len(centres) == 4 and all(c[2] == pytest.approx(z + (h + box.wall) / 2, abs=POSE_TOL_M)
                                     for c in centres)
    assert inputs["seed"] == SEED


def test_box_inputs_bind_every_input_of_the_plan():
    task = tasks.task_from_doc(tasks.parse_yaml(PLAN.read_text()), str(PLAN))
    inputs = box_inputs(SEED, HAND_QUAT)
    required = {n for n, spec in task.inputs.items() if "default" not in spec}
    assert required <= set(inputs), required - set(inputs)
    assert set(inputs) <= set(task.inputs), set(inputs) - set(task.inputs)
    json.dumps(inputs)  # what the demo sends


def test_the_verdict_counts_the_objects_in_the_box():
    from services.sim.world import World

    truth = World(cell="torso", scenario="empty_box", seed=SEED).truth()
    judge = box_judge(SEED)
    box = judge.box
    inside = judge.inside(truth)
    assert len(inside) == OBJECTS, inside
    first = truth.objects[0]
    out = dataclasses.replace(first, pose=(box.pose[0], box.pose[1] - 0.4, *first.pose[2:]))
    moved = dataclasses.replace(truth, objects=(out, *truth.objects[1:]))
    assert sorted(judge.inside(moved)) == sorted(set(inside) - {first.name})


#: The tennis ball's radius, m (models/objects/tennis_ball.xml): its body origin is on its surface.
BALL_RADIUS_M = 0.0335


def test_the_verdict_judges_a_rolled_ball_by_its_middle_not_its_origin():
    """A ball out on the table against the box's outer wall, rolled a quarter turn so that its origin (the
    bottom of the ball as the file stands it) points at the wall: the origin is within the margin, the
    ball is not in the box.  Its twin rolled the other way inside the box, against the inner face, is."""
    from services.sim.world import World

    truth = World(cell="torso", scenario="empty_box", seed=SEED).truth()
    judge = box_judge(SEED)
    box = judge.box
    ball = next(o for o in truth.objects if o.name == "obj_tennis_ball")
    wall_out = box.pose[0] + box.inner_size[0] / 2 + box.wall
    table_z = box.pose[2]
    quarter = math.sqrt(0.5)
    # a quarter turn about y takes the body's +z (origin -> centre) to +x: the origin is -x of the centre
    rolled_out = (wall_out, box.pose[1], table_z + BALL_RADIUS_M, quarter, 0.0, quarter, 0.0)
    outside = dataclasses.replace(truth, objects=(dataclasses.replace(ball, pose=rolled_out),))
    middle = judge.centre(outside.objects[0])
    assert middle[0] == pytest.approx(wall_out + BALL_RADIUS_M, abs=POSE_TOL_M)
    assert judge.inside(outside) == []
    inner = box.pose[0] + box.inner_size[0] / 2
    # the other way about y: +z to -x, the origin at the inner face and the centre a radius inside
    rolled_in = (inner, box.pose[1], table_z + box.wall + BALL_RADIUS_M, quarter, 0.0, -quarter, 0.0)
    inside = dataclasses.replace(truth, objects=(dataclasses.replace(ball, pose=rolled_in),))
    assert judge.inside(inside) == ["obj_tennis_ball"]
    assert judge.centre(inside.objects[0])[0] == pytest.approx(inner - BALL_RADIUS_M, abs=POSE_TOL_M)


# ------------------------------------------------------------------ the progress shown


def _event(kind: str, path: str, name: str, detail: str = "", plan: str = "p1") -> PlanEventMsg:
    return PlanEventMsg(stamp_ns=1, plan_id=plan, kind=kind, path=path, name=name, detail=detail)


def test_progress_counts_grasp_attempts_and_names_the_failures():
    sub = "empty_box/take_out/pick_and_place"
    script = [
        _event("entered", "empty_box/look", "look"),
        _event("event", "empty_box/look", "found", "4 object(s); the random at [0.49, 0.051, 0.775]"),
        _event("entered", f"{sub}/grasp", "grasp"),
        _event("event", f"{sub}/grasp", "failure", "grasp: nothing held"),
        _event("event", "empty_box/take_out", "failure", "sub-task pick_and_place"),
        _event("event", "empty_box/back_off", "no_contact", "no contact within 0.15 m"),
        _event("entered", f"{sub}/grasp", "grasp"),
        _event("event", f"{sub}/grasp", "success", "grasp: object held"),
        _event("event", f"{sub}/carry", "collision", "transport: 31 N"),
    ]
    aimed = []
    p = Progress(plan_id="p1", name_of=lambda point: aimed.append(point) or "obj_ball")
    assert not any(p.on_event(e) for e in script)
    assert (p.attempts, p.grasped) == (2, 1)
    assert p.node == "take_out/pick_and_place/grasp"
    assert p.last.startswith("carry: collision")
    assert p.failures == [f"{sub}/grasp: failure (grasp: nothing held) [aimed at obj_ball]",
                          f"{sub}/carry: collision (transport: 31 N) [aimed at obj_ball]"]
    assert aimed == [(0.49, 0.051, 0.775)] * 2  # the last look's choice
    assert not p.on_event(_event("outcome", "empty_box/look", "success"))  # the task's, in the walk
    assert p.on_event(_event("outcome", "", "success", "empty_box ended 'success'"))
    assert (p.outcome, p.message) == ("success", "empty_box ended 'success'")


# ------------------------------------------------------------------ the demo, end to end


def run_demo(tmp_path, cell: str, *args: str) -> tuple[subprocess.CompletedProcess, str]:
    port = free_port()
    env = {**os.environ, "MP_ROUTER_PORT": str(port), "MP_CONNECT": f"tcp/127.0.0.1:{port}", "MP_CELL": cell,
           "MP_RUNS_DIR": str(tmp_path), "MP_STATE_FILE": str(tmp_path / "mp-up.json")}
    out = subprocess.run([sys.executable, "-m", "services.tools.demo", *args], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=DEMO_TIMEOUT_S)
    return out, out.stdout + out.stderr


def summary_figures(text: str) -> dict:
    fig = read_summary(text)
    assert fig is not None, f"no summary in the demo's output:\n{text[-3000:]}"
    return fig


def assert_stopped_cleanly(text: str) -> None:
    m = re.search(r"services stopped: (\d+) of (\d+) with code 0", text)
    assert m, text[-3000:]
    assert int(m.group(2)) == 11, text[-3000:]  # router, sim, perception, 2 arms, 2 hands, 2 executors,
    assert m.group(1) == m.group(2), text[-3000:]  # broker, recorder: every one of them exited 0


def assert_trace_shows_the_run(text: str, cell: str) -> None:
    m = re.search(r"demo: trace (\S+\.mcap)", text)
    assert m, text[-3000:]
    trace = Trace(str(ROOT / m.group(1)))  # relative to the repository, or absolute
    assert not trace.truncated, trace.note
    counts = {(c["topic"], c["schema"]): c["count"] for c in summarize(trace)["channels"]}
    camera = foxglove.derived_topic(keys.camera_stream(cell, "head_rgbd"), foxglove.RGB_SUFFIX)
    annotated = foxglove.derived_topic(keys.perception_annotated(cell), foxglove.IMAGE_SUFFIX)
    assert counts.get((camera, foxglove.RAW_IMAGE), 0) >= 1, sorted(counts)
    assert max(counts.get((annotated, s), 0) for s in (foxglove.RAW_IMAGE, foxglove.COMPRESSED_IMAGE)) >= 1, \
        sorted(counts)
    events = [json.loads(r.data) for r in trace.messages(keys.broker_event(cell))]
    assert any(e["kind"] == "entered" and e["name"] == "grasp" for e in events), events[:5]
    assert any(e["kind"] == "outcome" and e["path"] == "" for e in events), events[-5:]


@pytest.mark.slow
def test_demo_takes_the_objects_out_and_records_the_run(tmp_path):
    cell = "demobox"
    # a few looks, not the plan's 24: the test asks for a run that takes objects out, not for an empty box
    # (tests/test_demo.py's unstable test does), and 24 looks of a box that does not empty add ~20 min to CI
    out, text = run_demo(tmp_path, cell, "--seed", str(SEED), "--max-attempts", str(CI_ATTEMPTS))
    fig = summary_figures(text)
    assert fig["removed"] >= MIN_REMOVED, text[-3000:]
    # nothing leaves the box ungrasped (though one grasp may take two: 5 out in 4 attempts, Dec. 2026)
    assert fig["attempts"] >= fig["grasped"] >= min(fig["removed"], 1), fig
    assert fig["attempts"] <= CI_ATTEMPTS, fig  # the demo's bound on looks reached the plan
    assert fig["sim_s"] > 0 and fig["wall_s"] > 0, fig
    emptied = fig["removed"] == OBJECTS
    assert (out.returncode == 0) == emptied == fig["success"], (out.returncode, fig)
    assert_stopped_cleanly(text)
    assert_trace_shows_the_run(text, cell)


#: Issue 5's must-show: the box emptied on at least 9 of 10 seeds. It does not pass yet (seed 1: the flat
#: toy hammer defeats the grasp); run by hand (make test-unstable) to measure, about 15 min a seed.
@pytest.mark.slow
@pytest.mark.unstable
@pytest.mark.parametrize("seed", range(10))
def test_demo_empties_the_box(tmp_path, seed):
    out, text = run_demo(tmp_path, f"demoseed{seed}", "--seed", str(seed))
    fig = summary_figures(text)
    assert out.returncode == 0 and fig["removed"] == OBJECTS, text[-3000:]
    assert_stopped_cleanly(text)


@pytest.mark.slow
def test_demo_guarded_move_job_stops_on_the_table(tmp_path):
    out, text = run_demo(tmp_path, "demoguarded", "--job", "guarded-move", "--clock", "realtime")
    assert out.returncode == 0, text[-3000:]
    assert "event: contact" in text
    assert re.search(r"contact at x=(\S+) y=(\S+) z=(\S+) m", text), text[-2000:]
    assert_stopped_cleanly(text)


def test_the_summary_reads_back_and_fails_unless_the_box_is_empty():
    p = Progress(plan_id="p1", attempts=6, grasped=4, outcome="failure", message="look entered 17 times",
                 failures=["grasp: failure", "grasp: failure", "carry: collision"])
    code, lines = summary_lines(p, ["toy_hammer"], wall_s=812.4, sim_ns=431_500_000_000, why="")
    assert lines[-3:] == ["  failed attempts:", "    grasp: failure (x2)", "    carry: collision"]
    fig = read_summary("\n".join(lines))
    assert code == 1 and fig == {"removed": 4, "attempts": 6, "grasped": 4, "sim_s": 431.5, "wall_s": 812.4,
                                 "success": False, "outcome": "failure"}
    code, lines = summary_lines(dataclasses.replace(p, outcome="success"), [], 100.0, 50 * 10**9, "")
    assert code == 0 and read_summary("\n".join(lines))["success"]
    code, lines = summary_lines(p, None, 100.0, None, "no outcome within 10 s of wall time")
    assert code == 1 and read_summary("\n".join(lines)) is None  # no verdict: no figure to read
