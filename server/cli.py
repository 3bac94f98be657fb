"""The `teletherm` command: one subcommand per user task.

Each subcommand lives in its own module under `server.commands` and exposes
`register(subparsers) -> None`, which adds its parser and sets `func(args) -> int`.
The modules are imported by name (COMMANDS) when the parser is built, with no guard: a module
that fails to import stops every subcommand with its traceback, because a broken module is a bug
to see, not to hide. `teletherm --help` stays fast because each module keeps its heavy imports
(numpy, the loop, the database, uvicorn) inside the functions that need them. `UsageError`
(server.commands.errors) is printed as one line, exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from server import __version__
from server.commands.errors import UsageError

#: (subcommand module, one-line summary) in the order `--help` lists them.
COMMANDS: tuple[tuple[str, str], ...] = (
    ("serve", "run the control loop and the web server (console, subject page, API)"),
    ("simulate", "run the thermal teleoperator headless, faster than real time"),
    ("board_emulator", "serve the board protocol on pseudo-terminals, backed by the simulator"),
    ("board_check", "conformance test of a board against docs/protocol.md, over its port"),
    ("identify_plant", "identify the rig's plant (modules, stack, sensors): a station profile"),
    ("autotune", "propose PID gains for every loop of every scheme, from a station profile"),
    ("db", "manage the database schema (Alembic migrations)"),
    ("relay", "relay a master-slave link with delay, jitter, loss and reordering"),
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="teletherm",
        description="Operator console and experiment server for thermal teleoperation.",
    )
    parser.add_argument("--version", action="version", version=f"teletherm {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name, _summary in COMMANDS:
        module = importlib.import_module(f"server.commands.{module_name}")
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return int(func(args) or 0)
    except UsageError as exc:
        print(f"teletherm {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
