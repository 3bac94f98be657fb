"""Fixtures shared by the whole suite.

The harness (servers, polling, tiers) is tests/support/.

`db_url` (SQLite and PostgreSQL, see tests/pg_support.py): use it for every storage/export test.
"""

from __future__ import annotations

import os

import pytest

# Every `teletherm serve` a test starts would spin a SCHED_FIFO loop; several at once exhaust this
# 2-core machine's real-time budget (the kernel throttles RT tasks). Tests run at SCHED_OTHER
# unless one asks for real-time explicitly; subprocess servers inherit it through os.environ.
os.environ.setdefault("TELETHERM_REALTIME", "false")

from tests.pg_support import db_url, pg_database_url, pg_server, terminal_summary

# The tiers (markers `process`, `browser`, `postgres`, `slow`) and their enforcement.
pytest_plugins = ["tests.support.tiers"]

__all__ = ["db_url", "pg_database_url", "pg_server"]


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    terminal_summary(terminalreporter)
