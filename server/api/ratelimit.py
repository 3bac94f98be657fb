"""Token buckets per client and for everyone: how often a request may reach the control loop.

Used by the e-stop (server/api/control.py), which accepts anyone who can reach the station: a
bucket of `burst` requests refilled at `rate_hz` per client address, and one shared bucket for
all clients together (many addresses must not flood the loop either). `allow()` takes a token
from both or from neither. What a refused request gets is the caller's decision: a stop is never
refused (the route answers from the state in force instead of asking the loop again).

The table is bounded (`max_clients`, the least recently seen client forgotten first; a
forgotten client starts again with a full bucket). Time is a parameter (`now_s`, monotonic s).

May import: the standard library.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass


@dataclass(slots=True)
class _Bucket:
    tokens: float
    at_s: float


class RateLimiter:
    """`allow(client, now_s)`: True while the client's and the shared bucket both have a token."""

    def __init__(
        self,
        *,
        burst: float = 5.0,
        rate_hz: float = 1.0,
        total_burst: float = 20.0,
        total_rate_hz: float = 10.0,
        max_clients: int = 4096,
    ) -> None:
        if min(burst, rate_hz, total_burst, total_rate_hz) <= 0 or max_clients < 1:
            raise ValueError("bursts, rates and max_clients must be positive")
        self.burst = burst
        self.rate_hz = rate_hz
        self.total_burst = total_burst
        self.total_rate_hz = total_rate_hz
        self.max_clients = max_clients
        self._clients: OrderedDict[str, _Bucket] = OrderedDict()
        self._total: _Bucket | None = None
        #: requests refused per client since that client's last allowed one
        self.refused: dict[str, int] = {}

    @staticmethod
    def _refill(bucket: _Bucket, burst: float, rate_hz: float, now_s: float) -> None:
        bucket.tokens = min(burst, bucket.tokens + max(0.0, now_s - bucket.at_s) * rate_hz)
        bucket.at_s = now_s

    def allow(self, client: str, now_s: float) -> bool:
        mine = self._clients.pop(client, None) or _Bucket(self.burst, now_s)
        self._clients[client] = mine  # most recently seen last
        while len(self._clients) > self.max_clients:
            old, _ = self._clients.popitem(last=False)
            self.refused.pop(old, None)
        total = self._total or _Bucket(self.total_burst, now_s)
        self._total = total
        self._refill(mine, self.burst, self.rate_hz, now_s)
        self._refill(total, self.total_burst, self.total_rate_hz, now_s)
        if mine.tokens < 1.0 or total.tokens < 1.0:
            self.refused[client] = self.refused.get(client, 0) + 1
            return False
        mine.tokens -= 1.0
        total.tokens -= 1.0
        return True

    def take_refused(self, client: str) -> int:
        """How many of the client's requests were refused since it was last allowed (reset)."""
        return self.refused.pop(client, 0)
