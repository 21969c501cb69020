"""Tasks and plans (Sec. 3.2): the format, its published schema, validation that names the problem,
the rendering, and ``mp plan validate|render``.

The vocabularies are the real ones of the torso's executors, built from the primitive modules.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import pytest

from common import tasks
from services.broker import render
from services.broker.plan_cli import local_vocabularies
from tests.zenoh_helpers import ROOT

POSE = [0.5, -0.2, 1.0, 0.0, 1.0, 0.0, 0.0]


@pytest.fixture(scope="module")
def vocabs():
    return local_vocabularies()


def base_doc() -> dict:
    """A valid two-node task: transport then grasp."""
    return {
        "task": "t",
        "outcomes": ["success", "failure"],
        "inputs": {"where": {"type": "pose"}},
        "nodes": [
            {
                "id": "go",
                "primitive": "transport",
                "params": {"target": "$inputs.where"},
                "on": {"success": "take", "default": "failure"},
            },
            {
                "id": "take",
                "primitive": "grasp",
                "params": {"approach": "$nodes.go.outputs.pose"},
                "on": {"success": "success", "default": "failure"},
            },
        ],
    }


def problems(doc: dict, vocabs, inputs=None, library: tasks.Library | None = None) -> list[str]:
    task = tasks.task_from_doc(doc, "t.yaml")
    return [str(i) for i in tasks.validate(task, library or tasks.Library(), vocabs, inputs)]


def test_every_task_of_the_library_is_valid(vocabs):
    library = tasks.Library()
    assert not library.broken, library.broken
    assert "pick_and_place" in library.tasks
    for name, task in library.tasks.items():
        assert task.name == name  # the file's stem
        assert tasks.validate(task, library, vocabs) == [], name


def test_the_published_schema_is_the_one_the_code_checks():
    assert tasks.SCHEMA_PATH.read_text() == tasks.schema_text(), (
        "run: python -c 'from common import tasks; ...'"
    )
    for path in tasks.PLANS_DIR.glob("*.yaml"):
        assert path.read_text().startswith("# yaml-language-server: $schema=task.schema.json"), path


def test_on_stays_a_key_not_a_yaml_boolean():
    doc = tasks.parse_yaml("nodes:\n  - id: a\n    on: {success: b}\nflag: yes\nother: true\n")
    assert doc["nodes"][0]["on"] == {"success": "b"}
    assert doc["flag"] == "yes" and doc["other"] is True


def test_a_valid_task_and_its_plan_inputs(vocabs):
    assert problems(base_doc(), vocabs) == []
    assert problems(base_doc(), vocabs, {"where": POSE}) == []
    assert problems(base_doc(), vocabs, {}) == ["t.yaml:inputs.where: missing input 'where' (pose)"]
    bad = problems(base_doc(), vocabs, {"where": [0, 0, 1, 2, 0, 0, 0], "extra": 1})
    assert "t.yaml:inputs.extra: unknown input 'extra'; the task takes ['where']" in bad
    assert any("inputs.where: the quaternion" in b and "norm 2.0000" in b for b in bad)


def _edit(path: str, value) -> dict:
    """base_doc() with the field at ``path`` (dotted, list indices as numbers) set to value (None deletes)."""
    doc = copy.deepcopy(base_doc())
    *parents, last = path.split(".")
    node = doc
    for p in parents:
        node = node[int(p)] if p.isdigit() else node[p]
    if value is None:
        del node[int(last) if last.isdigit() else last]
    else:
        node[int(last) if last.isdigit() else last] = value
    return doc


@pytest.mark.parametrize(
    "path, value, expected",
    [
        ("nodes.1.primitive", "grab", "t.yaml:node take:primitive: unknown primitive 'grab'; known: ["),
        (
            "nodes.1.on",
            {"success": "success", "cap_lost": "failure", "default": "failure"},
            "t.yaml:node take:on.cap_lost: 'grasp' cannot emit 'cap_lost'",
        ),
        (
            "nodes.1.on",
            {"success": "success"},
            "t.yaml:node take:on: events ['failure', 'timeout', 'no_contact', "
            "'object_lost', 'finger_lost'] go nowhere",
        ),
        (
            "nodes.1.on",
            {"success": "elsewhere", "default": "failure"},
            "t.yaml:node take:on.success: 'elsewhere' is neither a node nor an outcome",
        ),
        ("nodes.0.on", {"default": "failure"}, "t.yaml:node take: unreachable from the start node 'go'"),
        (
            "nodes.0.params",
            {"target": "$inputs.there"},
            "t.yaml:node go:params.target: '$inputs.there': no input",
        ),
        ("nodes.0.params", {"target": "$input.where"}, "is not a reference: $inputs.NAME"),
        (
            "nodes.0.params",
            {"force_threshold_n": 500.0},
            "t.yaml:node go:params.force_threshold_n: 500.0 N is out of range [0.1, 200.0] N",
        ),
        (
            "nodes.0.params",
            {"force_threshold_n": "hard"},
            "params.force_threshold_n: 'hard' is not a finite number",
        ),
        ("nodes.0.params", {"use_planner": 1}, "params.use_planner: 1 is not true or false"),
        (
            "nodes.0.params",
            {"velocity_limits": [0.1, "x"]},
            "params.velocity_limits: [1] = 'x' is not a finite",
        ),
        (
            "nodes.0.params",
            {"waypoints": [[0.4, 0.0, 0.9, 0.0, 1.0, 0.0, "x"]]},
            "params.waypoints: [0][6] = 'x' is not a finite",
        ),
        ("nodes.0.params", {"waypoints": [0.4]}, "params.waypoints: [0] = 0.4 is not a list"),
        (
            "nodes.0.params",
            {"speed": 1.0},
            "t.yaml:node go:params.speed: unknown parameter 'speed'; valid: [",
        ),
        ("nodes.0.params", {"timeout_s": -1.0}, "params.timeout_s: -1.0 s is out of range"),
        ("start", "nowhere", "t.yaml:start: start node 'nowhere' is not a node"),
        (
            "inputs.where",
            {"type": "pose", "default": [1, 2]},
            "t.yaml:inputs.where.default: [1, 2] is not a pose",
        ),
    ],
)
def test_each_problem_is_named_with_file_node_and_field(vocabs, path, value, expected):
    found = problems(_edit(path, value), vocabs)
    assert any(expected in f for f in found), found


def test_a_loop_with_no_exit_is_refused_a_loop_with_one_is_not(vocabs):
    doc = base_doc()
    doc["nodes"][1]["on"] = {"success": "go", "default": "go"}  # grasp forever
    doc["nodes"][0]["on"] = {"success": "take", "default": "take"}
    found = problems(doc, vocabs)
    assert any("node go:on: no path from 'go' to an outcome" in f for f in found), found
    doc["nodes"][1]["on"] = {"success": "success", "default": "go"}  # retry on failure: a cycle with an exit
    assert problems(doc, vocabs) == []


def test_a_result_is_used_only_where_its_node_has_run_on_every_path(vocabs):
    doc = base_doc()
    doc["nodes"].insert(
        1,
        {"id": "look", "primitive": "explore", "params": {}, "on": {"contact": "take", "default": "failure"}},
    )
    doc["nodes"][0]["on"] = {"success": "take", "collision": "look", "default": "failure"}
    doc["nodes"][2]["params"] = {"approach": "$nodes.look.outputs.contact_pose"}
    found = problems(doc, vocabs)
    assert any(
        "node take:params.approach: '$nodes.look.outputs.contact_pose': node 'look' has not run on every "
        "path to 'take'" in f
        for f in found
    ), found
    doc["nodes"][2]["params"] = {"approach": "$nodes.go.outputs.pose"}  # go dominates take
    assert problems(doc, vocabs) == []


def test_a_result_that_may_not_exist_yet_needs_a_json_fallback(vocabs):
    doc = base_doc()
    doc["nodes"].insert(
        1,
        {"id": "look", "primitive": "explore", "params": {}, "on": {"contact": "take", "default": "failure"}},
    )
    doc["nodes"][0]["on"] = {"success": "take", "collision": "look", "default": "failure"}
    # look has not run on every path to take, nor take before its own first visit: with a fallback, both do
    doc["nodes"][2]["params"] = {"approach": f"$nodes.look.outputs.contact_pose | {json.dumps(POSE)}"}
    doc["nodes"][2]["on"] = {"success": "success", "failure": "go", "default": "failure"}
    doc["nodes"][1]["params"] = {"max_distance_m": "$nodes.look.measurements.distance_m | 0.1"}
    assert problems(doc, vocabs) == []
    doc["nodes"][1]["params"] = {"max_distance_m": "$nodes.look.measurements.distance_m | 10 cm"}
    found = problems(doc, vocabs)
    assert len(found) == 1 and "node look:params.max_distance_m: '$nodes.look.measurements.distance_m | " \
        "10 cm': fallback '10 cm' is not a JSON value" in found[0], found
    doc["nodes"][1]["params"] = {"max_distance_m": "$nodes.look.measurements.distance_m"}
    found = problems(doc, vocabs)
    assert any("node 'look' has not run on every path to 'look'; give a fallback" in f for f in found), found


def test_dominators_of_a_diamond():
    doc = {
        "task": "d",
        "outcomes": ["done"],
        "nodes": [
            {"id": "a", "primitive": "explore", "on": {"contact": "b", "default": "c"}},
            {"id": "b", "primitive": "explore", "on": {"default": "d"}},
            {"id": "c", "primitive": "explore", "on": {"default": "d"}},
            {"id": "d", "primitive": "explore", "on": {"default": "done"}},
        ],
    }
    dom = tasks.dominators(tasks.task_from_doc(doc))
    assert dom == {"a": {"a"}, "b": {"a", "b"}, "c": {"a", "c"}, "d": {"a", "d"}}


def test_sub_tasks_their_inputs_and_recursion(vocabs, tmp_path):
    sub = {**base_doc(), "task": "fetch"}
    (tmp_path / "fetch.yaml").write_text(json.dumps(sub))
    parent = {
        "task": "twice",
        "outcomes": ["done", "failed"],
        "inputs": {"where": {"type": "pose"}},
        "nodes": [
            {
                "id": "one",
                "task": "fetch",
                "params": {"where": "$inputs.where"},
                "on": {"success": "two", "failure": "failed"},
            },
            {"id": "two", "task": "fetch", "on": {"success": "done", "failure": "failed"}},
        ],
    }
    library = tasks.Library(tmp_path)
    found = problems(parent, vocabs, library=library)
    assert found == ["t.yaml:node two:params: sub-task 'fetch' needs input 'where' (pose)"]
    parent["nodes"][1]["on"] = {"success": "done", "timeout": "failed", "default": "failed"}
    parent["nodes"][1]["params"] = {"where": POSE}
    assert any(
        "'fetch' cannot emit 'timeout'; it emits ['success', 'failure']" in f
        for f in problems(parent, vocabs, library=library)
    )
    # recursion: a task that includes itself first, with no way out
    loop = {
        "task": "loop",
        "outcomes": ["done"],
        "nodes": [{"id": "again", "task": "loop", "on": {"done": "done"}}],
    }
    (tmp_path / "loop.yaml").write_text(json.dumps(loop))
    library = tasks.Library(tmp_path)
    found = [str(i) for i in tasks.validate(library.get("loop"), library, vocabs)]
    assert any("'loop' starts by including itself: infinite recursion" in f for f in found), found
    # a broken file is named when a task refers to it
    (tmp_path / "broken.yaml").write_text("task: broken\nnodes: [")
    parent["nodes"][0]["task"] = "broken"
    found = problems(parent, vocabs, library=tasks.Library(tmp_path))
    assert any("node one:task: task 'broken' does not load:" in f and "not YAML" in f for f in found), found


def test_a_file_off_the_format_names_the_field():
    with pytest.raises(tasks.TaskError, match=r"t.yaml: nodes/0: 'on' is a required property"):
        tasks.task_from_doc(_edit("nodes.0.on", None), "t.yaml")
    with pytest.raises(tasks.TaskError, match=r"nodes/1: .* is valid under each of"):
        tasks.task_from_doc(_edit("nodes.1.task", "other"), "t.yaml")  # primitive and task at once
    with pytest.raises(tasks.TaskError, match=r"t.yaml: \(top\): 'outcomes' is a required property"):
        tasks.task_from_doc(_edit("outcomes", None), "t.yaml")


def test_render_draws_every_node_event_and_outcome(tmp_path):
    task = tasks.load_task(tasks.PLANS_DIR / "pick_and_place.yaml")
    svg = render.render(task, tmp_path / "pp.svg")
    text = svg.read_text()
    for n in task.nodes:
        assert n.id in text and (n.primitive or "") in text
    for label in ("success", "failure", "no_contact, default", "collision, default"):
        assert label in text
    png = render.render(task, tmp_path / "pp.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    with pytest.raises(ValueError, match="must end in .svg or .png"):
        render.render(task, tmp_path / "pp.pdf")
    pos = render.layout(task)
    assert pos["to_object"][1] > pos["grasp"][1] > pos["let_go"][1] > pos["success"][1]  # layers down


def mp(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "common.cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=120
    )


def test_mp_plan_validate_and_render(tmp_path):
    ok = mp("plan", "validate", "plans/pick_and_place.yaml")
    assert ok.returncode == 0 and "is valid (5 nodes" in ok.stdout, ok.stderr
    bad_doc = _edit("nodes.1.primitive", "grab")
    bad = tmp_path / "bad.yaml"
    bad.write_text(json.dumps(bad_doc))
    out = mp("plan", "validate", str(bad), "--embodiment", "torso/left")
    assert out.returncode == 1 and f"{bad}:node take:primitive: unknown primitive 'grab'" in out.stdout
    missing = mp(
        "plan", "validate", "plans/pick_and_place.yaml", "--input", f"object_approach={json.dumps(POSE)}"
    )
    assert missing.returncode == 1 and "missing input 'place_approach' (pose)" in missing.stdout
    gone = mp("plan", "validate", str(tmp_path / "nope.yaml"))
    assert gone.returncode == 2 and "cannot read" in gone.stderr
    drawn = mp("plan", "render", "plans/pick_and_place.yaml", "-o", str(tmp_path / "pp.svg"))
    assert drawn.returncode == 0 and Path(tmp_path / "pp.svg").stat().st_size > 1000
