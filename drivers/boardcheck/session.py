"""What every check shares: the probe, the verdicts, the board's Identity and small helpers
(a heartbeat round trip, waiting for a Command's acknowledgement, raw frames)."""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field

from drivers.base import DriveMode
from drivers.boardcheck.clauses import Verdicts
from drivers.boardcheck.probe import Arrival, BoardProbe
from drivers.protocol import cobs
from drivers.protocol.crc import crc32
from drivers.protocol.messages import (
    Command,
    Heartbeat,
    HeartbeatAck,
    Identity,
    Setpoint,
    Telemetry,
)

BOUND_S = 1.0  # how long an answer may take before it counts as missing (a loaded host)


@dataclass
class Session:
    probe: BoardProbe
    verdicts: Verdicts = field(default_factory=Verdicts)
    identity: Identity | None = None
    commanded: bool = False  # a valid Command was sent: the watchdog may be armed
    token: int = 0xC0DE0000

    @property
    def channels(self) -> int:
        assert self.identity is not None
        return len(self.identity.channels)

    @property
    def period_us(self) -> float:
        assert self.identity is not None
        return 1e6 / self.identity.telemetry_rate_hz

    def heartbeat(self, timeout_s: float = BOUND_S) -> tuple[int, Arrival | None, float]:
        """Send one Heartbeat; (its seq, the matching HeartbeatAck or None, sent host time)."""
        import time

        self.token = (self.token + 1) & 0xFFFFFFFF
        token = self.token
        sent_s = time.monotonic()
        seq = self.probe.send(Heartbeat(token))
        ack = self.probe.wait(
            lambda a: isinstance(a.message, HeartbeatAck) and a.message.token == token, timeout_s
        )
        return seq, ack, sent_s

    def command(self, mode: DriveMode, values: list[float]) -> int:
        seq = self.probe.send(Command(tuple(Setpoint(mode, v) for v in values)))
        self.commanded = True
        return seq

    def acked(self, cmd_seq: int, timeout_s: float = BOUND_S) -> Arrival | None:
        """The first telemetry reporting Command `cmd_seq` as applied."""
        return self.probe.wait(
            lambda a: isinstance(a.message, Telemetry) and a.message.cmd_seq == cmd_seq, timeout_s
        )

    def last_cmd_seq(self) -> int | None:
        tel = self.probe.telemetry()
        return tel[-1][1].cmd_seq if tel else None


def raw_frame(type_code: int, seq: int, body: bytes, *, good_crc: bool = True) -> bytes:
    """A frame built by hand (any type, any body), with a right or a wrong CRC."""
    payload = bytes([type_code]) + seq.to_bytes(2, "little") + body
    crc = crc32(payload) ^ (0 if good_crc else 0x00010000)
    return cobs.encode(payload + crc.to_bytes(4, "little")) + b"\x00"


def median(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")


def p99(values: list[float]) -> float:
    if len(values) < 2:
        return values[0] if values else float("nan")
    return statistics.quantiles(values, n=100, method="inclusive")[98]
