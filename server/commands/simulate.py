"""`teletherm simulate`: run the thermal teleoperator headless, faster than real time.

Placeholder registered so that `--help` works; the owning issue replaces it.
"""

from __future__ import annotations

import argparse
from typing import Any


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "simulate",
        help="run the thermal teleoperator headless, faster than real time",
        description="run the thermal teleoperator headless, faster than real time.",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    print("teletherm simulate: not available yet")
    return 2
