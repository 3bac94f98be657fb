"""Engine, session factory and schema migration for teletherm's database.

SQLite by default — one file, `teletherm.db`, in the data directory — with the settings that keep
a single-writer station robust (REFERENCES §6, Qcodes#1194 "database is locked"): WAL journal,
foreign keys enforced, a busy timeout, `synchronous=NORMAL` (durable at each checkpoint, and with
WAL a crash loses at most the last transactions, never corrupts). Any other SQLAlchemy URL works
(PostgreSQL for a lab that pools stations).

The schema changes only through Alembic (`migrations/`): `upgrade(url)` brings a database to the
head revision and is called by `teletherm serve` at start and by `teletherm db upgrade`.

Resolution order for the URL: an explicit `--db` URL, then `$TELETHERM_DB`, then
`sqlite:///<data dir>/teletherm.db` with the data dir from `--data-dir`, `$TELETHERM_DATA_DIR`,
or `./data`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event, inspect
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import StaticPool

from server.storage.errors import StorageError

DB_FILENAME = "teletherm.db"
BUSY_TIMEOUT_MS = 5000
REPO_ROOT = Path(__file__).resolve().parents[2]
MIGRATIONS_DIR = REPO_ROOT / "migrations"


class DatabaseError(StorageError):
    """A database could not be opened or migrated (bad URL, unreachable server, bad revision)."""


def default_data_dir() -> Path:
    return Path(os.environ.get("TELETHERM_DATA_DIR", "data"))


def resolve_url(db: str | None = None, data_dir: str | os.PathLike[str] | None = None) -> str:
    """The database URL from the command line, the environment, or the data directory."""
    if db:
        return db
    env = os.environ.get("TELETHERM_DB")
    if env:
        return env
    directory = Path(data_dir) if data_dir is not None else default_data_dir()
    return f"sqlite:///{(directory / DB_FILENAME).resolve()}"


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    try:
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
        cursor.execute("PRAGMA synchronous=NORMAL")
    finally:
        cursor.close()


def make_engine(url: str, **kwargs: Any) -> Engine:
    """An engine for `url`; SQLite files get their directory created and the pragmas above.

    `sqlite://` (in memory) shares one connection across threads so that tests see one database.
    """
    try:
        parsed = make_url(url)
    except Exception as exc:
        raise DatabaseError(f"not a database URL: {url!r} ({exc})") from exc
    if parsed.get_backend_name() == "sqlite":
        database = parsed.database or ""
        if database in ("", ":memory:"):
            kwargs.setdefault("poolclass", StaticPool)
        else:
            Path(database).parent.mkdir(parents=True, exist_ok=True)
        connect_args = kwargs.setdefault("connect_args", {})
        connect_args.setdefault("check_same_thread", False)
        connect_args.setdefault("timeout", BUSY_TIMEOUT_MS / 1000)
        engine = create_engine(parsed, **kwargs)
        event.listen(engine, "connect", _sqlite_pragmas)
        return engine
    kwargs.setdefault("pool_pre_ping", True)
    return create_engine(parsed, **kwargs)


def session_factory(engine: Engine) -> sessionmaker[Session]:
    """Sessions that keep loaded attributes after commit (rows are handed to API responses)."""
    return sessionmaker(engine, expire_on_commit=False)


@contextmanager
def transaction(factory: sessionmaker[Session]) -> Iterator[Session]:
    """One short transaction: commit on success, roll back on any error."""
    with factory() as session, session.begin():
        yield session


def _alembic_config(engine: Engine | None = None, url: str | None = None) -> Any:
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    if url is not None:
        config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    if engine is not None:
        config.attributes["engine"] = engine
    return config


def _with_engine(target: str | Engine) -> tuple[Engine, bool]:
    if isinstance(target, Engine):
        return target, False
    return make_engine(target), True


def upgrade(target: str | Engine, revision: str = "head") -> None:
    """Migrate the database at `target` (a URL or an engine) up to `revision`."""
    _run("upgrade", target, revision)


def downgrade(target: str | Engine, revision: str) -> None:
    """Migrate the database at `target` down to `revision` (e.g. "-1" or "base")."""
    _run("downgrade", target, revision)


def _run(direction: str, target: str | Engine, revision: str) -> None:
    from alembic import command
    from alembic.util import CommandError

    engine, owned = _with_engine(target)
    try:
        getattr(command, direction)(_alembic_config(engine), revision)
    except CommandError as exc:
        raise DatabaseError(f"{direction} to {revision!r} failed: {exc}") from exc
    finally:
        if owned:
            engine.dispose()


def current_revision(target: str | Engine) -> str | None:
    """The revision the database is at, or None for an empty (unmigrated) database."""
    from alembic.runtime.migration import MigrationContext

    engine, owned = _with_engine(target)
    try:
        with engine.connect() as connection:
            return MigrationContext.configure(connection).get_current_revision()
    finally:
        if owned:
            engine.dispose()


def head_revision() -> str | None:
    from alembic.script import ScriptDirectory

    return ScriptDirectory.from_config(_alembic_config()).get_current_head()


def history() -> list[tuple[str, str | None, str]]:
    """(revision, down_revision, message) from base to head."""
    from alembic.script import ScriptDirectory

    script = ScriptDirectory.from_config(_alembic_config())
    rows = []
    for rev in script.walk_revisions():
        down = rev.down_revision
        rows.append(
            (rev.revision, down if isinstance(down, str) or down is None else str(down), rev.doc)
        )
    return list(reversed(rows))


def has_tables(engine: Engine) -> bool:
    return bool(inspect(engine).get_table_names())


def open_database(target: str | Engine) -> tuple[Engine, sessionmaker[Session]]:
    """Start-up in one call: migrate to head, mark runs left open as interrupted, return factory."""
    from server.storage.recovery import mark_interrupted

    engine, _owned = _with_engine(target)
    upgrade(engine)
    factory = session_factory(engine)
    mark_interrupted(factory)
    return engine, factory
