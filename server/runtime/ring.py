"""A fixed-size ring of the latest sample rows, indexed by a global sample count.

The server keeps the last `capacity` samples (60 s at the loop rate by default) so that a late
websocket client sees history, and so that each consumer can read "everything after index i"
without a per-consumer copy. Memory is fixed at start: capacity x columns x 8 bytes
(60 s x 1 kHz x 20 columns = 9.6 MB). Single-threaded use (the server's event loop).
"""

from __future__ import annotations

import numpy as np


class SampleRing:
    """Rows of float64; `total` counts every row ever appended (the global index)."""

    def __init__(self, capacity: int, ncols: int) -> None:
        if capacity < 1 or ncols < 1:
            raise ValueError("capacity and ncols must be positive")
        self.capacity = capacity
        self.ncols = ncols
        self._buf = np.full((capacity, ncols), np.nan)
        self.total = 0

    def append(self, rows: np.ndarray) -> None:
        n = rows.shape[0]
        if n == 0:
            return
        if n >= self.capacity:
            rows = rows[-self.capacity :]
            self.total += n - self.capacity
            n = self.capacity
        start = self.total % self.capacity
        first = min(n, self.capacity - start)
        self._buf[start : start + first] = rows[:first]
        if first < n:
            self._buf[: n - first] = rows[first:]
        self.total += n

    @property
    def oldest(self) -> int:
        """Global index of the oldest row still held."""
        return max(0, self.total - self.capacity)

    def since(self, index: int, stop: int | None = None) -> tuple[np.ndarray, int]:
        """Copy of rows [max(index, oldest), stop or total) and the index it starts at."""
        stop = self.total if stop is None else min(stop, self.total)
        begin = max(index, self.oldest)
        n = stop - begin
        if n <= 0:
            return np.empty((0, self.ncols)), stop
        start = begin % self.capacity
        if start + n <= self.capacity:
            return self._buf[start : start + n].copy(), begin
        first = self.capacity - start
        return np.concatenate((self._buf[start:], self._buf[: n - first])), begin
