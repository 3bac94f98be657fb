"""`teletherm db`: manage the database schema (Alembic migrations).

Placeholder registered so that `--help` works; the owning issue replaces it.
"""

from __future__ import annotations

import argparse
from typing import Any


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "db",
        help="manage the database schema (Alembic migrations)",
        description="manage the database schema (Alembic migrations).",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    print("teletherm db: not available yet")
    return 2
