"""A virtual Peltier board on a pseudo-terminal, serving the board protocol from any Board.

The emulator is what a host sees when no hardware is attached: it opens one pty per virtual
board, answers Hello, Command, Heartbeat and Config exactly as docs/protocol.md prescribes,
streams Telemetry at the configured rate, and runs the firmware-side watchdog (drive off and
a FaultReport when no valid Command arrived within the watchdog time, default 100 ms).
Behind it sits any `drivers.base.Board` — normally `drivers.sim.board.SimBoard` — so the
serial driver is tested through the same code path as real hardware (STYLE principle 5).

Layouts: ``"one"`` — one two-channel board (the seed's Fig. 8: one I/O board for both sides);
``"two"`` — two one-channel boards, ``master`` and ``slave``, sharing one backend.

Fault injection (`FaultConfig`, per port) for tests and demos: garbage bursts and bit flips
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
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Literal

from drivers.base import Board, ChannelReading, DriveCommand, DriveMode, Fault, Side
from drivers.emulator_faults import FaultConfig, PortStats, flip_bit
from drivers.protocol.codec import Decoder, encode_frame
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

__all__ = ["Emulator", "FaultConfig", "PortStats"]

Layout = Literal["one", "two"]
DEFAULT_WATCHDOG_MS = 100
MIN_WATCHDOG_MS = 10
MAX_WATCHDOG_MS = 1000
MAX_RATE_HZ = 2000
KEEP_SENT = 4096  # telemetry frames remembered per port for tests
_BOARD_BITS = Fault.WATCHDOG | Fault.DRIVE_DISABLED
_WIRE_MASK = 0xFFFF & ~int(Fault.LINK)  # a board never reports LINK
_HOST_GONE_S = 1.0


class _Port:
    """One virtual board: a pty, its sides of the backend, its watchdog and its faults."""

    def __init__(self, emu: Emulator, name: str, sides: tuple[Side, ...], index: int) -> None:
        self.emu = emu
        self.name = name
        self.sides = sides
        self.board_id = f"{emu.board_id_prefix}-{name}"[:16]
        self.faults = FaultConfig()
        self.stats = PortStats()
        self.rng = random.Random(emu.seed * 1000 + index)
        self.master_fd = -1
        self.slave_fd = -1
        self.pts = ""
        self.decoder = Decoder()
        self.tx_seq = 0
        self.cmd_seq = 0
        self.rate_hz = emu.rate_hz
        self.watchdog_s = emu.watchdog_s
        self.streaming = False
        self.armed = False  # a Command has been received since power-up
        self.tripped = False
        self.last_cmd_s = 0.0
        self.drive: dict[Side, DriveCommand] = {s: DriveCommand.off() for s in sides}
        self.next_due_s = 0.0
        self.stalled_until_s = 0.0
        self.down_until_s = 0.0  # unplugged until then
        self.next_stall_s = math.inf
        self.next_disconnect_s = math.inf
        self.pending: list[Message] = []  # control messages held back by a stalled link
        self.tx_rest = b""  # tail of a frame the pty did not take at once
        self.blocked_since_s = math.inf
        self.sent: OrderedDict[int, Telemetry] = OrderedDict()

    # -- pty lifecycle ------------------------------------------------------------------
    def open_pty(self) -> None:
        self.master_fd, self.slave_fd = os.openpty()
        tty.setraw(self.slave_fd)  # no echo, no line editing: the slave is a raw byte pipe
        os.set_blocking(self.master_fd, False)
        self.pts = os.ttyname(self.slave_fd)
        self.decoder.reset()
        self.streaming = False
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
        if data and self.faults.rx_bitflip_p and self.rng.random() < self.faults.rx_bitflip_p:
            data = flip_bit(data, self.rng)
            self.stats.rx_bitflips += 1
        errors_before = self.decoder.stats.errors
        for frame in self.decoder.feed(data):
            self.stats.frames_rx += 1
            self.handle(frame.seq, frame.message, now_s)
        self.stats.rx_errors += self.decoder.stats.errors - errors_before

    def handle(self, seq: int, msg: Message, now_s: float) -> None:
        if isinstance(msg, Hello):
            self.streaming = True
            self.send(self.identity(), now_s)
        elif isinstance(msg, Command):
            if len(msg.channels) != len(self.sides):
                self.nack(msg, seq, NackReason.WRONG_CHANNEL_COUNT, now_s)
                return
            self.stats.commands_rx += 1
            self.streaming = True
            self.armed = True
            self.tripped = False
            self.last_cmd_s = now_s
            self.cmd_seq = seq
            for side, sp in zip(self.sides, msg.channels, strict=True):
                self.drive[side] = self.clip(side, DriveCommand(sp.mode, sp.value))
            self.emu.backend_command(self.drive)
        elif isinstance(msg, Heartbeat):
            self.streaming = True
            self.send(HeartbeatAck(msg.token, self.emu.board_time_us(now_s)), now_s)
        elif isinstance(msg, Config):
            ok = 1 <= msg.telemetry_rate_hz <= MAX_RATE_HZ and (
                MIN_WATCHDOG_MS <= msg.watchdog_ms <= MAX_WATCHDOG_MS
            )
            if ok:
                self.rate_hz = float(msg.telemetry_rate_hz)
                self.watchdog_s = msg.watchdog_ms / 1000.0
            self.send(ConfigAck(ok, round(self.rate_hz), round(self.watchdog_s * 1000.0)), now_s)
        else:  # a board-to-host message sent to the board
            self.nack(msg, seq, NackReason.UNKNOWN_TYPE, now_s)

    def nack(self, msg: Message, seq: int, reason: NackReason, now_s: float) -> None:
        self.stats.nacks += 1
        self.send(Nack(int(msg.TYPE), seq, reason), now_s)

    def clip(self, side: Side, cmd: DriveCommand) -> DriveCommand:
        """The firmware's own limit: setpoints beyond the declared maximum are clipped."""
        limits = self.emu.limits(side)
        bound = {
            DriveMode.OFF: 0.0,
            DriveMode.CURRENT: limits.max_current_a,
            DriveMode.VOLTAGE: limits.max_voltage_v,
            DriveMode.PWM: 1.0,
        }[cmd.mode]
        return DriveCommand(cmd.mode, min(bound, max(-bound, cmd.value)))

    def identity(self) -> Identity:
        limits = [(side, self.emu.limits(side)) for side in self.sides]
        channels = [
            ChannelInfo(s, lim.max_current_a, lim.max_voltage_v, lim.min_temp_c, lim.max_temp_c)
            for s, lim in limits
        ]
        return Identity(
            PROTOCOL_VERSION,
            self.board_id,
            "teletherm-emu 1",
            True,
            ALL_SENSORS,
            round(self.rate_hz),
            round(self.watchdog_s * 1000.0),
            tuple(channels),
        )

    # -- board -> host ------------------------------------------------------------------
    def watchdog(self, now_s: float) -> None:
        """Drive off and a FaultReport when no valid Command arrived within the watchdog time."""
        if self.armed and not self.tripped and now_s - self.last_cmd_s > self.watchdog_s:
            self.tripped = True
            self.stats.watchdog_trips += 1
            self.drive = {s: DriveCommand.off() for s in self.sides}
            self.emu.backend_command(self.drive)
            since_ms = round((now_s - self.last_cmd_s) * 1000.0)
            report = FaultReport(
                self.emu.board_time_us(now_s),
                BOARD_CHANNEL,
                int(Fault.WATCHDOG | Fault.DRIVE_DISABLED),
                int(Fault.WATCHDOG | Fault.DRIVE_DISABLED),
                since_ms,
            )
            self.send(report, now_s)

    def tick(self, now_s: float, readings: Mapping[Side, ChannelReading] | None) -> None:
        """Telemetry, when due (after the watchdog ran, so it reports the drive in force)."""
        if readings is None or not self.streaming or now_s < self.next_due_s:
            return
        period = 1.0 / self.rate_hz
        if now_s - self.next_due_s > 2.0 * period:
            self.stats.late_ticks += 1
        self.next_due_s = max(self.next_due_s + period, now_s - period)
        if not self.is_up(now_s):
            return
        self.send_telemetry(now_s, readings)

    def board_faults(self, side: Side) -> int:
        bits = Fault.NONE
        if self.tripped:
            bits |= Fault.WATCHDOG
        if self.tripped or not self.drive[side].enabled:
            bits |= Fault.DRIVE_DISABLED
        return int(bits)

    def send_telemetry(self, now_s: float, readings: Mapping[Side, ChannelReading]) -> None:
        channels = []
        for side in self.sides:
            r = readings[side]
            faults = (int(r.faults) | self.board_faults(side)) & _WIRE_MASK
            values = (r.face_temp_c, r.plate_temp_c, r.flux_w, r.current_a, r.voltage_v)
            # rounded as the wire carries them, so `sent` holds exactly what arrives
            face, plate, flux, cur, volt = (f32(v) for v in values)
            channels.append(TelemetryChannel(face, plate, flux, cur, volt, faults, r.contact))
        msg = Telemetry(self.emu.board_time_us(now_s), self.cmd_seq, tuple(channels))
        seq = self.tx_seq
        self.tx_seq = (self.tx_seq + 1) & 0xFFFF
        wire = encode_frame(msg, seq)
        self.sent[seq] = msg
        if len(self.sent) > KEEP_SENT:
            self.sent.popitem(last=False)
        self.stats.telemetry_tx += 1
        f, rng = self.faults, self.rng
        if f.drop_p and rng.random() < f.drop_p:
            self.stats.dropped += 1
            return
        if f.bitflip_p and rng.random() < f.bitflip_p:
            wire = flip_bit(wire, rng)
            self.stats.bitflips += 1
        if f.garbage_p and rng.random() < f.garbage_p:
            burst = bytes([rng.randrange(1, 256)]) + rng.randbytes(rng.randrange(16))
            wire = burst + wire
            self.stats.garbage_bursts += 1
        self.write(wire, now_s, telemetry=True)

    def send(self, msg: Message, now_s: float) -> None:
        """A control message (never subject to injected faults; held back while stalled)."""
        if not self.is_up(now_s):
            if self.master_fd >= 0:
                self.pending.append(msg)
            return
        wire = encode_frame(msg, self.tx_seq)
        self.tx_seq = (self.tx_seq + 1) & 0xFFFF
        self.write(wire, now_s)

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
            self.streaming = False  # nobody reads: stop until the host speaks again

    def flush_pending(self, now_s: float) -> None:
        pending, self.pending = self.pending, []
        for msg in pending:
            self.send(msg, now_s)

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
            port = self._targets(name)[0]
            return port.rate_hz, port.watchdog_s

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
            return replace(self._ports[name].stats)

    def sent_telemetry(self, name: str) -> dict[int, Telemetry]:
        """The last telemetry frames built for port `name`, by sequence number (pre-fault)."""
        with self._lock:
            return dict(self._ports[name].sent)

    def drive(self, name: str) -> dict[Side, DriveCommand]:
        """The drive the virtual board is applying now (off after a watchdog trip)."""
        with self._lock:
            return dict(self._ports[name].drive)

    # -- internals ----------------------------------------------------------------------
    def _targets(self, name: str | None) -> list[_Port]:
        if name is None:
            return list(self._ports.values())
        if name not in self._ports:
            raise KeyError(f"no board {name!r}; boards are {', '.join(self._ports)}")
        return [self._ports[name]]

    def _now(self) -> float:
        return self.clock() - self._t0

    def board_time_us(self, now_s: float) -> int:
        return int(now_s * 1e6) & 0xFFFFFFFF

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
            due = min(p.next_due_s if p.streaming else now + 0.01 for p in ports)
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
                if any(p.streaming and now >= p.next_due_s for p in ports):
                    readings = self._board.read(now)
                for port in ports:
                    port.tick(now, readings)
