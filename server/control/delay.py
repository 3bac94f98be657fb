"""A delayed link between the two halves of a coupling, for the offline simulator (and tests).

`LinkModel` says what the network does to each message, in each direction independently:
one-way delay `delay_s`, plus a uniform jitter in +-`jitter_s` (so messages can overtake each
other: reordering), lost with probability `loss`, sent every `period_s` (0: every tick). A
receiver keeps the newest message (by its `time_s`) of those that have arrived, so a late,
overtaken message is never used after a newer one. The clock is the simulator's (one time axis:
no offset to map).

`DelayedPair` is a whole bilateral controller (the ControlLoop's `Controller` protocol) made of a
`MasterCoupling` and a `SlaveCoupling` (remote.py) that see each other only through two
`DelayLine`s: tick k at t = k dt, each half sends its signals, then steps on the newest signals it
has received. With `LinkModel()` (no delay, no loss) it gives exactly the one-host commands.

Pure: the randomness is a seeded `random.Random`; no clock, no I/O.
"""

from __future__ import annotations

import heapq
import math
import random
from dataclasses import dataclass
from typing import Any

from drivers.base import ChannelReading, DriveCommand
from server.control.remote import MasterCoupling, RemoteSignals, SlaveCoupling, make_pair


@dataclass(frozen=True, slots=True)
class LinkModel:
    """delay_s, jitter_s (uniform +-), period_s in s; loss a probability 0..1 (< 1)."""

    delay_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    period_s: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("delay_s", "jitter_s", "period_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"link {name} must be a time >= 0 s, got {value!r}")
        if not (math.isfinite(self.loss) and 0 <= self.loss < 1):
            raise ValueError(f"link loss must be a probability in [0, 1), got {self.loss!r}")

    @classmethod
    def issue(cls, delay_s: float, seed: int = 0) -> LinkModel:
        """The issue's test link: `delay_s` one way, 10 % jitter, 1 % loss."""
        return cls(delay_s=delay_s, jitter_s=0.1 * delay_s, loss=0.01, seed=seed)


class DelayLine:
    """One direction of the link: `send(now_s, msg)`, `receive(now_s) -> newest arrived`."""

    def __init__(self, model: LinkModel, rng: random.Random) -> None:
        self.model = model
        self._rng = rng
        self._queue: list[tuple[float, int, RemoteSignals]] = []
        self._seq = 0
        self._next_send_s = -math.inf
        self._latest: RemoteSignals | None = None
        self.sent = 0
        self.lost = 0

    def send(self, now_s: float, msg: RemoteSignals) -> None:
        m = self.model
        if now_s + 1e-12 < self._next_send_s:
            return
        self._next_send_s = now_s + m.period_s
        self.sent += 1
        if m.loss and self._rng.random() < m.loss:
            self.lost += 1
            return
        jitter = m.jitter_s * (2.0 * self._rng.random() - 1.0) if m.jitter_s else 0.0
        arrival = now_s + max(0.0, m.delay_s + jitter)
        self._seq += 1
        heapq.heappush(self._queue, (arrival, self._seq, msg))

    def receive(self, now_s: float) -> RemoteSignals | None:
        q = self._queue
        while q and q[0][0] <= now_s + 1e-12:
            _, _, msg = heapq.heappop(q)
            if self._latest is None or msg.time_s >= self._latest.time_s:
                self._latest = msg
        return self._latest


class DelayedPair:
    """Master and slave halves over a simulated link: a one-host `Controller` for the loop."""

    def __init__(
        self,
        coupling: str,
        *,
        rate_hz: float,
        link: LinkModel | None = None,
        **half_kwargs: Any,
    ) -> None:
        self.name = coupling
        self.link = link or LinkModel()
        self.dt_s = 1.0 / float(rate_hz)
        self.master: MasterCoupling
        self.slave: SlaveCoupling
        self.master, self.slave = make_pair(coupling, rate_hz=rate_hz, **half_kwargs)
        rng = random.Random(self.link.seed)
        self.to_slave = DelayLine(self.link, random.Random(rng.random()))
        self.to_master = DelayLine(self.link, random.Random(rng.random()))
        self._k = 0

    @property
    def mode(self) -> str:
        return self.master.mode

    @property
    def gains(self) -> Any:
        return self.master.controller.gains

    @property
    def now_s(self) -> float:
        """The time of the next tick on the pair's own axis (k dt), s."""
        return self._k * self.dt_s

    def update(
        self, master: ChannelReading, slave: ChannelReading
    ) -> tuple[DriveCommand, DriveCommand]:
        now = self._k * self.dt_s
        self._k += 1
        self.to_slave.send(now, self.master.signals(master, now))
        self.to_master.send(now, self.slave.signals(slave, now))
        cmd_m = self.master.step(master, self.to_master.receive(now), now)
        cmd_s = self.slave.step(slave, self.to_slave.receive(now), now)
        return cmd_m, cmd_s

    def reset(self) -> None:
        self.master.reset()
        self.slave.reset()

    def set_gains(self, gains: Any = None, **loops: Any) -> None:
        self.master.set_gains(gains, **loops)
        self.slave.set_gains(gains, **loops)

    def set_neutral(self, temp_c: float) -> None:
        self.master.set_neutral(temp_c)
        self.slave.set_neutral(temp_c)
