"""The loop's tick trace in a shared-memory file: written by the control process, read by the
server without asking the loop for anything (a trace sent over the socket would be encoded in
the loop's own ticks: ~50 ms of orjson for 60 s of rows).

Layout: float64 little-endian; `HEADER` floats, then `capacity` rows of
`server.control.ticktrace.COLUMNS`. Header: [rows written so far, columns, capacity, rate_hz,
late_us, version]. The writer stores a row, then the count; a reader copies the rows and
re-reads the count: rows overwritten meanwhile (written - capacity, the oldest) are dropped, and
the row being written (index `written`) is never read. The file is in /dev/shm (tmpfs: memory,
no disk I/O) when there is one; the server names it in the spec, the loop creates and
pre-faults it (every page written before the first tick), the server maps it once the loop
has said hello and removes its name at once (the mappings stay: nothing is left behind by a
process that dies).

May import: the standard library, numpy, server.control.
"""

from __future__ import annotations

import contextlib
import itertools
import mmap
import os
import tempfile
from pathlib import Path

import numpy as np

from server.control import ticktrace as tt

HEADER = 8
VERSION = 1.0
H_WRITTEN, H_NCOLS, H_CAPACITY, H_RATE, H_LATE, H_VERSION = range(6)
_ids = itertools.count(1)


def new_path() -> str:
    """A fresh file name for one loop's trace (tmpfs when the machine has one)."""
    base = "/dev/shm" if os.access("/dev/shm", os.W_OK) else tempfile.gettempdir()
    return str(Path(base) / f"teletherm-trace-{os.getpid()}-{next(_ids)}.f64")


class TraceFile:
    """A mapping of a trace file: `header` and `ring` are numpy views of it."""

    def __init__(self, mm: mmap.mmap, writable: bool) -> None:
        self._mm = mm
        data = np.frombuffer(mm, dtype="<f8")
        if not writable:
            data = data.view()
            data.flags.writeable = False
        self.header = data[:HEADER]
        ncols = int(self.header[H_NCOLS])
        capacity = int(self.header[H_CAPACITY])
        if ncols != tt.NCOLS or data.size < HEADER + capacity * ncols:
            raise ValueError(f"not a trace file of this version ({ncols} columns)")
        self.ring = data[HEADER : HEADER + capacity * ncols].reshape(capacity, ncols)
        self.rate_hz = float(self.header[H_RATE])
        self.late_us = float(self.header[H_LATE])

    @classmethod
    def create(cls, path: str, capacity: int, rate_hz: float, late_us: float) -> TraceFile:
        """Create (or replace) the file, every page written: no page fault in the loop."""
        size = 8 * (HEADER + capacity * tt.NCOLS)
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.ftruncate(fd, size)
            mm = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        data = np.frombuffer(mm, dtype="<f8")
        data[:] = np.nan  # pre-fault every page
        data[:HEADER] = 0.0
        data[H_NCOLS], data[H_CAPACITY], data[H_RATE] = tt.NCOLS, capacity, rate_hz
        data[H_LATE], data[H_VERSION] = late_us, VERSION
        return cls(mm, writable=True)

    @classmethod
    def open(cls, path: str) -> TraceFile:
        with open(path, "rb") as f:
            mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        return cls(mm, writable=False)

    def rows(self, last: int | None = None) -> np.ndarray:
        """The finished rows (the `last` of them), oldest first (a consistent copy)."""
        before = int(self.header[H_WRITTEN])
        rows = tt.ordered_rows(self.ring, before, last)
        after = int(self.header[H_WRITTEN])
        # the writer may meanwhile have reused the oldest slots: drop the rows it reached
        reused = after + 1 - (before - rows.shape[0]) - self.ring.shape[0]
        return rows[max(0, reused) :]


def remove(path: str | None) -> None:
    if path:
        with contextlib.suppress(OSError):
            os.unlink(path)
