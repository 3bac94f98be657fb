"""The recorder on a database that refuses writes: the failure is reported through `on_error`
(the server's way to put the drive in the safe state), once per episode, and nothing is lost.

A real SQLite file; "read-only" is a second engine on the same file opened with `mode=ro`, so
the writes fail inside SQLite exactly as on a read-only filesystem."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from sqlalchemy import create_engine, select

from server.storage.db import open_database
from server.storage.models import Recording, SampleChunk
from server.storage.recorder import Recorder

COLUMNS = ("t_s", "T_display_c", "tick")


def rows(first: int, n: int) -> np.ndarray:
    tick = np.arange(first, first + n, dtype=float)
    return np.column_stack((tick / 1000.0, np.full(n, 32.0), tick))


def wait_for(predicate: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def test_failed_writes_are_reported_once_per_episode_and_nothing_is_lost(tmp_path: Path) -> None:
    db = tmp_path / "teletherm.db"
    engine, factory = open_database(f"sqlite:///{db}")
    read_only = create_engine(f"sqlite:///file:{db}?mode=ro&uri=true")
    reports: list[str] = []
    recorder = Recorder(
        engine,
        COLUMNS,
        1000.0,
        chunk_samples=100,
        poll_s=0.01,
        on_error=reports.append,
        error_report_s=3600.0,
    )
    try:
        rec_id = recorder.start()
        recorder.offer(rows(1, 150))
        assert wait_for(lambda: recorder.written_samples >= 100)
        assert reports == []
        recorder.engine = read_only  # the database turns read-only mid-recording
        for k in range(5):
            recorder.offer(rows(151 + 100 * k, 100))
        assert wait_for(lambda: recorder.errors >= 3), "the writes did not fail"
        assert len(reports) == 1, reports  # once per episode, not once per attempt
        # SQLite's own words, without the SQL statement and its parameters
        assert reports[0] == "OperationalError: attempt to write a readonly database", reports
        assert "attempt to write a readonly database" in recorder.status()["last_error"]
        recorder.engine = engine  # writable again: the kept samples go in
        assert wait_for(lambda: recorder.written_samples >= 600)
        recorder.engine = read_only  # a second episode is reported again
        recorder.offer(rows(651, 100))
        assert wait_for(lambda: len(reports) == 2)
        recorder.engine = engine
        summary = recorder.stop()
    finally:
        recorder.close()
        read_only.dispose()
    assert summary is not None and summary["n_samples"] == 750 and recorder.dropped_samples == 0
    with factory() as s:
        rec = s.get(Recording, rec_id)
        assert rec is not None and rec.n_samples == 750 and rec.state == "complete"
        n = sum(c.n_samples for c in s.scalars(select(SampleChunk)))
        assert n == 750
    engine.dispose()


def test_a_failing_on_error_does_not_stop_the_writer(tmp_path: Path) -> None:
    db = tmp_path / "teletherm.db"
    engine, _factory = open_database(f"sqlite:///{db}")
    read_only = create_engine(f"sqlite:///file:{db}?mode=ro&uri=true")

    def broken(message: str) -> None:
        raise RuntimeError("the handler itself fails")

    recorder = Recorder(engine, COLUMNS, 1000.0, chunk_samples=100, poll_s=0.01, on_error=broken)
    try:
        recorder.start()
        recorder.engine = read_only
        recorder.offer(rows(1, 100))
        assert wait_for(lambda: recorder.errors >= 1)
        recorder.engine = engine
        assert wait_for(lambda: recorder.written_samples == 100), "the writer thread died"
        recorder.stop()
    finally:
        recorder.close()
        read_only.dispose()
        engine.dispose()
