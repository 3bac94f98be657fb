"""`teletherm board-check PORT [PORT]`: is this board conformant to docs/protocol.md?

    $ teletherm board-check /dev/ttyACM0                  # one two-channel board
    $ teletherm board-check /dev/ttyACM0 /dev/ttyACM1     # two one-channel boards
    $ teletherm board-check socket://rig:7000 --json      # any pyserial URL; JSON report

For a firmware author bringing up a board: it speaks to the board over its port as the
host would, and also as a hostile host would (garbage, truncated and corrupted frames, wrong
channel counts, out-of-range Config), and prints one verdict per numbered clause of
docs/protocol.md with the figures measured (telemetry period and jitter on the board's own
clock, heartbeat round trip, the watchdog's drive-off time). Exit status 0 only when no
clause failed; 1 when one did; 2 for bad arguments.

It drives each channel briefly (up to the board's declared maximum current for ~0.1 s, a
tenth of it until the watchdog trips): keep fingers and objects off the modules. Takes about
10 s per board. Run it right after power-up to check the power-up clause (5.1) too.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from server.commands.errors import UsageError


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "board-check",
        help="conformance test of a board against docs/protocol.md, over its serial port",
        description="Check a Peltier board against docs/protocol.md, clause by clause, over "
        "its serial port (or any pyserial URL). Exit status 0 only when every clause holds. "
        "Drives each channel briefly: keep fingers and objects off the modules.",
    )
    parser.add_argument("ports", nargs="+", metavar="PORT", help="one or two ports/URLs")
    parser.add_argument(
        "--baud", type=int, default=921_600, help="UART baud rate (default %(default)s)"
    )
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from drivers.boardcheck.report import as_json, text
    from drivers.boardcheck.run import check

    if len(args.ports) > 2:
        raise UsageError(f"one or two ports, got {len(args.ports)}")
    if len(set(args.ports)) != len(args.ports):
        raise UsageError("the same port twice: give a two-channel board's port once")
    if args.baud <= 0:
        raise UsageError(f"--baud must be > 0, got {args.baud}")
    if not args.json:
        print("board-check: driving each channel briefly; keep fingers off the modules",
              file=sys.stderr, flush=True)  # fmt: skip
    result = check(list(args.ports), baudrate=args.baud)
    if args.json:
        print(json.dumps(as_json(result), indent=2))
    else:
        print(text(result))
    return 0 if result.passed else 1
