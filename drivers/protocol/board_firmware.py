"""The board's side of the link as a sans-I/O state machine (docs/protocol.md, sections 4-5).

    fw = BoardFirmware(board_id="emu-board", channels=(ChannelInfo(Side.MASTER, ...), ...))
    fw.receive_data(bytes_from_host, now_s)     # Hello, Command, Heartbeat, Config
    fw.tick(now_s)                              # the watchdog
    if fw.telemetry_slot(now_s):                # a telemetry period started
        fw.send_telemetry(now_s, readings)      # sampled at the period's start
    for frame in fw.data_to_send(): ...         # one encoded frame per item, delimiter included
    if (drive := fw.pop_drive()) is not None: backend.command(drive)

The shape of the `websockets` library's protocol.py: no I/O, no clock and no threads in here;
the caller passes the time (`now_s`, seconds on any monotonic clock; the board's microsecond
clock is `now_s * 1e6` mod 2^32) and moves the bytes. So the same logic runs behind a pty
(drivers/emulator.py), under a test with a fake clock and byte literals, or as the reference
for firmware/ (the C core mirrors it function by function).

Invariants: one tx sequence number for every frame sent, whatever its type; the watchdog is
fed by a valid Command only (never by Heartbeat), cannot be disabled, and turns every channel
off with one FaultReport when it trips; setpoints are clipped to the declared limits; a frame
that failed its CRC is never acted upon (nor Nacked). The ranges and defaults are class
attributes so a test can build a deliberately defective board by subclassing.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass

from drivers.base import ChannelReading, DriveCommand, DriveMode, Fault, Side
from drivers.protocol.codec import SEQ_MODULO, Decoder, encode_frame
from drivers.protocol.messages import (
    ALL_SENSORS,
    BOARD_CHANNEL,
    PROTOCOL_VERSION,
    ChannelInfo,
    Command,
    Config,
    ConfigAck,
    FaultReport,
    Heartbeat,
    HeartbeatAck,
    Hello,
    Identity,
    Message,
    Nack,
    NackReason,
    Telemetry,
    TelemetryChannel,
    f32,
)

WIRE_FAULT_MASK = 0xFFFF & ~int(Fault.LINK)  # a board never reports LINK (bit 7)


@dataclass(slots=True)
class FirmwareStats:
    """What the firmware did since power-up (the decoder's own counters are separate)."""

    frames_rx: int = 0
    commands_rx: int = 0
    nacks: int = 0
    watchdog_trips: int = 0
    late_ticks: int = 0  # telemetry periods started more than two periods late
    telemetry_tx: int = 0  # telemetry frames built (their seq numbers are used up)


class BoardFirmware:
    """One board: its channels, watchdog, configuration and telemetry schedule. Not
    thread-safe: the I/O shell serializes calls."""

    MIN_RATE_HZ = 1
    MAX_RATE_HZ = 2000
    MIN_WATCHDOG_MS = 10
    MAX_WATCHDOG_MS = 1000

    def __init__(
        self,
        *,
        board_id: str,
        channels: tuple[ChannelInfo, ...],
        firmware: str = "teletherm-emu 1",
        simulated: bool = True,
        sensors: int = ALL_SENSORS,
        rate_hz: float = 1000.0,
        watchdog_s: float = 0.1,
        keep_sent: int = 0,
    ) -> None:
        self.board_id = board_id
        self.channels = channels
        self.sides = tuple(ch.side for ch in channels)
        self.firmware = firmware
        self.simulated = simulated
        self.sensors = sensors
        self.rate_hz = rate_hz
        self.watchdog_s = watchdog_s
        self.keep_sent = keep_sent
        self.decoder = Decoder()
        self.stats = FirmwareStats()
        self.tx_seq = 0
        self.cmd_seq = 0
        self.streaming = False
        self.armed = False  # a Command has been received since power-up
        self.tripped = False
        self.last_cmd_s = 0.0
        self.next_due_s = 0.0
        self.slot_s = 0.0  # start of the telemetry period being served
        self.drive: dict[Side, DriveCommand] = {s: DriveCommand.off() for s in self.sides}
        self.sent: OrderedDict[int, Telemetry] = OrderedDict()  # for tests: by seq
        self._out: list[bytes] = []
        self._drive_changed = False

    # -- the sans-I/O interface ---------------------------------------------------------
    def receive_data(self, data: bytes, now_s: float) -> None:
        """Bytes from the host, in any chunking."""
        for frame in self.decoder.feed(data):
            self.stats.frames_rx += 1
            self.handle(frame.seq, frame.message, now_s)

    def data_to_send(self) -> list[bytes]:
        """Frames to write, oldest first, each a whole encoded frame with its delimiter."""
        out, self._out = self._out, []
        return out

    def tick(self, now_s: float) -> None:
        """The watchdog: drive off and one FaultReport when no valid Command came in time."""
        if self.armed and not self.tripped and now_s - self.last_cmd_s > self.watchdog_s:
            self.trip_watchdog(now_s)

    def telemetry_slot(self, now_s: float) -> bool:
        """Whether a telemetry period starts now (and advance the schedule). A period that
        is more than one period late is not caught up: stale telemetry is never queued.
        The frame is stamped with its period's start (`slot_s`, on the grid of periods), as a
        timer interrupt would sample it, so the board clock shows the schedule even when this
        process runs late: consecutive frames' board times differ by whole periods."""
        if not self.streaming or now_s < self.next_due_s:
            return False
        period = 1.0 / self.rate_hz
        late_s = now_s - self.next_due_s
        self.slot_s = self.next_due_s
        if late_s > 2.0 * period:  # skip whole periods, staying on the grid
            self.stats.late_ticks += 1
            self.slot_s += period * (math.floor(late_s / period) - 1)
        self.next_due_s = self.slot_s + period
        return True

    def send_telemetry(self, now_s: float, readings: Mapping[Side, ChannelReading]) -> None:
        """One Telemetry frame of `readings` (the plant's sample at the period's start)."""
        channels = []
        for side in self.sides:
            r = readings[side]
            faults = (int(r.faults) | self.board_faults(side)) & WIRE_FAULT_MASK
            values = (r.face_temp_c, r.plate_temp_c, r.flux_w, r.current_a, r.voltage_v)
            face, plate, flux, cur, volt = (f32(v) for v in values)  # as the wire carries them
            channels.append(TelemetryChannel(face, plate, flux, cur, volt, faults, r.contact))
        msg = Telemetry(self.board_time_us(self.slot_s), self.cmd_seq, tuple(channels))
        seq = self.send(msg)
        if self.keep_sent:
            self.sent[seq] = msg
            if len(self.sent) > self.keep_sent:
                self.sent.popitem(last=False)
        self.stats.telemetry_tx += 1

    def pop_drive(self) -> dict[Side, DriveCommand] | None:
        """The drive now in force if it changed since the last call (else None)."""
        if not self._drive_changed:
            return None
        self._drive_changed = False
        return dict(self.drive)

    def reset_link(self) -> None:
        """The host went away (a new pty, a replug): forget a partial frame, stop streaming.
        Configuration and counters survive, as on a self-powered board."""
        self.decoder.reset()
        self.streaming = False
        self._out.clear()

    def stop_streaming(self) -> None:
        """Nobody reads (the shell saw its TX buffer full for long): quiet until spoken to."""
        self.streaming = False

    # -- behaviour ------------------------------------------------------------------------
    def handle(self, seq: int, msg: Message, now_s: float) -> None:
        if isinstance(msg, Hello):
            self.streaming = True
            self.send(self.identity())
        elif isinstance(msg, Command):
            self.on_command(seq, msg, now_s)
        elif isinstance(msg, Heartbeat):
            self.streaming = True
            self.send(HeartbeatAck(msg.token, self.board_time_us(now_s)))
        elif isinstance(msg, Config):
            self.on_config(msg)
        else:  # a board-to-host message sent to the board
            self.nack(msg, seq, NackReason.UNKNOWN_TYPE)

    def on_command(self, seq: int, msg: Command, now_s: float) -> None:
        if len(msg.channels) != len(self.sides):
            self.nack(msg, seq, NackReason.WRONG_CHANNEL_COUNT)
            return
        self.stats.commands_rx += 1
        self.streaming = True
        self.armed = True
        self.tripped = False
        self.last_cmd_s = now_s
        self.cmd_seq = seq
        for side, sp in zip(self.sides, msg.channels, strict=True):
            self.drive[side] = self.clip(side, DriveCommand(sp.mode, sp.value))
        self._drive_changed = True

    def on_config(self, msg: Config) -> None:
        ok = self.MIN_RATE_HZ <= msg.telemetry_rate_hz <= self.MAX_RATE_HZ and (
            self.MIN_WATCHDOG_MS <= msg.watchdog_ms <= self.MAX_WATCHDOG_MS
        )
        if ok:
            self.rate_hz = float(msg.telemetry_rate_hz)
            self.watchdog_s = msg.watchdog_ms / 1000.0
        self.send(ConfigAck(ok, round(self.rate_hz), round(self.watchdog_s * 1000.0)))

    def trip_watchdog(self, now_s: float) -> None:
        self.tripped = True
        self.stats.watchdog_trips += 1
        self.drive = {s: DriveCommand.off() for s in self.sides}
        self._drive_changed = True
        bits = int(Fault.WATCHDOG | Fault.DRIVE_DISABLED)
        since_ms = round((now_s - self.last_cmd_s) * 1000.0)
        self.send(FaultReport(self.board_time_us(now_s), BOARD_CHANNEL, bits, bits, since_ms))

    def nack(self, msg: Message, seq: int, reason: NackReason) -> None:
        self.stats.nacks += 1
        self.send(Nack(int(msg.TYPE), seq, reason))

    def clip(self, side: Side, cmd: DriveCommand) -> DriveCommand:
        """The firmware's own limit: setpoints beyond the declared maximum are clipped."""
        ch = self.channels[self.sides.index(side)]
        bound = {
            DriveMode.OFF: 0.0,
            DriveMode.CURRENT: ch.max_current_a,
            DriveMode.VOLTAGE: ch.max_voltage_v,
            DriveMode.PWM: 1.0,
        }[cmd.mode]
        return DriveCommand(cmd.mode, min(bound, max(-bound, cmd.value)))

    def board_faults(self, side: Side) -> int:
        bits = Fault.NONE
        if self.tripped:
            bits |= Fault.WATCHDOG
        if self.tripped or not self.drive[side].enabled:
            bits |= Fault.DRIVE_DISABLED
        return int(bits)

    def identity(self) -> Identity:
        return Identity(
            PROTOCOL_VERSION,
            self.board_id,
            self.firmware,
            self.simulated,
            self.sensors,
            round(self.rate_hz),
            round(self.watchdog_s * 1000.0),
            self.channels,
        )

    def send(self, msg: Message) -> int:
        """Queue one frame; returns the sequence number it used up."""
        seq = self.tx_seq
        self.tx_seq = (seq + 1) % SEQ_MODULO
        self._out.append(encode_frame(msg, seq))
        return seq

    @staticmethod
    def board_time_us(now_s: float) -> int:
        """The board's free-running microsecond clock (u32, wraps every 71.6 min)."""
        return int(now_s * 1e6) & 0xFFFFFFFF


def is_telemetry(frame: bytes) -> bool:
    """Whether an encoded frame is Telemetry: its type is the first payload byte, right after
    the COBS code byte (a type is never 0, so the first code byte is >= 2)."""
    return len(frame) > 1 and frame[0] >= 2 and frame[1] == 0x80
