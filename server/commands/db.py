"""`teletherm db`: manage the database schema (Alembic migrations).

    teletherm db upgrade [REVISION]      migrate to REVISION (default: head)
    teletherm db current                 the database's revision (and whether it is the head)
    teletherm db history                 every revision, base to head
    teletherm db downgrade REVISION      migrate down (-1, base...); dropped tables lose their data

The database is found as the server finds it: `--db URL`, `$TELETHERM_DB`, or
`teletherm.db` in `--data-dir` / `$TELETHERM_DATA_DIR` / `./data`.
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
    parser.add_argument("--db", metavar="URL", help="SQLAlchemy URL (default: $TELETHERM_DB)")
    parser.add_argument(
        "--data-dir", metavar="DIR", help="directory of the default SQLite file (default: ./data)"
    )
    actions = parser.add_subparsers(dest="db_action", metavar="ACTION")
    up = actions.add_parser("upgrade", help="migrate to a revision (default: head)")
    up.add_argument("revision", nargs="?", default="head")
    actions.add_parser("current", help="show the database's revision")
    actions.add_parser("history", help="list the revisions, base to head")
    down = actions.add_parser("downgrade", help="migrate down to a revision (-1, base, an id)")
    down.add_argument("revision")
    parser.set_defaults(func=run, db_parser=parser)


def run(args: argparse.Namespace) -> int:
    from server.commands.errors import UsageError
    from server.storage import db

    action = getattr(args, "db_action", None)
    if action is None:
        args.db_parser.print_help()
        return 2
    url = db.resolve_url(args.db, args.data_dir)
    try:
        if action == "history":
            head = db.head_revision()
            for revision, down, message in db.history():
                mark = " (head)" if revision == head else ""
                print(f"{down or '<base>'} -> {revision}{mark}: {message.splitlines()[0]}")
            return 0
        if action == "current":
            current = db.current_revision(url)
            head = db.head_revision()
            state = "head" if current == head else "behind head; run `teletherm db upgrade`"
            print(f"{_display(url)}: {current or '<empty>'} ({state})")
            return 0 if current == head else 1
        if action == "upgrade":
            db.upgrade(url, args.revision)
        else:
            db.downgrade(url, args.revision)
        print(f"{_display(url)}: now at {db.current_revision(url) or '<base>'}")
        return 0
    except db.DatabaseError as exc:
        raise UsageError(str(exc)) from exc


def _display(url: str) -> str:
    """The URL with any password masked."""
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)
