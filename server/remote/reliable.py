"""Commands across the link, delivered reliably and in order; telemetry stays best-effort.

The link's signals (`sig`, `est`, `ping`/`pong`, `status`) may be lost: a newer one replaces
each within milliseconds, and the receiver holds the last. A *command* (`estop`, `reset`,
`control`, `touch`, `release`, `prepare`) happens once: a lost `release` would leave the robot
finger on the object, a lost `control` the two halves on different couplings. So every command
carries a command id `cid` (1, 2, 3, ... per sender and session), the receiver answers with a
cumulative `ack` (the highest cid it has accepted in order), and the sender sends every command
not yet acknowledged again after `rto_s` (retransmission with a cumulative acknowledgement, as
TCP's: RFC 9293 section 3.8, with a fixed floor instead of its RTO estimator, RFC 6298, since
commands are rare and a duplicate costs one small message).

The receiver applies each cid once and in cid order (a command that arrives before one it
follows, reordered or after a loss, is held until the gap is filled), so a retransmitted
`touch` can never land after the `release` that followed it. One exception: an `estop` is
applied the moment it arrives, whatever came before it (stopping is never wrong), and again in
its place in the order if anything before it was still missing (a `reset` sent before it and
delivered after it must not undo it).

A new session starts both counters from zero: a command of a lost session is not carried over
(the stations latch their e-stop on a loss; the experimenter's reset after reconnection is a
new command).

Pure (no I/O): `station.py` sends what `CommandSender` gives it and applies what
`CommandReceiver` releases.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

#: The link's message types that are commands (sent with a `cid`, acknowledged, retried).
COMMAND_TYPES = frozenset({"estop", "reset", "control", "touch", "release", "prepare"})
#: Retransmission timeout: this many round trips, plus a margin for the peer's event loop, s.
RTO_RTTS = 1.5
RTO_MARGIN_S = 0.05
RTO_MIN_S = 0.1
RTO_MAX_S = 2.0
#: Before the first clock exchange (no RTT yet), s.
RTO_UNKNOWN_S = 0.25
#: The most commands held back (out of order) or awaiting their ack: a peer that never
#: acknowledges cannot grow a station's memory without bound.
MAX_PENDING = 256


def rto_s(rtt_s: float) -> float:
    """The retransmission timeout for a round trip of `rtt_s` (NaN: not measured yet), s."""
    if not (math.isfinite(rtt_s) and rtt_s >= 0.0):
        return RTO_UNKNOWN_S
    return min(RTO_MAX_S, max(RTO_MIN_S, RTO_RTTS * rtt_s + RTO_MARGIN_S))


@dataclass
class _Pending:
    cid: int
    kind: str
    fields: dict[str, Any]
    sent_s: float
    sends: int = 1


@dataclass
class CommandSender:
    """One session's outgoing commands: numbers them, remembers them until acknowledged."""

    _next: int = 1
    _pending: dict[int, _Pending] = field(default_factory=dict)
    sent: int = 0  # commands (first sends)
    retransmitted: int = 0  # sends again after rto_s without an ack
    acked: int = 0  # the peer's cumulative ack
    overflow: int = 0  # commands given up because MAX_PENDING were unacknowledged

    def new(self, kind: str, fields: dict[str, Any], now_s: float) -> dict[str, Any]:
        """A new command: its fields with its `cid`, to send now."""
        if kind not in COMMAND_TYPES:
            raise ValueError(f"{kind!r} is not a command")
        cid = self._next
        self._next += 1
        if len(self._pending) >= MAX_PENDING:
            self._pending.pop(next(iter(self._pending)))
            self.overflow += 1
        self._pending[cid] = _Pending(cid, kind, dict(fields), now_s)
        self.sent += 1
        return {**fields, "cid": cid}

    def ack(self, cid: int) -> None:
        """The peer has every command up to `cid` (cumulative): forget them."""
        if cid <= self.acked:
            return
        self.acked = cid
        for k in [k for k in self._pending if k <= cid]:
            del self._pending[k]

    def due(self, now_s: float, rto: float) -> Iterator[tuple[str, dict[str, Any]]]:
        """The commands to send again now (no ack within `rto`), oldest first, as (kind,
        fields with cid); each is marked sent at `now_s`."""
        for p in list(self._pending.values()):
            if now_s - p.sent_s >= rto:
                p.sent_s = now_s
                p.sends += 1
                self.retransmitted += 1
                yield p.kind, {**p.fields, "cid": p.cid}

    @property
    def pending(self) -> int:
        return len(self._pending)

    def as_dict(self) -> dict[str, int]:
        return {
            "sent": self.sent,
            "retransmitted": self.retransmitted,
            "pending": self.pending,
            "acked": self.acked,
            "overflow": self.overflow,
        }


@dataclass
class CommandReceiver:
    """One session's incoming commands: each once, in cid order."""

    delivered: int = 0  # the highest cid released in order (the cumulative ack)
    _held: dict[int, dict[str, Any]] = field(default_factory=dict)
    duplicates: int = 0  # a cid already accepted (a retransmission whose ack was lost or late)
    held_total: int = 0  # commands that arrived ahead of a gap
    refused: int = 0  # no usable cid, or too far ahead (MAX_PENDING)

    def accept(self, msg: dict[str, Any]) -> tuple[list[dict[str, Any]], bool]:
        """A received command -> (the commands to apply now, in order; whether this one is an
        e-stop to apply at once, ahead of the gap before it)."""
        cid = msg.get("cid")
        if not isinstance(cid, int) or isinstance(cid, bool) or cid < 1:
            self.refused += 1
            return [], False
        if cid <= self.delivered or cid in self._held:
            self.duplicates += 1
            return [], False
        if cid > self.delivered + MAX_PENDING:
            self.refused += 1
            return [], False
        if cid != self.delivered + 1:
            self._held[cid] = msg
            self.held_total += 1
            return [], msg.get("type") == "estop"
        out = [msg]
        self.delivered = cid
        while self.delivered + 1 in self._held:
            self.delivered += 1
            out.append(self._held.pop(self.delivered))
        return out, False

    @property
    def held(self) -> int:
        return len(self._held)

    def as_dict(self) -> dict[str, int]:
        return {
            "delivered": self.delivered,
            "held": self.held,
            "held_total": self.held_total,
            "duplicates": self.duplicates,
            "refused": self.refused,
        }
