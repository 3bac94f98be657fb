"""Clock offset and round-trip delay between two stations, from NTP's four timestamps.

One exchange (RFC 5905 section 8): A sends `ping` at its time t1; B receives it at t2 and sends
`pong` at t3 (both on B's clock); A receives the pong at t4. Then

    offset = ((t2 - t1) + (t3 - t4)) / 2      B's clock minus A's clock, s
    rtt    = (t4 - t1) - (t3 - t2)            round trip on the wire, s (B's hold time removed)

The offset is exact when the two directions take equally long; an asymmetry `a` (one way minus
the other) errs it by a / 2, and queueing only ever *adds* delay. So the exchanges with the
smallest RTT are the least disturbed ones: the estimate is the offset of the minimum-RTT exchange
in a sliding window (the "minimum filter" of NTP's clock filter, RFC 5905 section 10, and of
Paxson's "On calibrating measurements of packet transit times", SIGMETRICS 1998). The window is
bounded in time (`window_s`) so that a drifting clock (ppm, crystal) or a changed route is
followed within that time; its error bound is `rtt_min / 2` (the offset cannot be wrong by more
than half the round trip of the exchange it came from).

Pure: no clock of its own; the caller passes the four times.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Exchange:
    """One ping/pong: when it ended (t4, the local clock), its offset and its rtt, s."""

    t4_s: float
    offset_s: float
    rtt_s: float


class ClockEstimator:
    """Offset (peer minus local) and RTT from a window of exchanges, minimum-RTT filtered."""

    def __init__(self, window_s: float = 30.0, max_exchanges: int = 512) -> None:
        if not window_s > 0:
            raise ValueError(f"window_s must be positive, got {window_s!r}")
        self.window_s = window_s
        self._window: deque[Exchange] = deque(maxlen=max_exchanges)
        self.count = 0
        self.rejected = 0  # exchanges with a negative RTT (a clock stepped in between)

    def add(self, t1: float, t2: float, t3: float, t4: float) -> Exchange | None:
        """Record one exchange; None (rejected) when its times are inconsistent."""
        rtt = (t4 - t1) - (t3 - t2)
        if not (math.isfinite(rtt) and rtt >= 0.0 and t3 >= t2):
            self.rejected += 1
            return None
        ex = Exchange(t4, ((t2 - t1) + (t3 - t4)) / 2.0, rtt)
        self._window.append(ex)
        self.count += 1
        while self._window and self._window[0].t4_s < t4 - self.window_s:
            self._window.popleft()
        return ex

    @property
    def ready(self) -> bool:
        return bool(self._window)

    def best(self) -> Exchange | None:
        """The window's minimum-RTT exchange (its offset is the estimate), or None."""
        return min(self._window, key=lambda e: e.rtt_s) if self._window else None

    @property
    def offset_s(self) -> float:
        """Peer clock minus local clock, s (NaN before the first exchange)."""
        b = self.best()
        return b.offset_s if b is not None else math.nan

    @property
    def error_bound_s(self) -> float:
        """|offset error| cannot exceed this: half the best exchange's RTT, s."""
        b = self.best()
        return b.rtt_s / 2.0 if b is not None else math.nan

    @property
    def rtt_s(self) -> float:
        """The latest exchange's round trip, s (NaN before the first)."""
        return self._window[-1].rtt_s if self._window else math.nan

    def rtt_stats(self) -> dict[str, float]:
        """min / median / max RTT over the window, s."""
        if not self._window:
            return {"min": math.nan, "p50": math.nan, "max": math.nan}
        rtts = sorted(e.rtt_s for e in self._window)
        return {"min": rtts[0], "p50": rtts[len(rtts) // 2], "max": rtts[-1]}

    def to_local(self, peer_time_s: float) -> float:
        """A time on the peer's clock, on the local clock (NaN before the first exchange)."""
        return peer_time_s - self.offset_s
