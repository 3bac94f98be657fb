"""`teletherm board-emulator`: serve the board protocol on pseudo-terminals.

Placeholder registered so that `--help` works; the owning issue replaces it.
"""

from __future__ import annotations

import argparse
from typing import Any


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "board-emulator",
        help="serve the board protocol on pseudo-terminals, backed by the simulator",
        description="serve the board protocol on pseudo-terminals, backed by the simulator.",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    print("teletherm board-emulator: not available yet")
    return 2
