"""What the receiving end of a link counts: loss, duplicates, reordering, delay and jitter.

Sequence numbers (one counter per sender, +1 per message): a number above the highest seen by
more than one is a gap (the messages between count as lost until they arrive late, when they are
reordered instead); one at or below the highest is reordered (or a duplicate, if seen before —
the recent ones are remembered). Loss = (expected - received) / expected, RFC 3550 A.3's
definition (late arrivals are not lost).

Delay and jitter are measured on the `sig` messages: one-way delay = arrival (local clock) minus
the sample's send time mapped onto the local clock with the clock offset; jitter is RFC 3550's
interarrival jitter (section 6.4.1, the smoothed |D(i-1, i)|, gain 1/16), which needs no offset
at all (a constant offset cancels in D).
"""

from __future__ import annotations

import math
from collections import deque


class LinkQuality:
    """Counters of one direction of a link (what this end receives)."""

    def __init__(self, remember: int = 1024) -> None:
        self.received = 0
        self.duplicates = 0
        self.reordered = 0
        self.highest = -1
        self.first = -1
        self._recent: deque[int] = deque(maxlen=remember)
        self._recent_set: set[int] = set()
        self.jitter_s = 0.0
        self._last_transit: float | None = None
        self.delay_s = math.nan  # the latest one-way delay, s
        self._delays: deque[float] = deque(maxlen=400)  # ~2 s of sig messages

    def seen(self, seq: int) -> bool:
        """Count message `seq`; True if it is the newest so far (False: late or duplicate)."""
        if seq in self._recent_set:
            self.duplicates += 1
            return False
        if len(self._recent) == self._recent.maxlen:
            self._recent_set.discard(self._recent[0])
        self._recent.append(seq)
        self._recent_set.add(seq)
        self.received += 1
        if self.first < 0:
            self.first = seq
        if seq > self.highest:
            self.highest = seq
            return True
        self.reordered += 1
        return False

    @property
    def expected(self) -> int:
        return 0 if self.first < 0 else self.highest - self.first + 1

    @property
    def lost(self) -> int:
        return max(0, self.expected - self.received)

    @property
    def loss_fraction(self) -> float:
        return self.lost / self.expected if self.expected else 0.0

    def transit(self, arrival_s: float, sent_s: float, offset_s: float) -> None:
        """One `sig`: arrival on the local clock, send time on the peer's; offset peer - local."""
        transit = arrival_s - sent_s  # includes the (constant) offset: cancels in the jitter
        if self._last_transit is not None:
            d = abs(transit - self._last_transit)
            self.jitter_s += (d - self.jitter_s) / 16.0
        self._last_transit = transit
        if math.isfinite(offset_s):
            self.delay_s = arrival_s - (sent_s - offset_s)
            self._delays.append(self.delay_s)

    def delay_stats(self) -> dict[str, float]:
        """One-way delay p50 / p99 / max over the last ~2 s of signals, s."""
        if not self._delays:
            return {"p50": math.nan, "p99": math.nan, "max": math.nan}
        d = sorted(self._delays)
        return {"p50": d[len(d) // 2], "p99": d[min(len(d) - 1, int(0.99 * len(d)))], "max": d[-1]}

    def as_dict(self) -> dict[str, float | int]:
        return {
            "received": self.received,
            "lost": self.lost,
            "loss_fraction": self.loss_fraction,
            "duplicates": self.duplicates,
            "reordered": self.reordered,
            "jitter_s": self.jitter_s,
            "delay_s": self.delay_s,
        }
