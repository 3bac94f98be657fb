"""Where a station's silences come from: gaps in what it received, sent, and its own wake-ups.

A station trips when its loop has had no signal from the peer for the watchdog time. On a busy
host that can be the link (the peer or the network silent) or this host (the server process
not scheduled: signals wait in its socket while the loop goes stale). Three logs tell them
apart, each keeping its largest gap and the recent ones above `threshold_s`:

- `sig_in`: between consecutive `sig` arrivals (what the loop was fed);
- `sig_out`: between consecutive `sig` sends (what the peer was fed; on the peer's clock this is
  the other side of its `sig_in`);
- `loop_lag`: how late the event loop woke from a short sleep (the watchdog's), i.e. how long
  this server process was not running its tasks at all.

A `sig_in` gap with a `loop_lag` as long is this host's; with no lag here and a `sig_out` gap as
long on the peer, the peer's; with neither, the network between (here: the relay process).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any


class GapLog:
    """Gaps between events on one clock, s: the largest, and the recent ones over a threshold."""

    def __init__(self, threshold_s: float, keep: int = 32) -> None:
        self.threshold_s = float(threshold_s)
        self.last_s = math.nan
        self.max_s = 0.0
        self.count = 0  # gaps over the threshold
        self.recent: deque[tuple[float, float]] = deque(maxlen=keep)  # (end, length), s

    def mark(self, t_s: float) -> None:
        """An event at `t_s`: the gap since the previous one is logged."""
        if math.isfinite(self.last_s):
            self.add(t_s, t_s - self.last_s)
        self.last_s = t_s

    def add(self, end_s: float, gap_s: float) -> None:
        """A gap of `gap_s` ending at `end_s` (for lags measured directly)."""
        self.max_s = max(self.max_s, gap_s)
        if gap_s > self.threshold_s:
            self.count += 1
            self.recent.append((end_s, gap_s))

    def as_dict(self) -> dict[str, Any]:
        return {
            "max_s": self.max_s,
            "over_threshold": self.count,
            "threshold_s": self.threshold_s,
            "recent": [[round(e, 4), round(g, 4)] for e, g in self.recent],
        }
