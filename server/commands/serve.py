"""`teletherm serve`: run the control loop and the web server (console, subject page, API).

Placeholder registered so that `--help` works; the owning issue replaces it.
"""

from __future__ import annotations

import argparse
from typing import Any


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "serve",
        help="run the control loop and the web server (console, subject page, API)",
        description="run the control loop and the web server (console, subject page, API).",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    print("teletherm serve: not available yet")
    return 2
