"""SerialBoard: a `drivers.base.Board` over pyserial, speaking docs/protocol.md.

    board = SerialBoard("/dev/ttyACM0")        # any pyserial URL: COM3, socket://h:p, rfc2217://
    board.connect()                            # Hello -> Identity (+ Config); BoardError if silent
    readings = board.read(time.monotonic())    # latest sample per side, never blocks
    board.command({Side.MASTER: DriveCommand.current(0.4)})   # never blocks
    board.close()

This module is the I/O shell around `drivers.protocol.host_link.HostLink`, the sans-I/O host
side of the link (handshake, heartbeats, sequence gaps, clock unwrapping, stale detection):
it owns the port, passes the time in and writes whatever the link queued. A reader thread
feeds received bytes to the link, and, when the port fails (unplugged USB adapter, closed
pty), closes it and reopens it with exponential backoff (`reconnect_min_s` doubling to
`reconnect_max_s`); the link then redoes the handshake. A board that comes back with another
board id or other sides is refused (left disconnected, counted).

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
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import serial

from drivers.base import (
    BoardError,
    BoardInfo,
    BoardNotConnected,
    ChannelReading,
    DriveCommand,
    LinkStats,
    Side,
)
from drivers.protocol.host_link import HostLink, LinkSettings
from drivers.protocol.messages import FaultReport, MessageError, Nack, Setpoint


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
        self.handshake_timeout_s = handshake_timeout_s
        self.reconnect_min_s = reconnect_min_s
        self.reconnect_max_s = max(reconnect_max_s, reconnect_min_s)
        self._clock = clock
        self._link = HostLink(
            LinkSettings(
                expected_sides=expected_sides,
                telemetry_rate_hz=telemetry_rate_hz,
                watchdog_ms=watchdog_ms,
                stale_after_s=stale_after_s,
                handshake_timeout_s=handshake_timeout_s,
                heartbeat_period_s=heartbeat_period_s,
            )
        )

        self._lock = threading.RLock()  # the link's state and the port's TX side
        self._fresh = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._port: Any = None
        self._fd: int | None = None
        self._wake_r = self._wake_w = -1  # a pipe: close() wakes the reader's select with it
        self._threaded = thread
        self._connecting = False
        self._backoff_s = reconnect_min_s
        self._retry_at_s = -math.inf
        self._last_cmd: dict[Side, DriveCommand] = {}

    # -- Board interface ------------------------------------------------------------------
    @property
    def info(self) -> BoardInfo:
        info = self._link.info
        if info is None:
            raise BoardNotConnected(f"{self.name}: not connected (call connect() first)")
        return info

    @property
    def connected(self) -> bool:
        return self._link.up

    @property
    def last_fault_report(self) -> FaultReport | None:
        return self._link.last_fault_report

    @property
    def last_nack(self) -> Nack | None:
        return self._link.last_nack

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
        link = self._link
        ok = self.wait_for(lambda: link.up or self._stop.is_set(), self.handshake_timeout_s + 0.5)
        if not ok or not link.up:
            mismatch = link.extra["identity_mismatches"] > 0
            self.close()
            why = "answered as another board" if mismatch else "no Identity in time"
            raise BoardError(f"{self.name}: handshake failed on {self.url}: {why}")

    def read(self, now_s: float) -> dict[Side, ChannelReading]:
        """Latest reading of each side; stale ones flagged (see module doc). Never blocks."""
        self.info  # noqa: B018 -- raises BoardNotConnected before the first handshake
        if not self._threaded and self._connecting:
            self._pump()
        with self._lock:
            return self._link.readings(now_s)

    def command(self, commands: Mapping[Side, DriveCommand]) -> None:
        """Send setpoints (sides not named keep their last one). Never blocks."""
        info = self.info
        for side, cmd in commands.items():
            if side not in info.sides:
                raise BoardError(f"{self.name} carries {[s.value for s in info.sides]}, not {side}")
            if not math.isfinite(cmd.value):
                raise BoardError(f"{self.name}: non-finite setpoint {cmd.value!r} for {side}")
        with self._lock:
            self._last_cmd.update(commands)
            setpoints = tuple(
                Setpoint(c.mode, c.value)
                for c in (self._last_cmd.get(s, DriveCommand.off()) for s in info.sides)
            )
            if self._port is None:
                self._link.extra["tx_dropped"] += 1
                return
            try:
                self._link.send_command(setpoints, self._clock())
            except MessageError as exc:
                raise BoardError(f"{self.name}: unsendable command: {exc}") from exc
            self._flush_locked()

    def safe_off(self) -> None:
        """Command every side off. Idempotent, never raises."""
        with contextlib.suppress(Exception):
            if self._link.info is not None:
                self.command({side: DriveCommand.off() for side in self._link.info.sides})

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
            return self._link.stats(self._clock())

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
        d = self._link.decoder.stats
        start = d.frames
        return self.wait_for(lambda: self._link.up and d.frames > start, timeout_s)

    def heartbeat(self) -> None:
        """Send one Heartbeat now (the reader thread also sends them periodically)."""
        with self._lock:
            if self._port is None:
                self._link.extra["tx_dropped"] += 1
                return
            self._link.send_heartbeat(self._clock())
            self._flush_locked()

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
        with self._lock:
            self._port, self._fd = port, fd
            self._link.start(self._clock())
            self._flush_locked()

    def _close_port(self) -> None:
        with self._lock:
            port, self._port, self._fd = self._port, None, None
            self._link.port_closed()
            self._fresh.notify_all()
        if port is not None:
            with contextlib.suppress(Exception):
                port.close()

    def _flush_locked(self) -> None:
        """Write every frame the link queued; caller holds _lock. Never blocks, never raises:
        a frame the port does not take at once is counted (a UART overrun), not retried."""
        extra, counters = self._link.extra, self._link.counters
        for wire in self._link.data_to_send():
            try:
                if self._fd is not None:
                    try:
                        n = os.write(self._fd, wire)
                    except BlockingIOError:
                        n = 0
                    if n < len(wire):
                        extra["tx_overflows"] += 1
                else:
                    self._port.write(wire)
            except (OSError, serial.SerialException):
                extra["tx_errors"] += 1
                continue
            counters.frames_tx += 1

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
        link = self._link
        with self._lock:
            if data:
                if link.receive_data(data, self._clock()):
                    self._fresh.notify_all()
                if link.refused:
                    self._stop.set()
                if link.up:
                    self._backoff_s = self.reconnect_min_s
            if self._port is not None:
                link.tick(self._clock())
                self._flush_locked()
            timed_out = link.timed_out
        if timed_out:
            self._close_port()  # the reader loop backs off and reopens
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
