"""Deliberately defective boards for `board-check`'s own tests: each is the reference
BoardFirmware with one clause of docs/protocol.md broken, and the clause it breaks."""

from __future__ import annotations

from drivers.protocol import cobs
from drivers.protocol.board_firmware import BoardFirmware
from drivers.protocol.codec import HEADER, SEQ_MODULO
from drivers.protocol.crc import crc32
from drivers.protocol.messages import Heartbeat, Message, Telemetry


class WrongCrc(BoardFirmware):
    """CRC over the body only (type and seq left out): every frame fails its check."""

    def send(self, msg: Message) -> int:
        seq = self.tx_seq
        self.tx_seq = (seq + 1) % SEQ_MODULO
        body = msg.pack()
        payload = HEADER.pack(int(msg.TYPE), seq) + body + crc32(body).to_bytes(4, "little")
        self._out.append(cobs.encode(payload) + b"\x00")
        return seq


class NoWatchdog(BoardFirmware):
    def tick(self, now_s: float) -> None:
        pass


class HalfRate(BoardFirmware):
    """Streams at half the rate it declares."""

    def telemetry_slot(self, now_s: float) -> bool:
        self.rate_hz /= 2.0
        try:
            return super().telemetry_slot(now_s)
        finally:
            self.rate_hz *= 2.0


class IgnoresConfigRange(BoardFirmware):
    MAX_RATE_HZ = 65535
    MIN_WATCHDOG_MS = 0
    MAX_WATCHDOG_MS = 65535


class SeparateCounters(BoardFirmware):
    """A sequence counter for telemetry and another one for everything else."""

    control_seq = 0

    def send(self, msg: Message) -> int:
        if isinstance(msg, Telemetry):
            return super().send(msg)
        saved, self.tx_seq = self.tx_seq, self.control_seq
        try:
            return super().send(msg)
        finally:
            self.control_seq, self.tx_seq = self.tx_seq, saved


class HeartbeatFeedsWatchdog(BoardFirmware):
    def handle(self, seq: int, msg: Message, now_s: float) -> None:
        if isinstance(msg, Heartbeat):
            self.last_cmd_s = now_s
        super().handle(seq, msg, now_s)


class StaleCmdSeq(BoardFirmware):
    """Applies Commands but never reports which one (cmd_seq stays 0)."""

    def send_telemetry(self, now_s: float, readings: object) -> None:
        saved, self.cmd_seq = self.cmd_seq, 0
        try:
            super().send_telemetry(now_s, readings)  # type: ignore[arg-type]
        finally:
            self.cmd_seq = saved


DEFECTS: dict[str, tuple[type[BoardFirmware], str]] = {
    "wrong CRC": (WrongCrc, "2.3"),
    "no watchdog": (NoWatchdog, "5.4"),
    "half the telemetry rate": (HalfRate, "5.3"),
    "ignores the Config range": (IgnoresConfigRange, "4.4"),
    "separate sequence counters": (SeparateCounters, "2.2"),
    "heartbeat feeds the watchdog": (HeartbeatFeedsWatchdog, "4.3"),
    "stale cmd_seq": (StaleCmdSeq, "4.5"),
}
