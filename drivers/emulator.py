"""A virtual Peltier board on a pseudo-terminal, serving the board protocol from any Board.

The emulator is what a host sees when no hardware is attached: it opens one pty per virtual
board and moves bytes between it and a `drivers.protocol.board_firmware.BoardFirmware` (the
sans-I/O board: Hello, Command, Heartbeat and Config exactly as docs/protocol.md prescribes,
Telemetry at the configured rate, the watchdog). This module is only the I/O shell: the pty,
the select loop, the UART-like whole-frame TX buffer, scheduled stalls and unplugs.
Behind it sits any `drivers.base.Board` — normally `drivers.sim.board.SimBoard` — so the
serial driver is tested through the same code path as real hardware (STYLE principle 5).

Layouts: ``"one"`` — one two-channel board (the seed's Fig. 8: one I/O board for both sides);
``"two"`` — two one-channel boards, ``master`` and ``slave``, sharing one backend.

Fault injection (`FaultConfig`, per port; `FaultInjector` wraps the byte stream between the
firmware and the pty) for tests and demos: garbage bursts and bit flips
in the telemetry stream, dropped telemetry frames, bit flips in what the host sends, link
stalls, and unplug/replug (the pty is closed and a new one opened; with `link_dir` a stable
symlink follows it, as udev's /dev/serial/by-id does for a USB adapter). Everything injected
is counted in `PortStats`, and the last telemetry frames sent are kept by sequence number,
so a test can check the host neither missed a fault nor accepted a wrong value.

One thread serves every port (select over the pty masters), so the backend is only ever
stepped from that thread; `touch` / `release` from other threads take the same lock.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import random
import select
import threading
import time
import tty
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Literal

from drivers.base import Board, ChannelReading, DriveCommand, Side
from drivers.emulator_faults import FaultConfig, FaultInjector, PortStats
from drivers.protocol.board_firmware import BoardFirmware, is_telemetry
from drivers.protocol.messages import ChannelInfo, Telemetry

__all__ = ["Emulator", "FaultConfig", "PortStats"]

Layout = Literal["one", "two"]
DEFAULT_WATCHDOG_MS = 100
MIN_WATCHDOG_MS = BoardFirmware.MIN_WATCHDOG_MS
MAX_WATCHDOG_MS = BoardFirmware.MAX_WATCHDOG_MS
MAX_RATE_HZ = BoardFirmware.MAX_RATE_HZ
KEEP_SENT = 4096  # telemetry frames remembered per port for tests
_HOST_GONE_S = 1.0


class _Port:
    """One virtual board: a pty around a `BoardFirmware`, with its faults and its schedule."""

    def __init__(self, emu: Emulator, name: str, sides: tuple[Side, ...], index: int) -> None:
        self.emu = emu
        self.name = name
        self.sides = sides
        self.board_id = f"{emu.board_id_prefix}-{name}"[:16]
        self.stats = PortStats()
        self.injector = FaultInjector(random.Random(emu.seed * 1000 + index), self.stats)
        self.fw: BoardFirmware | None = None  # built at start(), when the backend has limits
        self.master_fd = -1
        self.slave_fd = -1
        self.pts = ""
        self.stalled_until_s = 0.0
        self.down_until_s = 0.0  # unplugged until then
        self.next_stall_s = math.inf
        self.next_disconnect_s = math.inf
        self.pending: list[bytes] = []  # control frames held back by a stalled link
        self.tx_rest = b""  # tail of a frame the pty did not take at once
        self.blocked_since_s = math.inf

    @property
    def faults(self) -> FaultConfig:
        return self.injector.config

    @faults.setter
    def faults(self, config: FaultConfig) -> None:
        self.injector.config = config

    def boot(self) -> None:
        """Power-up: the firmware, with the backend's true limits."""
        channels = []
        for side in self.sides:
            lim = self.emu.limits(side)
            info = ChannelInfo(
                side, lim.max_current_a, lim.max_voltage_v, lim.min_temp_c, lim.max_temp_c
            )
            channels.append(info)
        self.fw = self.emu.firmware(
            board_id=self.board_id,
            channels=tuple(channels),
            rate_hz=self.emu.rate_hz,
            watchdog_s=self.emu.watchdog_s,
            keep_sent=KEEP_SENT,
        )

    @property
    def firmware(self) -> BoardFirmware:
        assert self.fw is not None, "the emulator is not started"
        return self.fw

    def counters(self) -> PortStats:
        """The shell's counters merged with the firmware's."""
        out = replace(self.stats)
        if self.fw is not None:
            fs = self.fw.stats
            out.frames_rx, out.commands_rx, out.nacks = fs.frames_rx, fs.commands_rx, fs.nacks
            out.watchdog_trips, out.late_ticks = fs.watchdog_trips, fs.late_ticks
            out.telemetry_tx = fs.telemetry_tx
            out.rx_errors = self.fw.decoder.stats.errors
        return out

    # -- pty lifecycle ------------------------------------------------------------------
    def open_pty(self) -> None:
        self.master_fd, self.slave_fd = os.openpty()
        tty.setraw(self.slave_fd)  # no echo, no line editing: the slave is a raw byte pipe
        os.set_blocking(self.master_fd, False)
        self.pts = os.ttyname(self.slave_fd)
        self.firmware.reset_link()
        self.tx_rest = b""
        self.blocked_since_s = math.inf
        if self.emu.link_dir is not None:
            tmp = os.path.join(self.emu.link_dir, f".{self.name}.tmp")
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            os.symlink(self.pts, tmp)
            os.replace(tmp, self.link_path)

    def close_pty(self) -> None:
        for fd in (self.master_fd, self.slave_fd):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.master_fd = self.slave_fd = -1

    @property
    def link_path(self) -> str:
        assert self.emu.link_dir is not None
        return os.path.join(self.emu.link_dir, self.name)

    @property
    def path(self) -> str:
        """What a host opens: the stable symlink when there is one, else the pty."""
        return self.link_path if self.emu.link_dir is not None else self.pts

    def is_up(self, now_s: float) -> bool:
        return self.master_fd >= 0 and now_s >= self.stalled_until_s

    # -- host -> board ------------------------------------------------------------------
    def on_readable(self, now_s: float) -> None:
        try:
            data = os.read(self.master_fd, 4096)
        except OSError as exc:  # EIO: no slave open (cannot happen while we hold one)
            if exc.errno not in (errno.EAGAIN, errno.EIO):
                raise
            return
        self.firmware.receive_data(self.injector.incoming(data), now_s)
        self.after_firmware(now_s)

    def watchdog(self, now_s: float) -> None:
        self.firmware.tick(now_s)
        self.after_firmware(now_s)

    def after_firmware(self, now_s: float) -> None:
        """Apply a drive change to the backend and write what the firmware queued."""
        drive = self.firmware.pop_drive()
        if drive is not None:
            self.emu.backend_command(drive)
        for frame in self.firmware.data_to_send():
            if is_telemetry(frame):
                wire = self.injector.outgoing(frame)
                if wire is not None:
                    self.write(wire, now_s, telemetry=True)
            else:
                self.send(frame, now_s)

    # -- board -> host ------------------------------------------------------------------
    def tick(self, now_s: float, readings: Mapping[Side, ChannelReading] | None) -> None:
        """Telemetry, when due (after the watchdog ran, so it reports the drive in force).
        A stalled link builds no frame (the period passes unused)."""
        if readings is None or not self.firmware.telemetry_slot(now_s):
            return
        if not self.is_up(now_s):
            return
        self.firmware.send_telemetry(now_s, readings)
        self.after_firmware(now_s)

    def send(self, frame: bytes, now_s: float) -> None:
        """A control frame (never subject to injected faults; held back while stalled)."""
        if not self.is_up(now_s):
            if self.master_fd >= 0:
                self.pending.append(frame)
            return
        self.write(frame, now_s)

    def write(self, wire: bytes, now_s: float, *, telemetry: bool = False) -> None:
        """Whole frames only, as a UART driver's TX buffer does: the tail of a partly written
        frame goes out before anything else; telemetry that finds the buffer full is skipped
        (and counted); a host that has not read for `_HOST_GONE_S` stops the streaming."""
        if self.tx_rest and not self.flush_rest(now_s):
            if telemetry:
                self.stats.overflows += 1
            elif len(self.tx_rest) < 1024:
                self.tx_rest += wire  # a control message waits behind the tail
            return
        try:
            n = os.write(self.master_fd, wire)
        except BlockingIOError:
            n = 0
        except OSError:
            return
        if n == 0 and telemetry:
            self.stats.overflows += 1
            self.note_blocked(now_s)
            return
        self.stats.frames_tx += 1
        if n < len(wire):
            self.tx_rest = wire[n:]
            self.note_blocked(now_s)
        else:
            self.blocked_since_s = math.inf

    def flush_rest(self, now_s: float) -> bool:
        """Try to send the tail of a partly written frame; True when nothing is left."""
        if self.tx_rest and self.master_fd >= 0:
            try:
                n = os.write(self.master_fd, self.tx_rest)
            except BlockingIOError:
                n = 0
            except OSError:
                n = len(self.tx_rest)
            self.tx_rest = self.tx_rest[n:]
            if self.tx_rest:
                self.note_blocked(now_s)
        return not self.tx_rest

    def note_blocked(self, now_s: float) -> None:
        self.blocked_since_s = min(self.blocked_since_s, now_s)
        if now_s - self.blocked_since_s > _HOST_GONE_S:
            self.firmware.stop_streaming()  # nobody reads: stop until the host speaks again

    def flush_pending(self, now_s: float) -> None:
        pending, self.pending = self.pending, []
        for frame in pending:
            self.send(frame, now_s)

    # -- scheduled faults ---------------------------------------------------------------
    def schedule(self, now_s: float) -> None:
        f = self.faults
        self.next_stall_s = now_s + f.stall_every_s if f.stall_every_s else math.inf
        self.next_disconnect_s = now_s + f.disconnect_every_s if f.disconnect_every_s else math.inf

    def stall(self, now_s: float, duration_s: float) -> None:
        self.stats.stalls += 1
        self.stalled_until_s = now_s + duration_s

    def unplug(self, now_s: float, duration_s: float) -> None:
        self.stats.disconnects += 1
        self.close_pty()
        self.down_until_s = now_s + duration_s
        self.pending.clear()

    def scheduled_faults(self, now_s: float) -> None:
        if self.master_fd < 0 and now_s >= self.down_until_s:
            self.open_pty()
            self.emu.announce(self.name, self.path)
        if now_s >= self.next_stall_s:
            self.stall(now_s, self.faults.stall_s)
            self.next_stall_s = now_s + self.faults.stall_every_s
        if now_s >= self.next_disconnect_s:
            self.unplug(now_s, self.faults.disconnect_s)
            self.next_disconnect_s = now_s + self.faults.disconnect_every_s
        if self.tx_rest and self.is_up(now_s):
            self.flush_rest(now_s)
        if self.pending and self.is_up(now_s):
            self.flush_pending(now_s)


@dataclass
class Emulator:
    """Virtual boards on ptys in front of `backend`. Use as a context manager or start/stop.

    `rate_hz` is the default telemetry rate and `watchdog_s` the default watchdog time (a
    host may change both with Config). `link_dir`, when given, gets one stable symlink per
    board (`link_dir/master`, ...) that follows the pty across an unplug/replug.
    `on_path(name, path)` is called from the emulator thread after each replug.
    """

    backend: Board | None = None  # None: a SimBoard over the default Plant
    layout: Layout = "one"
    rate_hz: float = 1000.0
    watchdog_s: float = DEFAULT_WATCHDOG_MS / 1000.0
    link_dir: str | None = None
    seed: int = 0
    board_id_prefix: str = "emu"
    on_path: Callable[[str, str], None] | None = None
    firmware: type[BoardFirmware] = BoardFirmware  # a subclass makes a defective board
    clock: Callable[[], float] = time.monotonic
    _ports: dict[str, _Port] = field(default_factory=dict, init=False, repr=False)
    _lock: threading.RLock = field(default_factory=threading.RLock, init=False, repr=False)
    _thread: threading.Thread | None = field(default=None, init=False, repr=False)
    _stop: threading.Event = field(default_factory=threading.Event, init=False, repr=False)
    _t0: float = field(default=0.0, init=False, repr=False)
    error: BaseException | None = field(default=None, init=False, repr=False)
    _board: Board = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.backend is None:
            from drivers.sim.board import SimBoard

            # the emulator runs the firmware watchdog itself: the simulator's own is off
            self.backend = SimBoard(watchdog_s=None)
        self._board = self.backend
        if self.layout not in ("one", "two"):
            raise ValueError(f"layout must be 'one' or 'two', got {self.layout!r}")
        if not 0 < self.rate_hz <= MAX_RATE_HZ:
            raise ValueError(f"rate_hz must be in (0, {MAX_RATE_HZ}]")
        if not MIN_WATCHDOG_MS <= self.watchdog_s * 1000.0 <= MAX_WATCHDOG_MS:
            raise ValueError(f"watchdog must be {MIN_WATCHDOG_MS}-{MAX_WATCHDOG_MS} ms")
        if self.layout == "one":
            self._ports["board"] = _Port(self, "board", (Side.MASTER, Side.SLAVE), 0)
        else:
            self._ports["master"] = _Port(self, "master", (Side.MASTER,), 0)
            self._ports["slave"] = _Port(self, "slave", (Side.SLAVE,), 1)

    # -- public API ---------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._ports)

    def path(self, name: str) -> str:
        return self._ports[name].path

    def paths(self) -> dict[str, str]:
        return {name: port.path for name, port in self._ports.items()}

    def start(self) -> Emulator:
        self._board.connect()
        self._t0 = self.clock()
        for port in self._ports.values():
            port.boot()
            port.open_pty()
            port.schedule(0.0)
        self._thread = threading.Thread(target=self._run, name="board-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for port in self._ports.values():
            port.close_pty()
        with self._lock:
            self._board.safe_off()

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def set_faults(self, faults: FaultConfig, name: str | None = None) -> None:
        """Replace the injected faults of one port (or of every port)."""
        with self._lock:
            now = self._now()
            for port in self._targets(name):
                port.faults = faults
                port.schedule(now)

    def settings(self, name: str) -> tuple[float, float]:
        """(telemetry rate Hz, watchdog s) in force on board `name` (a host may Config them)."""
        with self._lock:
            fw = self._targets(name)[0].firmware
            return fw.rate_hz, fw.watchdog_s

    def fault_config(self, name: str) -> FaultConfig:
        with self._lock:
            return self._targets(name)[0].faults

    def stall(self, duration_s: float, name: str | None = None) -> None:
        with self._lock:
            for port in self._targets(name):
                port.stall(self._now(), duration_s)

    def unplug(self, duration_s: float, name: str | None = None) -> None:
        """Close the pty now; a new one (and the symlink) appears after `duration_s`."""
        with self._lock:
            for port in self._targets(name):
                port.unplug(self._now(), duration_s)

    def touch(self, material: Any, object_temp_c: float) -> None:
        """Slave contact with an object (needs a backend with touch(), e.g. SimBoard)."""
        touch = getattr(self._board, "touch", None)
        if touch is None:
            raise TypeError(f"{type(self._board).__name__} has no touch()")
        with self._lock:
            touch(material, object_temp_c)

    def release(self) -> None:
        release = getattr(self._board, "release", None)
        if release is None:
            raise TypeError(f"{type(self._board).__name__} has no release()")
        with self._lock:
            release()

    def stats(self, name: str) -> PortStats:
        with self._lock:
            return self._ports[name].counters()

    def sent_telemetry(self, name: str) -> dict[int, Telemetry]:
        """The last telemetry frames built for port `name`, by sequence number (pre-fault)."""
        with self._lock:
            return dict(self._ports[name].firmware.sent)

    def drive(self, name: str) -> dict[Side, DriveCommand]:
        """The drive the virtual board is applying now (off after a watchdog trip)."""
        with self._lock:
            return dict(self._ports[name].firmware.drive)

    # -- internals ----------------------------------------------------------------------
    def _targets(self, name: str | None) -> list[_Port]:
        if name is None:
            return list(self._ports.values())
        if name not in self._ports:
            raise KeyError(f"no board {name!r}; boards are {', '.join(self._ports)}")
        return [self._ports[name]]

    def _now(self) -> float:
        return self.clock() - self._t0

    def limits(self, side: Side) -> Any:
        return self._board.info.limits[side]

    def backend_command(self, drive: Mapping[Side, DriveCommand]) -> None:
        with self._lock:
            self._board.command(drive)

    def announce(self, name: str, path: str) -> None:
        if self.on_path is not None:
            self.on_path(name, path)

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # surface to tests/CLI rather than dying silently
            self.error = exc
            raise

    def _loop(self) -> None:
        ports = list(self._ports.values())
        while not self._stop.is_set():
            now = self._now()
            fws = [p.firmware for p in ports]
            due = min(fw.next_due_s if fw.streaming else now + 0.01 for fw in fws)
            timeout = min(max(due - now, 0.0), 0.01)
            fds = {p.master_fd: p for p in ports if p.is_up(now)}
            readable: list[int] = []
            if fds:
                try:
                    readable, _, _ = select.select(list(fds), [], [], timeout)
                except (OSError, ValueError):  # a pty closed under us by unplug()
                    readable = []
            else:
                self._stop.wait(timeout)
            with self._lock:
                now = self._now()
                for fd in readable:
                    port = fds[fd]
                    if port.master_fd == fd:
                        port.on_readable(now)
                for port in ports:
                    port.scheduled_faults(now)
                    port.watchdog(now)
                readings: Mapping[Side, ChannelReading] | None = None
                if any(fw.streaming and now >= fw.next_due_s for fw in fws):
                    readings = self._board.read(now)
                for port in ports:
                    port.tick(now, readings)
