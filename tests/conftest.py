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
# One BLAS thread, as the commands that fit (identify-plant, autotune, simulate) and bench/ set:
# OpenBLAS threads on the small matrices of the tuning fits and simulators only contend, and on
# a loaded 2-core machine they spin: scipy's expm of a 6 x 6 took 17 ms instead of 0.08 ms
# (load 15), the identification tests 390 s instead of 42 s. Set before anything imports numpy
# (no pytest plugin does); subprocess servers and workers inherit it.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from tests.pg_support import db_url, pg_database_url, pg_server, terminal_summary

# The tiers (markers `process`, `browser`, `postgres`, `slow`) and their enforcement.
pytest_plugins = ["tests.support.tiers"]

__all__ = ["db_url", "pg_database_url", "pg_server"]


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    terminal_summary(terminalreporter)
