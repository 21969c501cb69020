"""The ``mp`` command: one entry point, one module per subcommand.

Each subcommand lives in the package of the service it belongs to and exposes
``add_parser(subparsers)`` (which must set ``func``) -- imported lazily so that
``mp --help`` stays fast and a broken optional part never breaks the rest.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: subcommand -> module providing add_parser(subparsers)
SUBCOMMANDS: dict[str, str] = {
    "up": "services.launcher.cli",
    "down": "services.launcher.cli",
    "ps": "services.launcher.cli",
    "trace": "services.recorder.trace_cli",
    "guarded-move": "services.tools.guarded_move",
    "primitives": "services.executor.cli",
    "run": "services.executor.cli",
    "plan": "services.broker.plan_cli",
    "submit": "services.broker.cli",
    "status": "services.broker.cli",
    "plans": "services.broker.cli",
    "cancel": "services.broker.cli",
    "experiment": "services.experiment.cli",
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mp", description="Manipulation primitives: cell, drivers, tools.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    seen: set[str] = set()
    for name, module in SUBCOMMANDS.items():
        if module in seen or (only is not None and name != only):
            continue
        seen.add(module)
        try:
            importlib.import_module(module).add_parser(sub)
        except ImportError as e:  # a part not installed: say so, keep the rest
            sub.add_parser(name, help=f"(unavailable: {e})")
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    only = argv[0] if argv and argv[0] in SUBCOMMANDS else None
    parser = build_parser(only)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
