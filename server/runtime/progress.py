"""Is the control loop making progress? Judged from its own tick numbers against wall time.

A control process that is alive but does not tick (a machine so loaded that the process gets no
CPU for a minute, a debugger, SIGSTOP) looks "running" from the server: its socket is open and
nothing fails until a command times out. `LoopProgress` is fed the loop's own tick index with
every sample batch (every `publish_period_s`, 5 ms by default) and its deadline counters with
every stats message (every 250 ms), each stamped with the server's monotonic clock when it
arrived, and says:

- `stalled`: no tick has arrived for more than `stall_s` (default 2 s: 2,000 periods at 1 kHz,
  200 at 100 Hz; a loaded 2-core host can starve a SCHED_OTHER process for some hundreds of ms,
  which must not pause an experiment, while the minute-long stalls of issue 14 item 3 must);
- `late`: ticks arrive, but no tick for more than `late_s` (0.5 s), or over the last `window_s`
  (5 s) more than `max_missed_fraction` (1 %) of the deadlines were missed, or the measured tick
  rate is below `min_rate_fraction` (90 %) of the nominal rate;
- `starting`: nothing has arrived yet; `ok` otherwise.

The figures (`since_tick_s`, `tick_rate_hz`, `missed_fraction`) go into `/api/health` as
`loop.progress`; the session runner pauses a running session while the loop is `stalled`
(server.experiments.runner). Pure: the caller passes the time; no I/O.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

STALL_S = 2.0
LATE_S = 0.5
WINDOW_S = 5.0
MAX_MISSED_FRACTION = 0.01
MIN_RATE_FRACTION = 0.9


class LoopProgress:
    def __init__(
        self,
        rate_hz: float,
        *,
        stall_s: float = STALL_S,
        late_s: float = LATE_S,
        window_s: float = WINDOW_S,
        max_missed_fraction: float = MAX_MISSED_FRACTION,
        min_rate_fraction: float = MIN_RATE_FRACTION,
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a positive number of hertz, got {rate_hz!r}")
        self.rate_hz = float(rate_hz)
        self.stall_s = stall_s
        self.late_s = late_s
        self.window_s = window_s
        self.max_missed_fraction = max_missed_fraction
        self.min_rate_fraction = min_rate_fraction
        self.ticks = -1
        self.tick_at_s: float | None = None  # server time at which `ticks` last grew
        self.stalls = 0  # stalls seen (a stall ends when ticks grow again)
        self._stalled = False
        self._stats: deque[tuple[float, int, int]] = deque()  # (time_s, ticks, missed)

    def observe_tick(self, now_s: float, tick: int) -> None:
        """The loop's tick index in a sample batch that arrived at `now_s` (server clock, s)."""
        if tick > self.ticks:
            self.ticks = tick
            self.tick_at_s = now_s
            self._stalled = False

    def observe_stats(self, now_s: float, ticks: int, missed_deadlines: int) -> None:
        """The loop's counters in a stats message that arrived at `now_s`."""
        self.observe_tick(now_s, ticks)
        window = self._stats
        window.append((now_s, int(ticks), int(missed_deadlines)))
        while len(window) > 2 and window[1][0] <= now_s - self.window_s:
            window.popleft()

    def assess(self, now_s: float) -> dict[str, Any]:
        """`{state, since_tick_s, tick_rate_hz, missed_fraction, stalls, reasons}`; rates over
        the last `window_s` (None until two stats messages have arrived)."""
        reasons: list[str] = []
        if self.tick_at_s is None:
            return {
                "state": "starting",
                "since_tick_s": None,
                "tick_rate_hz": None,
                "missed_fraction": None,
                "stalls": self.stalls,
                "reasons": ["no tick from the loop yet"],
            }
        since = max(0.0, now_s - self.tick_at_s)
        rate_hz: float | None = None
        missed_fraction: float | None = None
        window = self._stats
        if len(window) >= 2:
            (t0, k0, m0), (t1, k1, m1) = window[0], window[-1]
            if t1 > t0:
                rate_hz = (k1 - k0) / (t1 - t0)
                deadlines = (k1 - k0) + (m1 - m0)
                missed_fraction = (m1 - m0) / deadlines if deadlines > 0 else None
        if since > self.stall_s:
            if not self._stalled:
                self._stalled = True
                self.stalls += 1
            state = "stalled"
            reasons.append(f"the loop has not ticked for {since:.1f} s")
        else:
            state = "ok"
            if since > self.late_s:
                reasons.append(f"no tick for {since:.1f} s")
            if missed_fraction is not None and missed_fraction > self.max_missed_fraction:
                reasons.append(f"{100 * missed_fraction:.1f} % of deadlines missed")
            if rate_hz is not None and rate_hz < self.min_rate_fraction * self.rate_hz:
                reasons.append(f"ticking at {rate_hz:.0f} Hz of {self.rate_hz:.0f} Hz")
            if reasons:
                state = "late"
        return {
            "state": state,
            "since_tick_s": since,
            "tick_rate_hz": rate_hz,
            "missed_fraction": missed_fraction,
            "stalls": self.stalls,
            "reasons": reasons,
        }
