"""``mp plan validate FILE``, ``mp plan render FILE -o OUT.svg``, ``mp plan run FILE --embodiment E``.

``run`` walks the plan from this process over the bus (``services/broker/runner.py`` with the bus
executor), printing each node entered, event and outcome; the broker service will run the same walk.

``validate`` checks the task against the vocabularies of the embodiments it may run on, built here
from the executor's primitive modules (no bus needed): ``--embodiment torso/right`` restricts it to one.
With ``--input NAME=VALUE`` (values parse as JSON when they can) it also checks the plan's inputs:
missing, unknown, wrongly typed.  Exit status 0 when valid, 1 with one line per problem (file, node,
field, what), 2 for a file that does not load.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

from common import tasks
from common.config import add_common_args
from common.service import Bus
from services.broker import render
from services.executor.cli import parse_params

#: The embodiments whose vocabularies a task is checked against by default.
EMBODIMENTS = ("torso/right", "torso/left")


def local_vocabularies(embodiments: tuple[str, ...] = EMBODIMENTS) -> list[list[dict]]:
    """The vocabulary documents of ``embodiments``, built from this checkout's primitive modules."""
    from services.executor import vocabulary

    logging.getLogger("executor.vocabulary").setLevel(logging.ERROR)
    return [vocabulary.build(vocabulary.embodiment_for(e)).document() for e in embodiments]


def _load(path: str) -> tasks.Task | None:
    try:
        return tasks.load_task(path)
    except tasks.TaskError as e:
        print(f"mp plan: {e}", file=sys.stderr)
        return None


def _validate(args: argparse.Namespace) -> int:
    task = _load(args.file)
    if task is None:
        return 2
    try:
        inputs = parse_params(args.input) if args.input else None
        vocabs = local_vocabularies((args.embodiment,) if args.embodiment else EMBODIMENTS)
    except ValueError as e:
        print(f"mp plan validate: {e}", file=sys.stderr)
        return 2
    issues = tasks.validate(task, tasks.Library(args.library), vocabs, inputs)
    if args.json:
        print(json.dumps([vars(i) for i in issues]))
    for i in issues if not args.json else ():
        print(i)
    if not issues and not args.json:
        print(
            f"{args.file}: task {task.name!r} is valid ({len(task.nodes)} nodes, outcomes "
            f"{list(task.outcomes)})"
        )
    return 1 if issues else 0


def _render(args: argparse.Namespace) -> int:
    task = _load(args.file)
    if task is None:
        return 2
    try:
        out = render.render(task, args.output, render.perceptual_names(local_vocabularies()))
    except ValueError as e:
        print(f"mp plan render: {e}", file=sys.stderr)
        return 2
    print(out)
    return 0


def _run(args: argparse.Namespace) -> int:
    """Validate against the embodiment's vocabulary on the bus, then walk the plan node by node."""
    import zenoh

    from common.config import config_from_args
    from services.broker.bus_executor import BusExecutor, RoleExecutor
    from services.broker.runner import PlanError, PlanRun
    from services.executor.cli import fetch_vocabulary, side_of

    task = _load(args.file)
    if task is None:
        return 2
    try:
        inputs = parse_params(args.input)
        bindings = tasks.parse_bindings(",".join(args.embodiment))
        sides = {emb: side_of(emb) for emb in bindings.values()}
    except ValueError as e:
        print(f"mp plan run: {e}", file=sys.stderr)
        return 2
    library = tasks.Library(args.library)
    with zenoh.open(config_from_args(args)) as session:
        vocabularies = {}
        for emb, side in sides.items():
            try:
                vocabularies[emb] = json.loads(fetch_vocabulary(Bus(session), args.cell, side).document_json)
            except (TimeoutError, RuntimeError) as e:
                print(f"mp plan run: no vocabulary from the executor of {emb}: {e}", file=sys.stderr)
                return 1
        issues = tasks.validate(task, library, list(vocabularies.values()), inputs)
        issues += tasks.check_bindings(task, library, bindings, vocabularies)
        if issues:
            for i in issues:
                print(i)
            return 1

        def show(e) -> None:
            print(
                f"{e.kind:8s} {'/'.join(e.path)}: {e.name}" + (f" ({e.detail})" if e.detail else ""),
                flush=True,
            )

        walk = PlanRun(task, library, inputs, on_event=show)
        try:
            executor = RoleExecutor({role: BusExecutor(session, args.cell, emb, args.wall_timeout)
                                     for role, emb in bindings.items()})
            outcome = walk.run(executor)
        except PlanError as e:
            print(f"mp plan run: {e}", file=sys.stderr)
            return 1
    print(f"outcome: {outcome} ({walk.message})")
    return 0 if outcome == task.outcomes[0] else 1


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plan", help="check (validate) and draw (render) a task of the plan library")
    ps = p.add_subparsers(dest="plan_command", metavar="SUBCOMMAND")
    p.set_defaults(func=lambda _a: (p.print_help(), 2)[1])
    v = ps.add_parser("validate", help="check a task before anything runs")
    v.add_argument("file")
    v.add_argument("--embodiment", default="", help="check against this embodiment only (torso/right, ...)")
    v.add_argument(
        "--input",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a plan input; given any, missing and wrongly typed inputs are errors too",
    )
    v.add_argument("--library", default=str(tasks.PLANS_DIR), help="directory of the plan library")
    v.add_argument("--json", action="store_true", help="print the problems as a JSON list")
    v.set_defaults(func=_validate)
    r = ps.add_parser("render", help="draw a task's graph (SVG or PNG)")
    r.add_argument("file")
    r.add_argument("-o", "--output", required=True, help="OUT.svg or OUT.png")
    r.set_defaults(func=_render)
    x = ps.add_parser("run", help="validate against an executor's vocabulary, then run the plan on it")
    x.add_argument("file")
    x.add_argument("--embodiment", required=True, action="append",
                   help="ROBOT/SIDE for a one-role task, or ROLE=ROBOT/SIDE once per role")
    x.add_argument("--input", action="append", default=[], metavar="NAME=VALUE", help="a plan input")
    x.add_argument("--library", default=str(tasks.PLANS_DIR), help="directory of the plan library")
    x.add_argument("--wall-timeout", type=float, default=600.0, help="wall seconds per primitive")
    add_common_args(x)
    x.set_defaults(func=_run)
