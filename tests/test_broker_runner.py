"""The plan walk (services/broker/runner.py) against a scripted executor (like py_trees' StatusQueue).

The executor fake answers each primitive from a queue of results and records what it was asked:
the walk's order, the parameters it resolved, and its state between steps are what is asserted.
"""

from __future__ import annotations

import json
from collections import deque

import pytest

from common import tasks
from services.broker import runner
from services.broker.plan_cli import local_vocabularies
from services.broker.runner import NodeResult, PlanError, PlanRun
from tests.test_tasks import base_doc

A = [0.5, -0.2, 1.0, 0.0, 1.0, 0.0, 0.0]
B = [0.5, 0.2, 1.0, 0.0, 1.0, 0.0, 0.0]


class ScriptedExecutor:
    """Answers each primitive with the next result scripted for it (``success`` when none is left)."""

    def __init__(self, **script: list[NodeResult]):
        self.script = {k: deque(v) for k, v in script.items()}
        self.calls: list[tuple[str, dict]] = []
        self.roles: list[str] = []

    def run(self, primitive, params, role=tasks.DEFAULT_ROLE):
        self.calls.append((primitive, dict(params)))
        self.roles.append(role)
        queue = self.script.get(primitive)
        return queue.popleft() if queue else NodeResult("success")


def library_task(name: str) -> tasks.Task:
    return tasks.Library().get(name)


def test_pick_and_place_runs_its_nodes_in_order_with_the_inputs_bound():
    events = []
    run = PlanRun(
        library_task("pick_and_place"),
        tasks.Library(),
        {"object_approach": A, "place_approach": B},
        on_event=events.append,
    )
    ex = ScriptedExecutor()
    assert run.run(ex) == "success"
    assert [c[0] for c in ex.calls] == ["transport", "grasp", "transport", "place", "release"]
    assert ex.calls[0][1] == {"target": A, "waypoints": [], "obstacles": []}
    assert ex.calls[1][1] == {"approach": A, "pregrasp_size": 1.0, "max_alignments": 10,
                              "pregrasp_type": "default"}
    assert ex.calls[2][1] == {"target": B, "waypoints": [], "obstacles": [],  # the inputs' defaults
                              "planner_clearance_m": 0.01, "force_threshold_n": 15.0, "online_legs": 0,
                              "holding": True}
    entered = [e.name for e in events if e.kind == "entered"]
    assert entered == ["to_object", "grasp", "carry", "put_down", "let_go"]
    assert events[-1].kind == "outcome" and events[-1].name == "success"


def test_an_event_follows_its_edge_and_default_catches_the_rest():
    ex = ScriptedExecutor(grasp=[NodeResult("no_contact", "no contact within 0.2 m")])
    run = PlanRun(
        library_task("pick_and_place"), tasks.Library(), {"object_approach": A, "place_approach": B}
    )
    assert run.run(ex) == "failure"
    assert [c[0] for c in ex.calls] == ["transport", "grasp"]
    ex = ScriptedExecutor(transport=[NodeResult("success"), NodeResult("timeout")])
    run = PlanRun(
        library_task("pick_and_place"), tasks.Library(), {"object_approach": A, "place_approach": B}
    )
    assert run.run(ex) == "failure"  # timeout: the default edge
    assert run.state()["frames"][0]["results"]["carry"]["event"] == "timeout"


def retry_task() -> tasks.Task:
    """go -> take; take fails -> go again (a cycle); take's approach is go's output."""
    doc = base_doc()
    doc["task"] = "retry"
    doc["nodes"][1]["on"] = {"success": "success", "default": "go"}
    return tasks.task_from_doc(doc)


def test_a_cycle_repeats_and_results_bind_from_the_latest_pass():
    ex = ScriptedExecutor(
        transport=[NodeResult("success", outputs={"pose": A}), NodeResult("success", outputs={"pose": B})],
        grasp=[NodeResult("object_lost"), NodeResult("success")],
    )
    run = PlanRun(retry_task(), tasks.Library(), {"where": A})
    assert run.run(ex) == "success"
    assert [c[0] for c in ex.calls] == ["transport", "grasp", "transport", "grasp"]
    assert ex.calls[1][1] == {"approach": A} and ex.calls[3][1] == {"approach": B}


def test_a_missing_result_names_node_and_key():
    ex = ScriptedExecutor(transport=[NodeResult("success", outputs={"end": A})])
    run = PlanRun(retry_task(), tasks.Library(), {"where": A})
    run.step(ex)
    with pytest.raises(
        PlanError,
        match=r"retry: node 'take': approach = \$nodes.go.outputs.pose: node 'go' has "
        r"no outputs 'pose' \(it has \['end'\]\)",
    ):
        run.step(ex)


def test_a_sub_task_gets_its_inputs_and_its_outcome_is_the_parent_node_event(tmp_path):
    (tmp_path / "retry.yaml").write_text(
        json.dumps(
            {
                "task": "retry",
                "outcomes": ["success", "failure"],
                "inputs": {"where": {"type": "pose"}},
                "nodes": [
                    {
                        "id": "go",
                        "primitive": "transport",
                        "params": {"target": "$inputs.where"},
                        "on": {"success": "success", "default": "failure"},
                    }
                ],
            }
        )
    )
    parent = tasks.task_from_doc(
        {
            "task": "both",
            "outcomes": ["done", "failed"],
            "nodes": [
                {
                    "id": "first",
                    "task": "retry",
                    "params": {"where": A},
                    "on": {"success": "second", "failure": "failed"},
                },
                {
                    "id": "second",
                    "task": "retry",
                    "params": {"where": B},
                    "on": {"success": "done", "failure": "failed"},
                },
            ],
        }
    )
    events = []
    ex = ScriptedExecutor(transport=[NodeResult("success"), NodeResult("collision")])
    run = PlanRun(parent, tasks.Library(tmp_path), {}, on_event=events.append)
    assert run.run(ex) == "failed"
    assert [c[1]["target"] for c in ex.calls] == [A, B]
    outcomes = [(e.path[0], e.name) for e in events if e.kind == "outcome"]
    assert outcomes == [("both/first", "success"), ("both/second", "failure"), ("both/second", "failed")]


def test_a_walk_resumes_from_its_persisted_state():
    inputs = {"object_approach": A, "place_approach": B}
    whole = ScriptedExecutor()
    PlanRun(library_task("pick_and_place"), tasks.Library(), inputs).run(whole)
    first = ScriptedExecutor()
    run = PlanRun(library_task("pick_and_place"), tasks.Library(), inputs)
    run.step(first)
    run.step(first)
    saved = json.loads(json.dumps(run.state()))  # what the broker writes to SQLite
    assert saved["frames"][0]["node"] == "carry"
    rest = ScriptedExecutor()
    resumed = PlanRun(library_task("pick_and_place"), tasks.Library(), inputs, state=saved)
    assert resumed.run(rest) == "success"
    assert first.calls + rest.calls == whole.calls


def test_preempted_ends_the_plan_and_a_runaway_loop_is_stopped(monkeypatch):
    ex = ScriptedExecutor(grasp=[NodeResult("preempted", "cancel from mp cancel")])
    run = PlanRun(
        library_task("pick_and_place"), tasks.Library(), {"object_approach": A, "place_approach": B}
    )
    assert run.run(ex) == "preempted" and run.message == "cancel from mp cancel"
    monkeypatch.setattr(runner, "MAX_STEPS", 7)
    forever = ScriptedExecutor(
        grasp=[NodeResult("failure")] * 100, transport=[NodeResult("success", outputs={"pose": A})] * 100
    )
    run = PlanRun(retry_task(), tasks.Library(), {"where": A})
    assert run.run(forever) == "failure" and "runaway loop" in run.message
    assert len(forever.calls) == 7


def test_each_node_runs_on_its_role_and_a_sub_task_runs_on_its_nodes_role():
    """A hand-over shaped like Fig. 3.18: holder grasps, turner unscrews and carries the cap."""
    doc = {
        "task": "two_arms",
        "roles": {"holder": {"doc": "holds the bottle"}, "turner": {"doc": "turns the cap"}},
        "inputs": {"p": {"type": "pose", "default": A}},
        "outcomes": ["success", "failure"],
        "nodes": [
            {
                "id": "hold",
                "primitive": "grasp",
                "role": "holder",
                "on": {"success": "turn", "default": "failure"},
            },
            {
                "id": "turn",
                "primitive": "unscrew",
                "role": "turner",
                "on": {"success": "cap", "default": "failure"},
            },
            {
                "id": "cap",
                "task": "pick_and_place",
                "role": "turner",
                "params": {"object_approach": "$inputs.p", "place_approach": "$inputs.p"},
                "on": {"success": "success", "default": "failure"},
            },
        ],
    }
    task = tasks.task_from_doc(doc, "two_arms.yaml")
    library = tasks.Library()
    assert tasks.role_primitives(task, library) == {
        "holder": {"grasp"},
        "turner": {"unscrew", "transport", "grasp", "place", "release"},
    }
    ex = ScriptedExecutor()
    assert PlanRun(task, library, {}).run(ex) == "success"
    assert list(zip([c[0] for c in ex.calls], ex.roles, strict=True)) == [
        ("grasp", "holder"),
        ("unscrew", "turner"),
        ("transport", "turner"),
        ("grasp", "turner"),
        ("transport", "turner"),
        ("place", "turner"),
        ("release", "turner"),
    ]
    # the bindings: every role bound, none left over, each embodiment able to run its role's primitives
    vocab = {
        "torso/left": [{"name": n} for n in ("grasp", "transport")],
        "panda/arm": [{"name": n} for n in ("grasp", "transport", "place", "release")],
    }
    issues = [
        str(i)
        for i in tasks.check_bindings(
            task, library, {"holder": "torso/left", "turner": "panda/arm", "spare": "torso/right"}, vocab
        )
    ]
    assert issues == [
        "two_arms.yaml:roles.spare: role 'spare' is bound to torso/right but no node runs on it; "
        "roles: ['holder', 'turner']",
        "two_arms.yaml:roles.turner: panda/arm cannot run ['unscrew'] (role 'turner'): its vocabulary has "
        "['grasp', 'place', 'release', 'transport']",
    ]
    missing = tasks.check_bindings(task, library, {"holder": "torso/left"}, vocab)
    assert [i.field for i in missing] == ["roles.turner"] and "is not bound" in missing[0].message
    bad = tasks.task_from_doc({**doc, "nodes": [{**doc["nodes"][0], "role": "helper"}]}, "x.yaml")
    assert any(
        i.field == "role" and "unknown role 'helper'" in i.message for i in tasks.validate(bad, library, [])
    )


def _found(x: float, **more) -> NodeResult:
    approach = [x, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0]
    above = [x, 0.0, 1.08, 0.0, 1.0, 0.0, 0.0]
    return NodeResult(
        "found",
        outputs={"approach": approach, "approach_waypoints": [above], "carry_waypoints": [above],
                 "above": above, "over_centre": [0.45, 0.0, 1.08, 0.0, 1.0, 0.0, 0.0], "count": 1,
                 "preshape": "default", **more},
    )


EMPTY_BOX_INPUTS = {"box_min": [0.3, -0.15, 0.75], "box_max": [0.6, 0.15, 0.9], "place_approach": B,
                    "park": B}


def test_empty_box_repeats_its_pick_and_place_until_none_is_left():
    """The library's empty_box with a scripted perceptual primitive: three objects, one pick failing once."""
    script = {
        "approach_vector": [_found(0.40), _found(0.45), _found(0.45, avoided=[[0.45, 0.0, 0.9]]),
                            _found(0.50), NodeResult("none_left")],
        "grasp": [NodeResult("success"), NodeResult("no_contact")],
        "explore": [NodeResult("no_contact", outputs={"start_position": [0.45, 0.0, 0.9]})],  # the back-off
    }
    ex = ScriptedExecutor(**script)
    events = []
    run = PlanRun(library_task("empty_box"), tasks.Library(), EMPTY_BOX_INPUTS, on_event=events.append)
    assert run.run(ex) == "success"
    looks = [p for name, p in ex.calls if name == "approach_vector"]
    assert len(looks) == 5 and all(p["bounds_min"] == EMPTY_BOX_INPUTS["box_min"] for p in looks)
    assert {(p["strategy"], p["error"]) for p in looks} == {("vision", "none")}  # the inputs' defaults
    # each pick goes to the object the latest look found, and the failed one is looked at again
    to_objects = [p["target"][0] for name, p in ex.calls if name == "transport" and p["target"] != B]
    assert to_objects == [0.40, 0.45, 0.45, 0.50]
    carries = [p for name, p in ex.calls if name == "transport" and p["target"] == B and "waypoints" in p]
    assert carries[0]["waypoints"] == [[0.40, 0.0, 1.08, 0.0, 1.0, 0.0, 0.0]]
    # the failed pick: the hand opens, backs off straight up and out of the camera's view, then looks again
    names = [name for name, _ in ex.calls]
    failed = names.index("grasp", names.index("grasp") + 1)
    assert names[failed + 1:failed + 5] == ["release", "explore", "transport", "approach_vector"]
    assert ex.calls[failed + 2][1]["direction"] == [0, 0, 1] and ex.calls[failed + 3][1]["target"] == B
    # and that look takes the object where the failed grasp was last (the back-off began there); before the
    # first failure there is none (the reference's fallback)
    assert [p["avoid_position"] for p in looks] == [None, None, [0.45, 0.0, 0.9], [0.45, 0.0, 0.9],
                                                    [0.45, 0.0, 0.9]]
    # and the places the last look remembers (its `avoided`; none before a look has said any)
    assert [p["avoid_earlier"] for p in looks] == [[], [], [], [[0.45, 0.0, 0.9]], []]
    assert [e.name for e in events if e.kind == "outcome"][-1] == "success"


def test_a_failed_way_out_of_the_box_climbs_straight_up_and_tries_again():
    """A failed pick whose way out fails (the planner refuses its start; then a path meets a wall): the hand
    climbs to over the approach by the on-line controller alone and goes out from there; the plan goes on."""
    refused = NodeResult("failure", "transport: planning failed: the start configuration already touches: "
                                    "right_f2_dist_geom on wall_1")
    script = {
        "approach_vector": [_found(0.40), _found(0.45), NodeResult("none_left")],
        "grasp": [NodeResult("no_contact"), NodeResult("success")],
        # to_object, out_of_view (refused), climb_out, out_of_view (a wall), climb_out, out_of_view
        "transport": [NodeResult("success"), refused, NodeResult("success"),
                      NodeResult("collision", "transport: ||F|| = 38 N >= 30 N"), NodeResult("success")],
    }
    ex = ScriptedExecutor(**script)
    assert PlanRun(library_task("empty_box"), tasks.Library(), EMPTY_BOX_INPUTS).run(ex) == "success"
    names = [name for name, _ in ex.calls]
    assert names[:9] == ["approach_vector", "transport", "grasp", "release", "explore",
                         "transport", "transport", "transport", "transport"]
    above = [0.40, 0.0, 1.08, 0.0, 1.0, 0.0, 0.0]
    climbs = [p for name, p in ex.calls if name == "transport" and p.get("use_planner") is False]
    assert len(climbs) == 2 and all(p["target"] == above and "obstacles" not in p for p in climbs)
    # a hand that does not open in 10 s has a finger caught: the back-off and the climb free it, not waiting
    assert ex.calls[3] == ("release", {"timeout_s": 10.0})
    assert names.count("approach_vector") == 3 and names.count("grasp") == 2  # a second pick, none left


def test_a_climb_that_meets_a_wall_goes_up_and_inward_to_over_the_box_middle_and_the_plan_goes_on():
    """A hand caught on a wall: the way out is refused, the straight climb collides (84 N measured): the hand
    goes to over the box's middle by the on-line controller (up and away from any wall), then out."""
    refused = NodeResult("failure", "transport: planning failed: the start configuration already touches: "
                                    "right_f2_dist_geom on wall_1")
    script = {
        "approach_vector": [_found(0.40), _found(0.45), NodeResult("none_left")],
        "grasp": [NodeResult("no_contact"), NodeResult("success")],
        # to_object, out_of_view (refused), climb_out (a wall), to_centre, out_of_view
        "transport": [NodeResult("success"), refused, NodeResult("collision", "transport: ||F|| = 84 N"),
                      NodeResult("success"), NodeResult("success")],
    }
    ex = ScriptedExecutor(**script)
    assert PlanRun(library_task("empty_box"), tasks.Library(), EMPTY_BOX_INPUTS).run(ex) == "success"
    moves = [p for name, p in ex.calls if name == "transport"]
    assert moves[2]["target"] == [0.40, 0.0, 1.08, 0.0, 1.0, 0.0, 0.0]  # the climb, to over the approach
    assert moves[3]["target"] == [0.45, 0.0, 1.08, 0.0, 1.0, 0.0, 0.0] and moves[3]["use_planner"] is False
    assert moves[4]["target"] == B  # then out of view, and the next look
    names = [name for name, _ in ex.calls]
    assert names.count("approach_vector") == 3 and names.count("grasp") == 2


def test_a_way_out_that_keeps_failing_ends_the_plan():
    out_and_climb = [NodeResult("failure"), NodeResult("success")] * 40  # the way out fails, the climb not
    ex = ScriptedExecutor(approach_vector=[_found(0.4)], grasp=[NodeResult("no_contact")],
                          transport=[NodeResult("success"), *out_and_climb])
    inputs = {**EMPTY_BOX_INPUTS, "max_attempts": 3}
    assert PlanRun(library_task("empty_box"), tasks.Library(), inputs).run(ex) == "failure"
    climbs = [p for name, p in ex.calls if name == "transport" and p.get("use_planner") is False]
    assert len(climbs) == 3  # climb_out's max_visits
    ex = ScriptedExecutor(approach_vector=[_found(0.4)], grasp=[NodeResult("no_contact")],
                          transport=[NodeResult("success"), NodeResult("failure"), NodeResult("collision"),
                                     NodeResult("collision")])
    assert PlanRun(library_task("empty_box"), tasks.Library(), EMPTY_BOX_INPUTS).run(ex) == "failure"
    # the climb failed too, and the way to over the box's middle: the end
    assert [name for name, _ in ex.calls][-3:] == ["transport", "transport", "transport"]
    assert ex.calls[-1][1]["target"] == _found(0.4).outputs["over_centre"]


def test_a_loop_past_max_visits_ends_by_its_edge():
    ex = ScriptedExecutor(approach_vector=[_found(0.4)] * 30, grasp=[NodeResult("no_contact")] * 30)
    events = []
    run = PlanRun(library_task("empty_box"), tasks.Library(), EMPTY_BOX_INPUTS, on_event=events.append)
    assert run.run(ex) == "failure"
    looks = library_task("empty_box").inputs["max_attempts"]["default"]  # the plan's bound, 24
    assert sum(1 for name, _ in ex.calls if name == "approach_vector") == looks
    stop = [e for e in events if e.kind == "event" and e.name == "max_visits"]
    assert stop and f"look entered {looks + 1} times (max {looks})" in stop[0].detail
    # a blind strategy, given more attempts
    ex = ScriptedExecutor(approach_vector=[_found(0.4)] * 40, grasp=[NodeResult("no_contact")] * 40)
    inputs = {**EMPTY_BOX_INPUTS, "strategy": "random", "max_attempts": 30, "over_z": 0.9}
    assert PlanRun(library_task("empty_box"), tasks.Library(), inputs).run(ex) == "failure"
    looks = [p for name, p in ex.calls if name == "approach_vector"]
    assert len(looks) == 30 and looks[0]["strategy"] == "random" and looks[0]["top_m"] == 0.9
    # max_visits is an event like the others: a node with the bound must route it
    doc = {
        "task": "t",
        "outcomes": ["done"],
        "nodes": [
            {
                "id": "a",
                "primitive": "explore",
                "max_visits": 2,
                "on": {
                    "contact": "a",
                    "no_contact": "done",
                    "success": "done",
                    "failure": "done",
                    "timeout": "done",
                },
            }
        ],
    }
    issues = tasks.validate(tasks.task_from_doc(doc, "t.yaml"), tasks.Library(), local_vocabularies())
    assert [str(i) for i in issues] == [
        "t.yaml:node a:on: events ['max_visits'] go nowhere: give each a next node, or add 'default'"
    ]


def _looping(max_visits, inputs) -> dict:
    """A task whose one node loops on contact, bounded by ``max_visits``."""
    return {"task": "t", "inputs": inputs, "outcomes": ["done", "stopped"],
            "nodes": [{"id": "a", "primitive": "explore", "max_visits": max_visits,
                       "on": {"contact": "a", "max_visits": "stopped", "default": "done"}}]}


def test_max_visits_may_come_from_an_integer_input():
    doc = _looping("$inputs.tries", {"tries": {"type": "integer", "default": 2}})
    task = tasks.task_from_doc(doc, "t.yaml")
    assert tasks.validate(task, tasks.Library(), local_vocabularies()) == []
    for bound, expected in ((None, 2), (5, 5)):
        ex = ScriptedExecutor(explore=[NodeResult("contact")] * 10)
        inputs = {} if bound is None else {"tries": bound}
        assert PlanRun(task, tasks.Library(), inputs).run(ex) == "stopped"
        assert len(ex.calls) == expected
    # a bad value at run time is the plan's error, naming the node and the value
    run = PlanRun(task, tasks.Library(), {"tries": 0})
    with pytest.raises(PlanError, match=r"node 'a': max_visits = \$inputs.tries = 0: not an integer >= 1"):
        run.run(ScriptedExecutor(explore=[NodeResult("contact")]))


@pytest.mark.parametrize("inputs, why", [
    ({}, "'$inputs.tries': no input 'tries'; inputs: []"),
    ({"tries": {"type": "number", "default": 2.0}},
     "'$inputs.tries': input 'tries' is a number, not an integer"),
    ({"tries": {"type": "integer", "default": 0}}, "'$inputs.tries': the default 0 is not >= 1"),
])
def test_max_visits_from_an_input_is_checked(inputs, why):
    task = tasks.task_from_doc(_looping("$inputs.tries", inputs), "t.yaml")
    issues = [str(i) for i in tasks.validate(task, tasks.Library(), local_vocabularies())]
    assert issues == [f"t.yaml:node a:max_visits: {why}"]


def test_max_visits_must_be_a_number_or_an_input_reference():
    with pytest.raises(tasks.TaskError, match="max_visits"):
        tasks.task_from_doc(_looping("$nodes.a.outputs.n", {}), "t.yaml")
