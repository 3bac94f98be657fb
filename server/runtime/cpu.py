"""The control process's CPU share, over a sliding window from the loop's start (health's
`loop.cpu_percent`).

Not `process_time() / uptime`: the process's CPU clock starts at exec, so the interpreter's
start, the imports and the boards' set-up (about a second of CPU before the first tick) were
divided by the loop's uptime and health read ~290 % just after start-up (issue 14 item 16).
Here the reference is taken when the loop starts, and the share is the CPU seconds over the
wall seconds of the last `window_s` (at least the time since the loop started), so a busy
minute long ago does not linger either. Percent of one core; both clocks are parameters.

May import: the standard library.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable


class CpuWindow:
    """CPU percent of one core over the last `window_s` seconds, measured from `start()`."""

    def __init__(
        self,
        window_s: float = 5.0,
        *,
        wall: Callable[[], float] = time.monotonic,
        cpu: Callable[[], float] = time.process_time,
    ) -> None:
        if window_s <= 0:
            raise ValueError(f"window_s must be positive, got {window_s}")
        self.window_s = window_s
        self._wall = wall
        self._cpu = cpu
        self._marks: deque[tuple[float, float]] = deque()

    def start(self) -> None:
        """The loop starts now: CPU spent before this is not the loop's."""
        self._marks.clear()
        self._marks.append((self._wall(), self._cpu()))

    def percent(self) -> float:
        """The share since the oldest mark inside the window (0.0 before any time has passed)."""
        now_wall, now_cpu = self._wall(), self._cpu()
        if not self._marks:
            self._marks.append((now_wall, now_cpu))
            return 0.0
        # keep one mark at or before the window's start, so the window is always full
        while len(self._marks) > 1 and self._marks[1][0] <= now_wall - self.window_s:
            self._marks.popleft()
        then_wall, then_cpu = self._marks[0]
        self._marks.append((now_wall, now_cpu))
        elapsed = now_wall - then_wall
        return 100.0 * (now_cpu - then_cpu) / elapsed if elapsed > 0 else 0.0
