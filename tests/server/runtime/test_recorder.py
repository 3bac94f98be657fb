"""The recorder on a real database: chunks in order, lossless, recordings closed properly."""

from __future__ import annotations

import time

import numpy as np
from sqlalchemy import select

from server.storage.db import open_database
from server.storage.models import Recording, SampleChunk
from server.storage.recorder import Recorder

COLUMNS = ("t_s", "T_display_c", "tick")


def make_rows(first: int, n: int) -> np.ndarray:
    tick = np.arange(first, first + n, dtype=float)
    return np.column_stack((tick / 1000.0, 32.0 + np.sin(tick) / 3.0, tick))


def test_every_offered_sample_is_stored_in_order(db_url: str) -> None:
    engine, factory = open_database(db_url)
    recorder = Recorder(engine, COLUMNS, 1000.0, chunk_samples=1000)
    try:
        rec_id = recorder.start()
        sent = []
        tick = 1
        for n in [7] * 300 + [13] * 30:  # 2,490 samples in odd batch sizes
            batch = make_rows(tick, n)
            recorder.offer(batch)
            sent.append(batch)
            tick += n
        summary = recorder.stop()
        recorder.offer(make_rows(tick, 50))  # after stop: not recorded
    finally:
        recorder.close()
    expected = np.concatenate(sent)
    assert summary == {"recording_id": rec_id, "n_samples": 2490, "chunks": 3, "state": "complete"}
    with factory() as db:
        rec = db.get(Recording, rec_id)
        assert rec is not None and rec.state == "complete" and rec.n_samples == 2490
        assert rec.ended_at is not None and rec.rate_hz == 1000.0
        chunks = db.scalars(
            select(SampleChunk)
            .where(SampleChunk.recording_id == rec_id)
            .order_by(SampleChunk.chunk_index)
        ).all()
        assert [c.chunk_index for c in chunks] == [0, 1, 2]
        assert [c.n_samples for c in chunks] == [1000, 1000, 490]
        parts = []
        for c in chunks:
            assert c.columns == "t_s,T_display_c,tick"
            block = np.frombuffer(c.data, dtype="<f8").reshape(3, c.n_samples).T
            assert c.t_start_s == block[0, 0] and c.t_end_s == block[-1, 0]
            parts.append(block)
    np.testing.assert_array_equal(np.concatenate(parts), expected)  # bit for bit
    engine.dispose()


def test_close_ends_an_active_recording_as_interrupted(db_url: str) -> None:
    engine, factory = open_database(db_url)
    recorder = Recorder(engine, COLUMNS, 500.0)
    rec_id = recorder.start()
    recorder.offer(make_rows(1, 250))
    recorder.close()
    with factory() as db:
        rec = db.get(Recording, rec_id)
        assert rec is not None and rec.state == "interrupted" and rec.n_samples == 250
    assert recorder.status()["active"] is False
    engine.dispose()


def test_offers_without_an_active_recording_are_ignored(db_url: str) -> None:
    engine, factory = open_database(db_url)
    recorder = Recorder(engine, COLUMNS, 1000.0)
    recorder.offer(make_rows(1, 100))
    assert recorder.stop() is None
    recorder.close()
    with factory() as db:
        assert db.scalars(select(SampleChunk)).all() == []
    engine.dispose()


def test_a_chunk_holds_one_flush_of_samples_at_the_loop_rate(db_url: str) -> None:
    """Fed in real time (5-sample batches every 5 ms at 1 kHz), the chunks are the documented
    500 samples (0.5 s, the flush that bounds a kill -9's loss): a 1,000-sample chunk never
    filled before the flush cut it (issue 14 item 9)."""
    engine, factory = open_database(db_url)
    recorder = Recorder(engine, COLUMNS, 1000.0)
    assert recorder.chunk_samples == 500 == round(1000.0 * recorder.flush_after_s)
    try:
        rec_id = recorder.start()
        tick, start = 1, time.monotonic()
        while tick <= 3000:  # 3 s of samples, paced by the clock (catching up when starved)
            due = int((time.monotonic() - start) * 1000.0)
            while tick <= min(due, 3000):
                recorder.offer(make_rows(tick, 5))
                tick += 5
            time.sleep(0.005)
        recorder.stop()
    finally:
        recorder.close()
    with factory() as db:
        sizes = list(
            db.scalars(
                select(SampleChunk.n_samples)
                .where(SampleChunk.recording_id == rec_id)
                .order_by(SampleChunk.chunk_index)
            )
        )
    assert sum(sizes) == 3000
    assert max(sizes) <= 500, sizes
    whole = sum(n == 500 for n in sizes[:-1])
    assert whole >= len(sizes[:-1]) / 2, sizes  # a starved feed may flush a short one early
    engine.dispose()
