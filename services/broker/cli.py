"""``mp submit FILE --embodiment E [--input NAME=VALUE] [--wait]``, ``mp status [ID]``, ``mp plans``,
``mp cancel ID``.

``submit`` sends the task file's content (so the broker runs what was submitted, whatever its library
holds) and prints the plan id, or every validation error (exit 1).  ``--wait`` follows the plan's
events until its outcome (exit 0 on the task's first outcome, e.g. ``success``).
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time

import yaml
import zenoh

from common import codec, keys, tasks
from common.config import add_common_args, config_from_args
from common.messages import (
    PlanCancelReply,
    PlanEventMsg,
    PlanQuery,
    PlanStatusReply,
    PlanSubmit,
    PlanSubmitReply,
)
from common.service import Bus
from services.executor.cli import parse_params


def _submit(args: argparse.Namespace) -> int:
    try:
        doc = tasks.parse_yaml(open(args.file).read())
        task = tasks.task_from_doc(doc, args.file)
        inputs = parse_params(args.input)
    except (tasks.TaskError, ValueError, OSError, yaml.YAMLError) as e:
        print(f"mp submit: {e}", file=sys.stderr)
        return 2
    with zenoh.open(config_from_args(args)) as session:
        bus = Bus(session)
        events: queue.Queue[PlanEventMsg] = queue.Queue()
        sub = bus.subscribe(keys.broker_event(args.cell), PlanEventMsg, lambda m, _k: events.put(m))
        try:
            answer = bus.query(
                keys.broker_submit(args.cell),
                PlanSubmit(
                    task_json=json.dumps(doc),
                    embodiment=",".join(args.embodiment),
                    inputs_json=json.dumps(inputs),
                ),
                PlanSubmitReply,
                timeout_s=30.0,
            )
        except (TimeoutError, RuntimeError, codec.CodecError) as e:
            print(f"mp submit: {e}", file=sys.stderr)
            return 1
        if not answer.accepted:
            for err in answer.errors:
                print(err)
            return 1
        print(f"plan {answer.plan_id}", flush=True)
        if not args.wait:
            return 0
        deadline = time.monotonic() + args.wall_timeout
        while time.monotonic() < deadline:
            try:
                e = events.get(timeout=1.0)
            except queue.Empty:
                continue
            if e.plan_id != answer.plan_id:
                continue
            print(f"{e.kind:8s} {e.path}: {e.name}" + (f" ({e.detail})" if e.detail else ""), flush=True)
            if e.kind == "outcome" and not e.path:
                return 0 if e.name == task.outcomes[0] else 1
        sub.undeclare()
    print(f"mp submit: no outcome within {args.wall_timeout} s", file=sys.stderr)
    return 1


def _status(args: argparse.Namespace) -> int:
    plan_id = getattr(args, "plan_id", "") or ""
    with zenoh.open(config_from_args(args)) as session:
        try:
            st = Bus(session).query(
                keys.broker_status(args.cell), PlanQuery(plan_id=plan_id), PlanStatusReply, timeout_s=10.0
            )
        except (TimeoutError, RuntimeError, codec.CodecError) as e:
            print(f"mp status: {e}", file=sys.stderr)
            return 1
    if st.error:
        print(f"mp status: {st.error}", file=sys.stderr)
        return 1
    plans = json.loads(st.plans_json)
    if args.json:
        print(json.dumps(plans))
        return 0
    for p in plans:
        print(
            f"{p['id']}  {p['task']:20s} {p['embodiment']:12s} {p['status']:11s} {p['outcome']:10s} "
            f"at {p['at'] or '-'}  {p['message']}"
        )
        if plan_id:
            for e in p["events"]:
                print(f"    {e['seq']:4d} {e['kind']:8s} {e['path']}: {e['name']} {e['detail']}")
    return 0


def _cancel(args: argparse.Namespace) -> int:
    with zenoh.open(config_from_args(args)) as session:
        try:
            ans = Bus(session).query(
                keys.broker_cancel(args.cell),
                PlanQuery(plan_id=args.plan_id),
                PlanCancelReply,
                timeout_s=10.0,
            )
        except (TimeoutError, RuntimeError, codec.CodecError) as e:
            print(f"mp cancel: {e}", file=sys.stderr)
            return 1
    print("cancelled" + (f" ({ans.reason})" if ans.reason else "") if ans.ok else f"mp cancel: {ans.reason}")
    return 0 if ans.ok else 1


def add_parser(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("submit", help="submit a plan to the broker")
    s.add_argument("file")
    s.add_argument(
        "--embodiment",
        required=True,
        action="append",
        help="ROBOT/SIDE (torso/right, ...) for a one-role task, or ROLE=ROBOT/SIDE, "
        "once per role of the task",
    )
    s.add_argument("--input", action="append", default=[], metavar="NAME=VALUE", help="a plan input")
    s.add_argument("--wait", action="store_true", help="follow the plan to its outcome")
    s.add_argument("--wall-timeout", type=float, default=3600.0, help="wall seconds to wait with --wait")
    add_common_args(s)
    s.set_defaults(func=_submit)
    st = sub.add_parser("status", help="a plan's status and history (or every plan's status)")
    st.add_argument("plan_id", nargs="?", default="")
    st.add_argument("--json", action="store_true")
    add_common_args(st)
    st.set_defaults(func=_status)
    ps = sub.add_parser("plans", help="every plan the broker holds")
    ps.add_argument("--json", action="store_true")
    add_common_args(ps)
    ps.set_defaults(func=_status)
    c = sub.add_parser("cancel", help="cancel a running plan (its primitive is preempted, the arm stops)")
    c.add_argument("plan_id")
    add_common_args(c)
    c.set_defaults(func=_cancel)
