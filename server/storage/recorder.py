"""The recorder: every sample of an active recording into `sample_chunks`, in one writer thread.

The loop must never wait for the disk. Sample batches arrive on the server's event loop
(`offer`, called by the runtime for every batch); `offer` only appends them to a bounded deque
and returns (no lock, no thread wake-up: the writer polls every 50 ms). A single writer
thread — the one writer SQLite wants (REFERENCES.md section 6, Qcodes#1194) — turns them into
chunks of `chunk_samples` consecutive samples, stored as one float64 little-endian,
column-major blob per chunk (docs/interfaces.md), several chunks per short transaction when it
has a backlog. When the queue is full the batch is dropped and
counted (`dropped_samples`), never waited for.

Chunk size: a chunk holds `flush_after_s` (0.5 s) of samples, `rate_hz * flush_after_s`: 500 at
1 kHz, 50 at 100 Hz, 1,000 at 2 kHz (the last chunk of a recording holds the remainder). The
flush bounds what a kill -9 can lose to about `flush_after_s + poll_s` (< 1 s: the test is in
tests/reliability/test_crash.py); a chunk larger than one flush's worth would never fill before
the flush cuts it (issue 14 item 9: they were documented as 1,000 and held ~500 at 1 kHz).

Blobs rather than rows: REFERENCES.md section 7 measured ~3 million samples/s as 1,000-sample
float64 blobs against ~300k rows/s for `executemany` of rows; the capacity bench
(bench/recorder.py) measures this writer with the chunks it writes at 1 kHz (500 samples).

Recordings: `start(session_id=?, trial_id=?)` creates a `recordings` row (state `recording`)
and returns its id; `stop()` flushes, sets `complete`, `ended_at` and `n_samples`; `close()` at
shutdown ends an active recording as `interrupted` (its samples are kept). Both go through the
writer thread, so a recording's rows are written in order by one connection.

A failed write (disk full, read-only database) keeps the samples (up to 10 min) for the next
attempt, counts the error and calls `on_error(message)` from the writer thread, at most once
per `error_report_s` while the writes keep failing: the server puts the drive in the safe state
(server.app), since a recording that cannot be stored is a trial that cannot be analysed.

May import: sqlalchemy, numpy, server.storage.models.
"""

from __future__ import annotations

import asyncio
import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import Engine, insert, update

from server.storage.errors import StorageError
from server.storage.models import Recording, RecordingState, SampleChunk, utcnow

log = logging.getLogger("teletherm.recorder")


class RecorderError(StorageError):
    """A recording could not be started or stopped."""


@dataclass(slots=True)
class _Active:
    recording_id: int
    chunk_index: int = 0
    n_samples: int = 0
    started_s: float = 0.0


class Recorder:
    """Batched, non-blocking writer of sample chunks for one recording at a time."""

    def __init__(
        self,
        engine: Engine,
        columns: tuple[str, ...],
        rate_hz: float,
        *,
        chunk_samples: int | None = None,
        max_queue_batches: int = 4000,
        flush_after_s: float = 0.5,
        poll_s: float = 0.05,
        on_error: Callable[[str], None] | None = None,
        error_report_s: float = 2.0,
    ) -> None:
        self.engine = engine
        self.on_error = on_error
        self.error_report_s = error_report_s
        self._reported_s: float | None = None  # last on_error call while writes keep failing
        self.columns = tuple(columns)
        self.rate_hz = float(rate_hz)
        if chunk_samples is None:  # one flush's worth (module docstring: "Chunk size")
            chunk_samples = max(1, round(self.rate_hz * flush_after_s))
        self.chunk_samples = int(chunk_samples)
        self.flush_after_s = flush_after_s
        self.poll_s = poll_s
        self._t_col = self.columns.index("t_s")
        self.max_queue_batches = int(max_queue_batches)
        self._rows: deque[np.ndarray] = deque()  # sample batches, appended by offer()
        self._queue: queue.Queue[tuple[str, Any]] = queue.Queue()  # control messages
        self._active: _Active | None = None
        self._active_id: int | None = None  # read by offer() on the event loop thread
        self._pending: list[np.ndarray] = []
        self._pending_n = 0
        self._last_write = time.monotonic()
        self.dropped_samples = 0
        self.written_samples = 0
        self.written_chunks = 0
        self.errors = 0
        self.last_error = ""
        self._thread = threading.Thread(target=self._run, name="teletherm-recorder", daemon=True)
        self._thread.start()

    # -- called on the event loop (never block) --------------------------------------------------
    def offer(self, rows: np.ndarray) -> None:
        """Queue a batch of sample rows for the active recording; drop (counted) when full."""
        if self._active_id is None:
            return
        if len(self._rows) >= self.max_queue_batches:
            self.dropped_samples += rows.shape[0]
            return
        self._rows.append(rows)  # deque.append is atomic: no lock, no wake-up of the writer

    @property
    def recording_id(self) -> int | None:
        return self._active_id

    def status(self) -> dict[str, Any]:
        return {
            "active": self._active_id is not None,
            "recording_id": self._active_id,
            "written_samples": self.written_samples,
            "written_chunks": self.written_chunks,
            "dropped_samples": self.dropped_samples,
            "queued_batches": len(self._rows),
            "errors": self.errors,
            "last_error": self.last_error,
        }

    # -- control (through the writer thread) -----------------------------------------------------
    def _call(self, op: str, **args: Any) -> Future[Any]:
        fut: Future[Any] = Future()
        self._queue.put((op, (args, fut)))  # control messages wait for room: they are rare
        return fut

    def start(
        self, *, session_id: int | None = None, trial_id: int | None = None, timeout_s: float = 10
    ) -> int:
        """Begin a recording (ends the previous one as complete); returns its id."""
        return int(self._call("start", session_id=session_id, trial_id=trial_id).result(timeout_s))

    def stop(self, timeout_s: float = 10.0) -> dict[str, Any] | None:
        """End the active recording as complete; its summary, or None if none was active."""
        self._active_id = None
        result: dict[str, Any] | None = self._call("stop", state=RecordingState.COMPLETE).result(
            timeout_s
        )
        return result

    async def astart(self, *, session_id: int | None = None, trial_id: int | None = None) -> int:
        fut = self._call("start", session_id=session_id, trial_id=trial_id)
        return int(await asyncio.wrap_future(fut))

    async def astop(self) -> dict[str, Any] | None:
        self._active_id = None
        result: dict[str, Any] | None = await asyncio.wrap_future(
            self._call("stop", state=RecordingState.COMPLETE)
        )
        return result

    def close(self, timeout_s: float = 10.0) -> None:
        """Flush; an active recording ends as interrupted; stop the thread."""
        if not self._thread.is_alive():
            return
        self._active_id = None
        try:
            self._call("stop", state=RecordingState.INTERRUPTED).result(timeout_s)
        finally:
            self._queue.put(("quit", None))
            self._thread.join(timeout_s)

    # -- the writer thread -----------------------------------------------------------------------
    def _run(self) -> None:
        """Every `poll_s`, or at once for a control message: take the queued batches, write
        whole chunks; a partial chunk waits at most `flush_after_s`."""
        while True:
            try:
                op, payload = self._queue.get(timeout=self.poll_s)
            except queue.Empty:
                op, payload = "", None
            self._drain()
            if self._pending_n >= self.chunk_samples:
                self._write(final=False)
            elif self._pending_n and time.monotonic() - self._last_write >= self.flush_after_s:
                self._write(final=True)
            if not op:
                continue
            if op == "quit":
                return
            args, fut = payload
            try:
                fut.set_result(getattr(self, f"_op_{op}")(**args))
            except Exception as exc:
                self.errors += 1
                self.last_error = f"{type(exc).__name__}: {exc}"
                log.exception("recorder %s failed", op)
                fut.set_exception(RecorderError(self.last_error))

    def _drain(self) -> None:
        rows = self._rows
        while rows:
            batch = rows.popleft()
            if self._active is not None:
                self._pending.append(batch)
                self._pending_n += batch.shape[0]

    def _op_start(self, session_id: int | None, trial_id: int | None) -> int:
        if self._active is not None:
            self._op_stop(RecordingState.COMPLETE)
        with self.engine.begin() as conn:
            result = conn.execute(
                insert(Recording).values(
                    session_id=session_id,
                    trial_id=trial_id,
                    state=RecordingState.RECORDING.value,
                    rate_hz=self.rate_hz,
                    started_at=utcnow(),
                    n_samples=0,
                )
            )
            pk = result.inserted_primary_key
            assert pk is not None
            rec_id = int(pk[0])
        self._active = _Active(rec_id, started_s=time.monotonic())
        self._active_id = rec_id
        return rec_id

    def _op_stop(self, state: RecordingState) -> dict[str, Any] | None:
        active = self._active
        if active is None:
            return None
        # offer() stopped queueing when stop was asked (the caller cleared _active_id): every
        # batch offered before is in the deque, drained just before this message was handled.
        self._drain()
        self._active_id = None
        self._write(final=True, state=state)
        self._active = None
        return {
            "recording_id": active.recording_id,
            "n_samples": active.n_samples,
            "chunks": active.chunk_index,
            "state": state.value,
        }

    def _write(self, *, final: bool, state: RecordingState | None = None) -> None:
        """Write whole chunks (and, when `final`, the remainder) in one transaction."""
        active = self._active
        self._last_write = time.monotonic()
        if active is None:
            self._pending.clear()
            self._pending_n = 0
            return
        rows = np.concatenate(self._pending) if self._pending else np.empty((0, len(self.columns)))
        n_whole = (rows.shape[0] // self.chunk_samples) * self.chunk_samples
        cut = rows.shape[0] if final else n_whole
        to_write, rest = rows[:cut], rows[cut:]
        chunks: list[dict[str, Any]] = []
        names = ",".join(self.columns)
        for start in range(0, to_write.shape[0], self.chunk_samples):
            part = to_write[start : start + self.chunk_samples]
            chunks.append(
                {
                    "recording_id": active.recording_id,
                    "chunk_index": active.chunk_index + len(chunks),
                    "t_start_s": float(part[0, self._t_col]),
                    "t_end_s": float(part[-1, self._t_col]),
                    "n_samples": int(part.shape[0]),
                    "columns": names,
                    "data": np.ascontiguousarray(part.T, dtype="<f8").tobytes(),
                }
            )
        n_new = int(to_write.shape[0])
        try:
            with self.engine.begin() as conn:
                if chunks:
                    conn.execute(insert(SampleChunk), chunks)
                values: dict[str, Any] = {"n_samples": active.n_samples + n_new}
                if state is not None:
                    values.update(state=state.value, ended_at=utcnow())
                if chunks or state is not None:
                    conn.execute(
                        update(Recording)
                        .where(Recording.id == active.recording_id)
                        .values(**values)
                    )
        except Exception as exc:  # keep the samples for the next attempt; count the failure
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            log.error("recorder write failed: %s", self.last_error)
            orig = getattr(exc, "orig", None) or exc  # the driver's own words, without the SQL
            self._report(f"{type(orig).__name__}: {orig}")
            if rows.shape[0] > 600 * self.rate_hz:  # bound memory: keep at most 10 min
                self.dropped_samples += rows.shape[0] - int(600 * self.rate_hz)
                rows = rows[-int(600 * self.rate_hz) :]
            self._pending = [rows]
            self._pending_n = rows.shape[0]
            return
        self._reported_s = None
        active.chunk_index += len(chunks)
        active.n_samples += n_new
        self.written_samples += n_new
        self.written_chunks += len(chunks)
        self._pending = [rest] if rest.shape[0] else []
        self._pending_n = int(rest.shape[0])

    def _report(self, message: str) -> None:
        """Tell `on_error` (never raises: the writer thread must go on)."""
        now = time.monotonic()
        if self.on_error is None or (
            self._reported_s is not None and now - self._reported_s < self.error_report_s
        ):
            return
        self._reported_s = now
        try:
            self.on_error(message)
        except Exception:
            log.exception("recorder on_error failed")
