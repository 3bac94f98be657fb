"""The host's side of the link as a sans-I/O state machine (docs/protocol.md, section 5).

    link = HostLink(expected_sides=None, telemetry_rate_hz=None, watchdog_ms=None)
    link.start(now_s)                      # a port (re)opened: 00 + Hello
    link.receive_data(bytes, now_s)        # Identity, Telemetry, acks, reports
    link.tick(now_s)                       # Hello retries, handshake timeout, heartbeats
    link.send_command(setpoints, now_s)    # one Command frame
    for frame in link.data_to_send(): ...  # whole encoded frames, oldest first
    link.readings(now_s)                   # latest sample per side, stale ones flagged

The shape of the `websockets` library's protocol.py: no I/O, no clock, no threads; the I/O
shell (drivers/serial_board.py) owns the port, passes the time in and writes what is queued.
So the handshake (Hello every 100 ms until Identity, default timeout 1 s, the board id and the
sides checked on a reconnect, Config resent), sequence-gap counting, the unwrapping of the
board's u32 microsecond clock, heartbeat round trips and stale detection are tested here with
byte literals and a fake clock.

Invariants: a stale reading is never handed out as fresh (older than `stale_after_s`, or the
link is down, or nothing received yet: `stale=True` with `Fault.LINK`); a board that comes
back with another id or other sides is refused; one tx sequence number for every frame.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from dataclasses import dataclass, replace

from drivers.base import (
    BoardInfo,
    ChannelLimits,
    ChannelReading,
    Fault,
    LinkStats,
    Side,
)
from drivers.protocol.codec import SEQ_MODULO, Decoder, encode_frame, seq_gap
from drivers.protocol.messages import (
    PROTOCOL_VERSION,
    SENSOR_NAMES,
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
    Setpoint,
    Telemetry,
)

KNOWN_FAULTS = int(Fault.WATCHDOG | Fault.OVERTEMP | Fault.OVERCURRENT | Fault.SENSOR) | int(
    Fault.SUPPLY | Fault.DRIVE_DISABLED | Fault.CONFIG
)
HELLO_RETRY_S = 0.1
RTT_WINDOW = 2000
EXTRA_COUNTERS = (
    "tx_overflows",
    "tx_dropped",
    "tx_errors",
    "nacks",
    "fault_reports",
    "identity_mismatches",
    "config_rejected",
    "channel_mismatches",
    "heartbeat_acks",
)


@dataclass(frozen=True, slots=True)
class LinkSettings:
    """What the host asks of the board and how patient it is (seconds)."""

    expected_sides: tuple[Side, ...] | None = None
    telemetry_rate_hz: int | None = None
    watchdog_ms: int | None = None
    stale_after_s: float = 0.05
    handshake_timeout_s: float = 1.0
    heartbeat_period_s: float = 0.1


class HostLink:
    """One board's link, host side. Not thread-safe: the shell serializes calls."""

    def __init__(self, settings: LinkSettings | None = None) -> None:
        self.settings = settings or LinkSettings()
        self.decoder = Decoder()
        self.identity: Identity | None = None
        self.info: BoardInfo | None = None
        self.up = False  # handshake done on the port now open
        self.refused = False  # the first board answered with the wrong version or sides
        self.timed_out = False  # no Identity within the handshake timeout: reopen the port
        self.counters = LinkStats()
        self.extra = dict.fromkeys(EXTRA_COUNTERS, 0.0)
        self.last_fault_report: FaultReport | None = None
        self.last_nack: Nack | None = None
        self.latest: dict[Side, ChannelReading] = {}
        self.last_rx_s = -math.inf
        self.rtt: deque[float] = deque(maxlen=RTT_WINDOW)
        self.cmd_rtt: deque[float] = deque(maxlen=RTT_WINDOW)
        self.tx_seq = 0
        self._out: list[bytes] = []
        self._open = False
        self._hello_sent_s = -math.inf
        self._deadline_s = math.inf
        self._last_hb_s = -math.inf
        self._hb_token = 0
        self._hb_sent: dict[int, float] = {}
        self._cmd_sent_s = [math.nan] * SEQ_MODULO
        self._last_ack_seq: int | None = None
        self._rx_seq: int | None = None
        self._time_wraps = 0
        self._last_time_us: int | None = None

    # -- the sans-I/O interface ---------------------------------------------------------
    def start(self, now_s: float) -> None:
        """A port was (re)opened: forget partial frames and sequence state, send 00 + Hello."""
        self.decoder.reset()
        self._open = True
        self.up = False
        self.timed_out = False
        self._rx_seq = None
        self._last_time_us = None
        self._deadline_s = now_s + self.settings.handshake_timeout_s
        self.send(Hello(PROTOCOL_VERSION), leading_delimiter=True)
        self._hello_sent_s = now_s

    def port_closed(self) -> None:
        """The port is gone (unplugged, closed): the link is down until `start` again."""
        self._open = False
        self.up = False
        self._out.clear()

    def receive_data(self, data: bytes, now_s: float) -> int:
        """Bytes from the board, in any chunking; returns the number of frames decoded."""
        frames = self.decoder.feed(data)
        for frame in frames:
            if self._rx_seq is not None:
                self.counters.lost_frames += seq_gap(self._rx_seq, frame.seq)
            self._rx_seq = frame.seq
            self.last_rx_s = now_s
            self.handle(frame.seq, frame.message, now_s)
        return len(frames)

    def data_to_send(self) -> list[bytes]:
        out, self._out = self._out, []
        return out

    def tick(self, now_s: float) -> None:
        """Retry Hello until the handshake is done (or times out); periodic Heartbeats."""
        if not self._open:
            return
        if not self.up:
            if now_s > self._deadline_s:
                self.timed_out = True
            elif now_s - self._hello_sent_s > HELLO_RETRY_S:
                self.send(Hello(PROTOCOL_VERSION), leading_delimiter=True)
                self._hello_sent_s = now_s
        elif self.settings.heartbeat_period_s > 0 and (
            now_s - self._last_hb_s > self.settings.heartbeat_period_s
        ):
            self.send_heartbeat(now_s)

    def send_command(self, setpoints: tuple[Setpoint, ...], now_s: float) -> None:
        """One Command frame (every channel, in Identity order). Raises MessageError for a
        value a float32 cannot carry, before anything is queued or counted."""
        frame = Command(setpoints)
        encode_frame(frame, 0)  # a value beyond float32's range cannot be sent
        self._cmd_sent_s[self.tx_seq] = now_s
        self.send(frame)

    def send_heartbeat(self, now_s: float) -> None:
        self._hb_token = (self._hb_token + 1) & 0xFFFFFFFF
        self._hb_sent[self._hb_token] = now_s
        if len(self._hb_sent) > 64:
            self._hb_sent.pop(next(iter(self._hb_sent)))
        self._last_hb_s = now_s
        self.send(Heartbeat(self._hb_token))

    def send(self, msg: Message, *, leading_delimiter: bool = False) -> None:
        wire = encode_frame(msg, self.tx_seq)
        self.tx_seq = (self.tx_seq + 1) % SEQ_MODULO
        self._out.append(b"\x00" + wire if leading_delimiter else wire)

    def readings(self, now_s: float) -> dict[Side, ChannelReading]:
        """Latest reading of each side; stale ones flagged and counted."""
        assert self.info is not None
        out: dict[Side, ChannelReading] = {}
        for side in self.info.sides:
            r = self.latest.get(side)
            if r is None:
                r = missing_reading(side)
                self.counters.stale_reads += 1
            elif not self.up or now_s - r.received_s > self.settings.stale_after_s:
                r = replace(r, stale=True, faults=r.faults | Fault.LINK)
                self.counters.stale_reads += 1
            out[side] = r
        return out

    def stats(self, now_s: float) -> LinkStats:
        s = replace(self.counters, extra=dict(self.extra))
        d = self.decoder.stats
        s.connected = self.up
        s.frames_rx = d.frames
        s.crc_errors = d.crc_errors
        s.decode_errors = d.decode_errors
        s.resyncs = d.resyncs
        s.last_seen_age_s = now_s - self.last_rx_s
        s.rtt_p50_s, s.rtt_p99_s = percentiles(list(self.rtt))
        s.extra["cmd_ack_p50_s"], s.extra["cmd_ack_p99_s"] = percentiles(list(self.cmd_rtt))
        s.extra["bytes_rx"] = float(d.bytes_rx)
        return s

    # -- what arrives ---------------------------------------------------------------------
    def handle(self, seq: int, msg: Message, now_s: float) -> None:
        if isinstance(msg, Telemetry):
            if self.up and self.identity is not None:
                self.on_telemetry(seq, msg, now_s)
        elif isinstance(msg, Identity):
            self.on_identity(msg)
        elif isinstance(msg, HeartbeatAck):
            sent = self._hb_sent.pop(msg.token, None)
            if sent is not None:
                self.rtt.append(now_s - sent)
                self.extra["heartbeat_acks"] += 1
        elif isinstance(msg, FaultReport):
            self.extra["fault_reports"] += 1
            self.last_fault_report = msg
        elif isinstance(msg, Nack):
            self.extra["nacks"] += 1
            self.last_nack = msg
        elif isinstance(msg, ConfigAck) and not msg.accepted:
            self.extra["config_rejected"] += 1

    def on_identity(self, ident: Identity) -> None:
        sides = tuple(ch.side for ch in ident.channels)
        if self.identity is not None:
            known = self.info.sides if self.info is not None else ()
            if ident.board_id != self.identity.board_id or sides != known:
                self.extra["identity_mismatches"] += 1  # another board plugged in: refuse it
                return
        elif (
            self.settings.expected_sides is not None
            and set(sides) != set(self.settings.expected_sides)
        ) or ident.protocol_version != PROTOCOL_VERSION:
            self.extra["identity_mismatches"] += 1
            self.refused = True
            return
        if self.up:
            return  # a repeated answer to a retried Hello
        first = self.identity is None
        self.identity = ident
        self.info = board_info(ident)
        self.up = True
        if not first:
            self.counters.reconnects += 1
        self.counters.connected = True
        rate, watchdog = self.settings.telemetry_rate_hz, self.settings.watchdog_ms
        if rate is not None or watchdog is not None:
            self.send(Config(rate or ident.telemetry_rate_hz, watchdog or ident.watchdog_ms))

    def on_telemetry(self, seq: int, msg: Telemetry, now_s: float) -> None:
        assert self.info is not None
        if len(msg.channels) != len(self.info.sides):
            self.extra["channel_mismatches"] += 1
            return
        last_us = self._last_time_us
        if last_us is not None and last_us - msg.board_time_us > 1 << 31:
            self._time_wraps += 1  # the u32 microsecond clock wrapped (every 71.6 min)
        self._last_time_us = msg.board_time_us
        board_time_s = (self._time_wraps * (1 << 32) + msg.board_time_us) * 1e-6
        for side, ch in zip(self.info.sides, msg.channels, strict=True):
            self.latest[side] = ChannelReading(
                side=side,
                board_time_s=board_time_s,
                face_temp_c=ch.face_temp_c,
                plate_temp_c=ch.plate_temp_c,
                flux_w=ch.flux_w,
                current_a=ch.current_a,
                voltage_v=ch.voltage_v,
                contact=ch.contact,
                faults=Fault(ch.faults & KNOWN_FAULTS),
                received_s=now_s,
                stale=False,
                seq=seq,
            )
        if msg.cmd_seq != self._last_ack_seq:
            self._last_ack_seq = msg.cmd_seq
            sent = self._cmd_sent_s[msg.cmd_seq]
            if not math.isnan(sent):
                self.cmd_rtt.append(now_s - sent)
                self._cmd_sent_s[msg.cmd_seq] = math.nan


def board_info(ident: Identity) -> BoardInfo:
    """What the rest of the host sees of a board, from its Identity."""
    return BoardInfo(
        board_id=ident.board_id,
        protocol_version=ident.protocol_version,
        sides=tuple(ch.side for ch in ident.channels),
        limits={
            ch.side: ChannelLimits(ch.max_current_a, ch.max_voltage_v, ch.min_temp_c, ch.max_temp_c)
            for ch in ident.channels
        },
        sensors=tuple(name for bit, name in SENSOR_NAMES.items() if ident.sensors >> bit & 1),
        firmware=ident.firmware,
        simulated=ident.simulated,
    )


def missing_reading(side: Side) -> ChannelReading:
    """Before the first sample: NaN everywhere, stale, LINK."""
    nan = math.nan
    return ChannelReading(side, nan, nan, nan, nan, nan, nan, False, Fault.LINK, 0.0, True, 0)


def percentiles(samples: list[float]) -> tuple[float, float]:
    """(median, 99th percentile); NaN when empty."""
    if len(samples) < 2:
        return (samples[0], samples[0]) if samples else (math.nan, math.nan)
    q = statistics.quantiles(samples, n=100, method="inclusive")
    return statistics.median(samples), q[98]
