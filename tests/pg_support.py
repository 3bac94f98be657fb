"""Database URLs for tests: every storage/export test runs on SQLite *and* on a real PostgreSQL.

Use the `db_url` fixture (re-exported by `tests/conftest.py`, so any test under `tests/` can ask
for it) instead of building a SQLite path by hand::

    def test_round_trip(db_url: str) -> None:
        engine = make_engine(db_url)       # a fresh, empty database on each call
        ...

`db_url` is parametrized: `[sqlite]` is a new file in `tmp_path`, `[postgresql]` a new database
created on the test PostgreSQL server for this one test and dropped afterwards (so tests never
see each other's rows and Alembic always starts from an empty schema). The PostgreSQL case carries
the `postgres` marker (`-m "not postgres"` deselects it).

Where the server comes from, in order:
1. `TELETHERM_TEST_PG_URL` (any SQLAlchemy URL of a database whose role may CREATE DATABASE);
   `make test` exports it from `tools/pg_test_server.sh start`;
2. otherwise this module runs `tools/pg_test_server.sh start` itself (a throwaway cluster on a
   loopback port in /tmp) and stops it at the end of the session;
3. otherwise the PostgreSQL cases are skipped with a loud message in the summary — unless
   `TELETHERM_REQUIRE_PG=1` (set by `make test`), where they fail instead: a green `make test`
   means the suite really ran on PostgreSQL.
"""

from __future__ import annotations

import os
import subprocess
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "tools" / "pg_test_server.sh"
ENV_URL = "TELETHERM_TEST_PG_URL"
ENV_REQUIRE = "TELETHERM_REQUIRE_PG"


@dataclass
class PgServer:
    """The test PostgreSQL server of this pytest session (or why there is none)."""

    url: str | None = None
    reason: str = ""
    started_here: bool = False
    skipped_tests: list[str] = field(default_factory=list)


#: One per pytest process; read by the terminal-summary hook in tests/conftest.py.
STATE = PgServer()


def _driver_url(url: str) -> str:
    """SQLAlchemy URL -> libpq URL (drop the `+driver` part) for psycopg's own connect."""
    scheme, sep, rest = url.partition("://")
    return scheme.split("+", 1)[0] + sep + rest


def _with_database(url: str, dbname: str) -> str:
    base, _, _old = url.rpartition("/")
    return f"{base}/{dbname}"


def _start_server() -> PgServer:
    env_url = os.environ.get(ENV_URL)
    if env_url:
        return PgServer(url=env_url)
    if not SCRIPT.exists():
        return PgServer(reason=f"{SCRIPT} is missing")
    # A cluster of our own, in a directory of our own: parallel pytest sessions (several people
    # work in one tree) must not stop each other's server.
    env = {**os.environ, "TELETHERM_PG_DIR": f"/tmp/teletherm-pg-{os.getuid()}-{os.getpid()}"}
    try:
        done = subprocess.run(
            ["bash", str(SCRIPT), "start"], capture_output=True, text=True, timeout=90, env=env
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        return PgServer(reason=f"tools/pg_test_server.sh start failed: {exc}")
    if done.returncode != 0 or not done.stdout.strip():
        tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
        return PgServer(reason="tools/pg_test_server.sh start failed: " + " | ".join(tail))
    return PgServer(url=done.stdout.strip().splitlines()[-1], started_here=True)


@pytest.fixture(scope="session")
def pg_server() -> Iterator[PgServer]:
    """The session's PostgreSQL server (started on first use, stopped at the end if ours)."""
    server = _start_server()
    STATE.url, STATE.reason, STATE.started_here = server.url, server.reason, server.started_here
    try:
        yield STATE
    finally:
        if STATE.started_here:
            env = {
                **os.environ,
                "TELETHERM_PG_DIR": f"/tmp/teletherm-pg-{os.getuid()}-{os.getpid()}",
            }
            subprocess.run(["bash", str(SCRIPT), "stop"], capture_output=True, timeout=60, env=env)


def _no_postgres(request: pytest.FixtureRequest, server: PgServer) -> None:
    msg = (
        "PostgreSQL NOT TESTED: no PostgreSQL server for the storage suite "
        f"({server.reason}); install Debian's postgresql or set {ENV_URL}"
    )
    if os.environ.get(ENV_REQUIRE) == "1":
        pytest.fail(msg + f" [{ENV_REQUIRE}=1]")
    STATE.skipped_tests.append(request.node.nodeid)
    pytest.skip(msg)


@pytest.fixture
def pg_database_url(request: pytest.FixtureRequest, pg_server: PgServer) -> Iterator[str]:
    """A fresh, empty PostgreSQL database for one test; dropped (forcibly) afterwards."""
    if pg_server.url is None:
        _no_postgres(request, pg_server)
    import psycopg  # in the dev extras; imported late so SQLite-only runs do not need it

    assert pg_server.url is not None
    admin = _driver_url(pg_server.url)
    name = "t_" + uuid.uuid4().hex[:16]
    with psycopg.connect(admin, autocommit=True, connect_timeout=10) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    try:
        yield _with_database(pg_server.url, name)
    finally:
        with psycopg.connect(admin, autocommit=True, connect_timeout=10) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """A SQLAlchemy URL of a fresh, empty database: SQLite file, then PostgreSQL database."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'teletherm.db'}"
    return str(request.getfixturevalue("pg_database_url"))


def terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    """Shout when PostgreSQL cases were skipped: a quiet skip would hide an untested backend."""
    if not STATE.skipped_tests:
        return
    terminalreporter.section("PostgreSQL NOT TESTED", sep="!", red=True, bold=True)
    terminalreporter.line(
        f"{len(STATE.skipped_tests)} PostgreSQL test(s) skipped: {STATE.reason}", red=True
    )
    terminalreporter.line(
        f"run `tools/pg_test_server.sh install` as root, or set {ENV_URL}", red=True
    )
