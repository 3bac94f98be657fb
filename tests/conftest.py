"""Fixtures shared by the whole suite.

`db_url` (SQLite and PostgreSQL, see tests/pg_support.py): use it for every storage/export test.
"""

from __future__ import annotations

import pytest

from tests.pg_support import db_url, pg_database_url, pg_server, terminal_summary

__all__ = ["db_url", "pg_database_url", "pg_server"]


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    terminal_summary(terminalreporter)
