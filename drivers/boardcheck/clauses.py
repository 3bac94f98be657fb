"""The numbered clauses of docs/protocol.md that `board-check` verifies, and its verdicts.

Each clause id is the number printed in bold in docs/protocol.md; `Verdict.status` is
"pass", "fail" or "skip" (could not be checked on this board, with the reason: e.g. a
board that was already streaming cannot show its power-up silence). The check passes only
when no clause failed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

CLAUSES: dict[str, str] = {
    "2.1": "COBS framing, 0x00 delimiter",
    "2.2": "sequence numbers: +1 per frame, one counter for every type",
    "2.3": "CRC-32/ISO-HDLC on every frame",
    "2.4": "bad chunks dropped, never acted upon (CRC, COBS, short, type, length, value)",
    "2.5": "idle fill ignored; overlong chunks discarded; resync at the next delimiter",
    "2.6": "a leading 0x00 flushes a partial frame",
    "3.1": "Telemetry lists every declared channel, in order",
    "3.2": "setpoints clipped to the declared limits",
    "3.3": "fault bits: reserved bits 0, LINK never set, DRIVE_DISABLED while off",
    "3.4": "two boards: distinct board ids, each side at most once",
    "4.1": "Hello answered with Identity (also while streaming); streaming starts",
    "4.2": "Command: wrong channel count Nacked and not applied; non-finite dropped",
    "4.3": "Heartbeat answered at once with the token; it does not feed the watchdog",
    "4.4": "Config: ranges enforced, ConfigAck with the settings in force",
    "4.5": "Telemetry cmd_seq is the seq of the last valid Command applied",
    "4.6": "Identity: version 1, printable id, finite limits, each side once",
    "4.7": "FaultReport sent once when a fault is raised",
    "4.8": "Nack: board-to-host types refused with reason 1, with the rejected seq",
    "5.1": "power-up: drive off, no telemetry until the host speaks",
    "5.2": "handshake: Identity within 1 s of Hello",
    "5.3": "Telemetry at the configured rate, one frame per period (board clock)",
    "5.4": "watchdog: drive off, WATCHDOG set and one FaultReport after the watchdog time",
    "5.5": "the next valid Command clears WATCHDOG",
    "5.6": "reconnect: the same board answers again and streams",
}


@dataclass(slots=True)
class Verdict:
    """The outcome of one clause on one board, with the figures it was judged on."""

    clause: str
    status: str = "pass"
    detail: str = ""
    figures: dict[str, Any] = field(default_factory=dict)

    def fail(self, why: str) -> None:
        """Record a failure (the first reason is kept first; later ones are appended)."""
        self.status = "fail"
        self.detail = (
            why if not self.detail or self.detail.startswith("ok") else (f"{self.detail}; {why}")
        )

    def skip(self, why: str) -> None:
        if self.status == "pass":
            self.status = "skip"
            self.detail = why

    def as_dict(self) -> dict[str, Any]:
        return {
            "clause": self.clause,
            "title": CLAUSES[self.clause],
            "status": self.status,
            "detail": self.detail,
            "figures": self.figures,
        }


class Verdicts:
    """One board's verdicts, one per clause, created on first use."""

    def __init__(self) -> None:
        self.by_clause: dict[str, Verdict] = {}

    def __getitem__(self, clause: str) -> Verdict:
        if clause not in CLAUSES:
            raise KeyError(f"no clause {clause} in docs/protocol.md")
        return self.by_clause.setdefault(clause, Verdict(clause))

    def sorted(self) -> list[Verdict]:
        order = list(CLAUSES)
        return sorted(self.by_clause.values(), key=lambda v: order.index(v.clause))

    @property
    def passed(self) -> bool:
        return all(v.status != "fail" for v in self.by_clause.values())
