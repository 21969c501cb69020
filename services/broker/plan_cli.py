"""``mp plan validate FILE`` and ``mp plan render FILE -o OUT.svg``: check and draw a task.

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
