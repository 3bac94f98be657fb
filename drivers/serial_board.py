"""SerialBoard: a `drivers.base.Board` over pyserial, speaking docs/protocol.md.

    board = SerialBoard("/dev/ttyACM0")        # any pyserial URL: COM3, socket://h:p, rfc2217://
    board.connect()                            # Hello -> Identity (+ Config); BoardError if silent
    readings = board.read(time.monotonic())    # latest sample per side, never blocks
    board.command({Side.MASTER: DriveCommand.current(0.4)})   # never blocks
    board.close()

A reader thread owns the port: it feeds received bytes to the sans-I/O `Decoder`, keeps the
latest reading of each side, answers nothing (the host only sends), sends a Heartbeat every
`heartbeat_period_s` to measure the link's round trip, and, when the port fails (unplugged
USB adapter, closed pty), closes it and reopens it with exponential backoff
(`reconnect_min_s` doubling to `reconnect_max_s`), redoing the handshake. A board that comes
back with another board id or other sides is refused (left disconnected, counted).

With `thread=False` there is no reader thread: `read()` runs the link itself (receives
whatever has arrived, reconnects when due, sends heartbeats), for a dedicated control
process whose loop reads every tick anyway: no thread handoff, no GIL contention.

Stale data is never silently reused: `read(now_s)` marks a side's reading `stale=True` and
adds `Fault.LINK` when its last sample is older than `stale_after_s` or the link is down,
and counts it in `LinkStats.stale_reads`; before the first sample a side reads NaN, stale.
`now_s` must be on the same clock as `clock` (default `time.monotonic`).

`command()` writes straight to the port without waiting: on a port with a file descriptor
(every posix serial device and pty) it is one non-blocking os.write; a frame that does not
fit is dropped and counted (`extra["tx_overflows"]`), like a UART overrun. Sides not named in
a call keep their last setpoint, so each Command frame carries every channel (the board's
watchdog is fed by Commands only; Heartbeats do not keep a drive on).

Imports pyserial and drivers.*, never server.*.
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

import serial

from drivers.base import (
    BoardError,
    BoardInfo,
    BoardNotConnected,
    ChannelLimits,
    ChannelReading,
    DriveCommand,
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
    MessageError,
    Nack,
    Setpoint,
    Telemetry,
)

_KNOWN_FAULTS = int(Fault.WATCHDOG | Fault.OVERTEMP | Fault.OVERCURRENT | Fault.SENSOR)
_KNOWN_FAULTS |= int(Fault.SUPPLY | Fault.DRIVE_DISABLED | Fault.CONFIG)
_HELLO_RETRY_S = 0.1
_RTT_WINDOW = 2000


class SerialBoard:
    """One physical (or emulated) board on one serial link. Thread-safe; see module doc."""

    def __init__(
        self,
        url: str,
        *,
        name: str | None = None,
        baudrate: int = 921_600,
        expected_sides: tuple[Side, ...] | None = None,
        telemetry_rate_hz: int | None = None,
        watchdog_ms: int | None = None,
        stale_after_s: float = 0.05,
        handshake_timeout_s: float = 1.0,
        heartbeat_period_s: float = 0.1,
        reconnect_min_s: float = 0.05,
        reconnect_max_s: float = 2.0,
        clock: Callable[[], float] = time.monotonic,
        thread: bool = True,
    ) -> None:
        if not url:
            raise BoardError("a serial URL is required (e.g. /dev/ttyACM0, socket://host:port)")
        if not stale_after_s > 0 or not handshake_timeout_s > 0 or not reconnect_min_s > 0:
            raise BoardError("stale_after_s, handshake_timeout_s and reconnect_min_s must be > 0")
        self.url = url
        self.name = name or url
        self.baudrate = baudrate
        self.expected_sides = expected_sides
        self.telemetry_rate_hz = telemetry_rate_hz
        self.watchdog_ms = watchdog_ms
        self.stale_after_s = stale_after_s
        self.handshake_timeout_s = handshake_timeout_s
        self.heartbeat_period_s = heartbeat_period_s
        self.reconnect_min_s = reconnect_min_s
        self.reconnect_max_s = max(reconnect_max_s, reconnect_min_s)
        self._clock = clock

        self._lock = threading.RLock()  # state shared with the reader thread
        self._tx_lock = threading.Lock()  # the port and the tx sequence number
        self._fresh = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._port: Any = None
        self._fd: int | None = None
        self._decoder = Decoder()
        self._wake_r = self._wake_w = -1  # a pipe: close() wakes the reader's select with it
        self._threaded = thread
        self._backoff_s = reconnect_min_s
        self._retry_at_s = -math.inf

        self._identity: Identity | None = None
        self._info: BoardInfo | None = None
        self._up = False  # port open and handshake done
        self._hello_sent_s = -math.inf
        self._handshake_deadline_s = math.inf
        self._tx_seq = 0
        self._last_cmd: dict[Side, DriveCommand] = {}
        self._cmd_sent_s = [math.nan] * SEQ_MODULO
        self._last_ack_seq: int | None = None
        self._hb_token = 0
        self._hb_sent: dict[int, float] = {}
        self._last_hb_s = -math.inf
        self._latest: dict[Side, ChannelReading] = {}
        self._rx_seq: int | None = None
        self._time_wraps = 0
        self._last_time_us: int | None = None
        self._last_rx_s = -math.inf
        self._rtt: deque[float] = deque(maxlen=_RTT_WINDOW)
        self._cmd_rtt: deque[float] = deque(maxlen=_RTT_WINDOW)
        self._stats = LinkStats()
        self._extra = {
            "tx_overflows": 0.0,
            "tx_dropped": 0.0,
            "tx_errors": 0.0,
            "nacks": 0.0,
            "fault_reports": 0.0,
            "identity_mismatches": 0.0,
            "config_rejected": 0.0,
            "channel_mismatches": 0.0,
            "heartbeat_acks": 0.0,
        }
        self.last_fault_report: FaultReport | None = None
        self.last_nack: Nack | None = None

    # -- Board interface ------------------------------------------------------------------
    @property
    def info(self) -> BoardInfo:
        if self._info is None:
            raise BoardNotConnected(f"{self.name}: not connected (call connect() first)")
        return self._info

    @property
    def connected(self) -> bool:
        return self._up

    def connect(self) -> None:
        """Open the port, handshake, and start the reader thread. Raises BoardError."""
        if self._thread is not None or (not self._threaded and self._connecting):
            return
        try:
            self._open()
        except (serial.SerialException, OSError, ValueError) as exc:
            raise BoardError(f"{self.name}: cannot open {self.url}: {exc}") from exc
        self._stop.clear()
        self._connecting = True
        if self._threaded:
            self._wake_r, self._wake_w = os.pipe()
            self._thread = threading.Thread(
                target=self._run, name=f"serial-{self.name}", daemon=True
            )
            self._thread.start()
        ok = self.wait_for(lambda: self._up or self._stop.is_set(), self.handshake_timeout_s + 0.5)
        if not ok or not self._up:
            mismatch = self._extra["identity_mismatches"] > 0
            self.close()
            why = "answered as another board" if mismatch else "no Identity in time"
            raise BoardError(f"{self.name}: handshake failed on {self.url}: {why}")

    def read(self, now_s: float) -> dict[Side, ChannelReading]:
        """Latest reading of each side; stale ones flagged (see module doc). Never blocks."""
        sides = self.info.sides
        if not self._threaded and self._connecting:
            self._pump()
        out: dict[Side, ChannelReading] = {}
        with self._lock:
            for side in sides:
                r = self._latest.get(side)
                if r is None:
                    r = _missing(side)
                    self._stats.stale_reads += 1
                elif not self._up or now_s - r.received_s > self.stale_after_s:
                    r = replace(r, stale=True, faults=r.faults | Fault.LINK)
                    self._stats.stale_reads += 1
                out[side] = r
        return out

    def command(self, commands: Mapping[Side, DriveCommand]) -> None:
        """Send setpoints (sides not named keep their last one). Never blocks."""
        info = self.info
        for side, cmd in commands.items():
            if side not in info.sides:
                raise BoardError(f"{self.name} carries {[s.value for s in info.sides]}, not {side}")
            if not math.isfinite(cmd.value):
                raise BoardError(f"{self.name}: non-finite setpoint {cmd.value!r} for {side}")
        with self._tx_lock:
            self._last_cmd.update(commands)
            setpoints = tuple(
                Setpoint(c.mode, c.value)
                for c in (self._last_cmd.get(s, DriveCommand.off()) for s in info.sides)
            )
            try:
                frame = Command(setpoints)
                encode_frame(frame, 0)  # a value beyond float32's range cannot be sent
            except MessageError as exc:
                raise BoardError(f"{self.name}: unsendable command: {exc}") from exc
            self._cmd_sent_s[self._tx_seq] = self._clock()
            self._send_locked(frame)

    def safe_off(self) -> None:
        """Command every side off. Idempotent, never raises."""
        with contextlib.suppress(Exception):
            if self._info is not None:
                self.command({side: DriveCommand.off() for side in self._info.sides})

    def close(self) -> None:
        """Drive off, stop the reader thread, close the port. Idempotent."""
        self.safe_off()
        self._stop.set()
        if self._wake_w >= 0:
            with contextlib.suppress(OSError):
                os.write(self._wake_w, b"x")
        with contextlib.suppress(Exception):
            if self._port is not None:
                self._port.cancel_read()
        self._connecting = False
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=2.0)
        self._close_port()
        for fd in (self._wake_r, self._wake_w):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._wake_r = self._wake_w = -1

    def stats(self) -> LinkStats:
        with self._lock:
            s = replace(self._stats, extra=dict(self._extra))
            d = self._decoder.stats
            s.connected = self._up
            s.frames_rx = d.frames
            s.crc_errors = d.crc_errors
            s.decode_errors = d.decode_errors
            s.resyncs = d.resyncs
            s.last_seen_age_s = self._clock() - self._last_rx_s
            rtt, cmd_rtt = list(self._rtt), list(self._cmd_rtt)
        s.rtt_p50_s, s.rtt_p99_s = _percentiles(rtt)
        s.extra["cmd_ack_p50_s"], s.extra["cmd_ack_p99_s"] = _percentiles(cmd_rtt)
        s.extra["bytes_rx"] = float(self._decoder.stats.bytes_rx)
        return s

    # -- conveniences for tests and benches ---------------------------------------------
    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Block until `predicate()` holds, up to `timeout_s`. It is evaluated under the state
        lock at each new frame and at least every 20 ms (so it also sees a silent link)."""
        deadline = self._clock() + timeout_s
        if not self._threaded:  # poll mode: this caller runs the link meanwhile
            while not predicate():
                left = deadline - self._clock()
                if left <= 0 or not self._connecting:
                    return False
                self._step(min(left, 0.02))
            return True
        with self._lock:
            while not predicate():
                left = deadline - self._clock()
                if left <= 0:
                    return False
                self._fresh.wait(timeout=min(left, 0.02))
            return True

    def wait_fresh(self, timeout_s: float) -> bool:
        """Block until a new telemetry frame arrives (and the link is up)."""
        start = self._decoder.stats.frames
        return self.wait_for(lambda: self._up and self._decoder.stats.frames > start, timeout_s)

    def heartbeat(self) -> None:
        """Send one Heartbeat now (the reader thread also sends them periodically)."""
        with self._tx_lock:
            self._send_heartbeat_locked()

    # -- the port -----------------------------------------------------------------------
    def _open(self) -> None:
        port = serial.serial_for_url(
            self.url, baudrate=self.baudrate, timeout=0.05, write_timeout=0.05, do_not_open=True
        )
        port.open()
        with contextlib.suppress(Exception):
            port.reset_input_buffer()  # whatever sat in the buffer is old news
        fd: int | None
        try:
            fd = port.fileno()
        except Exception:  # loop://, socket:// in some versions: no descriptor
            fd = None
        with self._tx_lock:
            self._port, self._fd = port, fd
            self._decoder.reset()
            with self._lock:
                self._rx_seq = None
                self._last_time_us = None
                self._handshake_deadline_s = self._clock() + self.handshake_timeout_s
            self._send_locked(Hello(PROTOCOL_VERSION), leading_delimiter=True)
            self._hello_sent_s = self._clock()

    def _close_port(self) -> None:
        with self._tx_lock:
            port, self._port, self._fd = self._port, None, None
            with self._lock:
                self._up = False
                self._fresh.notify_all()
        if port is not None:
            with contextlib.suppress(Exception):
                port.close()

    def _send_locked(self, msg: Message, *, leading_delimiter: bool = False) -> None:
        """Encode and write one frame; caller holds _tx_lock. Never blocks, never raises."""
        if self._port is None:
            self._extra["tx_dropped"] += 1
            return
        wire = encode_frame(msg, self._tx_seq)
        if leading_delimiter:
            wire = b"\x00" + wire
        self._tx_seq = (self._tx_seq + 1) % SEQ_MODULO
        try:
            if self._fd is not None:
                try:
                    n = os.write(self._fd, wire)
                except BlockingIOError:
                    n = 0
                if n < len(wire):
                    self._extra["tx_overflows"] += 1
            else:
                self._port.write(wire)
        except (OSError, serial.SerialException):
            self._extra["tx_errors"] += 1
            return
        self._stats.frames_tx += 1

    def _send_heartbeat_locked(self) -> None:
        self._hb_token = (self._hb_token + 1) & 0xFFFFFFFF
        now = self._clock()
        self._hb_sent[self._hb_token] = now
        if len(self._hb_sent) > 64:
            self._hb_sent.pop(next(iter(self._hb_sent)))
        self._last_hb_s = now
        self._send_locked(Heartbeat(self._hb_token))

    # -- the reader thread --------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            self._step(0.02)

    def _step(self, timeout_s: float) -> bool:
        """One round of the link: reopen when due, receive for up to `timeout_s`, handle what
        arrived, housekeeping. Returns whether bytes arrived. Run by the reader thread, or
        by `read()` itself when `thread=False`."""
        if self._port is None:
            now = self._clock()
            if now < self._retry_at_s:
                if self._thread is not None:
                    self._stop.wait(min(self._retry_at_s - now, timeout_s))
                return False
            try:
                self._open()
            except (serial.SerialException, OSError, ValueError):
                self._retry_at_s = self._clock() + self._backoff_s
                self._backoff_s = min(self._backoff_s * 2.0, self.reconnect_max_s)
            return False
        try:
            data = self._receive(timeout_s)
        except Exception:  # unplugged: EIO, hang-up, closed under us
            self._close_port()
            return False
        if data:
            self._on_bytes(data)
            if self._up:
                self._backoff_s = self.reconnect_min_s
        self._housekeeping()
        return bool(data)

    def _pump(self) -> None:
        """Poll mode: handle everything that has arrived, without waiting."""
        for _ in range(64):  # bounded: a flood cannot hold the caller
            if not self._step(0.0):
                return

    def _receive(self, timeout_s: float) -> bytes:
        """Whatever arrives within `timeout_s`. On a port with a descriptor: one select and
        one read per burst (pyserial's read(1)-then-in_waiting costs a syscall more)."""
        fd, port = self._fd, self._port
        if fd is None:
            waiting = port.in_waiting
            if waiting == 0 and timeout_s == 0:
                return b""
            return bytes(port.read(waiting or 1))
        watch = [fd] if self._wake_r < 0 else [fd, self._wake_r]
        ready, _, _ = select.select(watch, [], [], timeout_s)
        if fd not in ready:
            return b""
        data = os.read(fd, 65536)
        if not data:  # readable but empty: the other end hung up (an unplugged adapter)
            raise serial.SerialException(f"{self.url}: device disconnected")
        return data

    def _housekeeping(self) -> None:
        """Retry Hello until the handshake is done (or times out); send periodic Heartbeats."""
        now = self._clock()
        timed_out = False
        with self._tx_lock:
            if self._port is None:
                return
            if not self._up:
                if now > self._handshake_deadline_s:
                    timed_out = True
                elif now - self._hello_sent_s > _HELLO_RETRY_S:
                    self._send_locked(Hello(PROTOCOL_VERSION), leading_delimiter=True)
                    self._hello_sent_s = now
            elif self.heartbeat_period_s > 0 and now - self._last_hb_s > self.heartbeat_period_s:
                self._send_heartbeat_locked()
        if timed_out:
            self._close_port()  # the reader loop backs off and reopens

    def _on_bytes(self, data: bytes) -> None:
        now = self._clock()
        frames = self._decoder.feed(data)
        if not frames:
            return
        with self._lock:
            for frame in frames:
                if self._rx_seq is not None:
                    self._stats.lost_frames += seq_gap(self._rx_seq, frame.seq)
                self._rx_seq = frame.seq
                self._last_rx_s = now
                self._handle(frame.seq, frame.message, now)
            self._fresh.notify_all()
        if self._up and self._pending_config is not None:
            cfg, self._pending_config = self._pending_config, None
            with self._tx_lock:
                self._send_locked(cfg)

    _pending_config: Config | None = None
    _connecting = False

    def _handle(self, seq: int, msg: Message, now: float) -> None:
        """Apply one received frame; caller holds _lock."""
        if isinstance(msg, Telemetry):
            if not self._up or self._identity is None:
                return
            self._on_telemetry(seq, msg, now)
        elif isinstance(msg, Identity):
            self._on_identity(msg)
        elif isinstance(msg, HeartbeatAck):
            sent = self._hb_sent.pop(msg.token, None)
            if sent is not None:
                self._rtt.append(now - sent)
                self._extra["heartbeat_acks"] += 1
        elif isinstance(msg, FaultReport):
            self._extra["fault_reports"] += 1
            self.last_fault_report = msg
        elif isinstance(msg, Nack):
            self._extra["nacks"] += 1
            self.last_nack = msg
        elif isinstance(msg, ConfigAck) and not msg.accepted:
            self._extra["config_rejected"] += 1

    def _on_identity(self, ident: Identity) -> None:
        sides = tuple(ch.side for ch in ident.channels)
        if self._identity is not None:
            same = ident.board_id == self._identity.board_id and sides == self._info_sides()
            if not same:  # someone plugged in another board: refuse it
                self._extra["identity_mismatches"] += 1
                return
        elif (self.expected_sides is not None and set(sides) != set(self.expected_sides)) or (
            ident.protocol_version != PROTOCOL_VERSION
        ):
            self._extra["identity_mismatches"] += 1
            self._stop.set()
            return
        if self._up:
            return  # a repeated answer to a retried Hello
        first = self._identity is None
        self._identity = ident
        self._info = BoardInfo(
            board_id=ident.board_id,
            protocol_version=ident.protocol_version,
            sides=sides,
            limits={
                ch.side: ChannelLimits(
                    ch.max_current_a, ch.max_voltage_v, ch.min_temp_c, ch.max_temp_c
                )
                for ch in ident.channels
            },
            sensors=tuple(name for bit, name in SENSOR_NAMES.items() if ident.sensors >> bit & 1),
            firmware=ident.firmware,
            simulated=ident.simulated,
        )
        self._up = True
        if not first:
            self._stats.reconnects += 1
        self._stats.connected = True
        if self.telemetry_rate_hz is not None or self.watchdog_ms is not None:
            self._pending_config = Config(
                self.telemetry_rate_hz or ident.telemetry_rate_hz,
                self.watchdog_ms or ident.watchdog_ms,
            )

    def _info_sides(self) -> tuple[Side, ...]:
        return self._info.sides if self._info is not None else ()

    def _on_telemetry(self, seq: int, msg: Telemetry, now: float) -> None:
        assert self._info is not None
        if len(msg.channels) != len(self._info.sides):
            self._extra["channel_mismatches"] += 1
            return
        last_us = self._last_time_us
        if last_us is not None and last_us - msg.board_time_us > 1 << 31:
            self._time_wraps += 1  # the u32 microsecond clock wrapped (every 71.6 min)
        self._last_time_us = msg.board_time_us
        board_time_s = (self._time_wraps * (1 << 32) + msg.board_time_us) * 1e-6
        for side, ch in zip(self._info.sides, msg.channels, strict=True):
            self._latest[side] = ChannelReading(
                side=side,
                board_time_s=board_time_s,
                face_temp_c=ch.face_temp_c,
                plate_temp_c=ch.plate_temp_c,
                flux_w=ch.flux_w,
                current_a=ch.current_a,
                voltage_v=ch.voltage_v,
                contact=ch.contact,
                faults=Fault(ch.faults & _KNOWN_FAULTS),
                received_s=now,
                stale=False,
                seq=seq,
            )
        if msg.cmd_seq != self._last_ack_seq:
            self._last_ack_seq = msg.cmd_seq
            sent = self._cmd_sent_s[msg.cmd_seq]
            if not math.isnan(sent):
                self._cmd_rtt.append(now - sent)
                self._cmd_sent_s[msg.cmd_seq] = math.nan


def _missing(side: Side) -> ChannelReading:
    nan = math.nan
    return ChannelReading(side, nan, nan, nan, nan, nan, nan, False, Fault.LINK, 0.0, True, 0)


def _percentiles(samples: list[float]) -> tuple[float, float]:
    if len(samples) < 2:
        return (samples[0], samples[0]) if samples else (math.nan, math.nan)
    q = statistics.quantiles(samples, n=100, method="inclusive")
    return statistics.median(samples), q[98]
