"""The checker's end of the wire: raw frames to and from a board, each stamped on arrival.

Unlike `SerialBoard` the probe hides nothing: it sends exactly the bytes a check asks for
(malformed ones included), with sequence numbers of its choice, and keeps every frame the
board sent, with the host's arrival time and the decoder's counts of bad chunks. Any pyserial
URL works; on a port with a file descriptor (a tty, a pty) it selects on it.
"""

from __future__ import annotations

import contextlib
import os
import select
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import serial

from drivers.protocol.codec import Decoder, Frame, encode_frame
from drivers.protocol.messages import Hello, Identity, Message, Telemetry


@dataclass(frozen=True, slots=True)
class Arrival:
    """One frame from the board and the host's monotonic time when its bytes arrived, s."""

    frame: Frame
    host_s: float

    @property
    def message(self) -> Message:
        return self.frame.message

    @property
    def seq(self) -> int:
        return self.frame.seq


class ProbeError(Exception):
    """The port could not be opened or failed under the checker."""


class BoardProbe:
    """One board's port. `log` holds every frame received since the last `clear()`;
    `history` every frame since the port was opened (for the sequence-number check)."""

    def __init__(self, url: str, *, baudrate: int = 921_600) -> None:
        self.url = url
        self.baudrate = baudrate
        self.port: Any = None
        self.fd: int | None = None
        self.decoder = Decoder()
        self.log: list[Arrival] = []
        self.history: list[Arrival] = []
        self.seq = 0
        self._synced = False

    # -- the port -----------------------------------------------------------------------
    def open(self) -> None:
        try:
            port = serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=0.01)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise ProbeError(f"cannot open {self.url}: {exc}") from exc
        with contextlib.suppress(Exception):
            port.reset_input_buffer()
        try:
            self.fd = port.fileno()
        except Exception:
            self.fd = None
        self.port = port
        self.decoder.reset()
        self._synced = False  # the first bytes may be the tail of a frame: skip to a 0x00

    def close(self) -> None:
        port, self.port, self.fd = self.port, None, None
        if port is not None:
            with contextlib.suppress(Exception):
                port.close()

    # -- sending ------------------------------------------------------------------------
    def send(self, msg: Message, *, seq: int | None = None, flush: bool = False) -> int:
        """Encode and send one message; returns its sequence number."""
        used = self.seq if seq is None else seq
        self.seq = (used + 1) & 0xFFFF
        self.write((b"\x00" if flush else b"") + encode_frame(msg, used))
        return used

    def write(self, data: bytes) -> None:
        if self.port is None:
            raise ProbeError(f"{self.url} is not open")
        try:
            if self.fd is not None:
                view = memoryview(data)
                while view:
                    _, ready, _ = select.select([], [self.fd], [], 1.0)
                    if not ready:
                        raise ProbeError(f"{self.url}: the board does not take bytes")
                    view = view[os.write(self.fd, view) :]
            else:
                self.port.write(data)
        except (OSError, serial.SerialException) as exc:
            raise ProbeError(f"{self.url}: write failed: {exc}") from exc

    # -- receiving ----------------------------------------------------------------------
    def pump(self, timeout_s: float) -> list[Arrival]:
        """Receive what arrives within `timeout_s` (returns after the first burst)."""
        if self.port is None:
            raise ProbeError(f"{self.url} is not open")
        try:
            if self.fd is not None:
                ready, _, _ = select.select([self.fd], [], [], timeout_s)
                data = os.read(self.fd, 65536) if ready else b""
                if ready and not data:
                    raise ProbeError(f"{self.url}: the device hung up")
            else:
                self.port.timeout = timeout_s
                data = self.port.read(max(1, self.port.in_waiting))
                data += self.port.read(self.port.in_waiting)
        except (OSError, serial.SerialException) as exc:
            raise ProbeError(f"{self.url}: read failed: {exc}") from exc
        now = time.monotonic()
        if data and not self._synced:
            cut = data.find(0)
            if cut < 0:
                return []
            data, self._synced = data[cut + 1 :], True
        new = [Arrival(f, now) for f in self.decoder.feed(data)]
        self.log += new
        self.history += new
        return new

    def listen(self, duration_s: float) -> list[Arrival]:
        """Everything that arrives within `duration_s`."""
        out: list[Arrival] = []
        deadline = time.monotonic() + duration_s
        while (left := deadline - time.monotonic()) > 0:
            out += self.pump(min(left, 0.02))
        return out

    def wait(self, predicate: Callable[[Arrival], bool], timeout_s: float) -> Arrival | None:
        """The first frame from now on that satisfies `predicate`, or None after `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            for arrival in self.pump(min(left, 0.02)):
                if predicate(arrival):
                    return arrival
        return None

    def hello(self, timeout_s: float = 1.0) -> Identity | None:
        """The handshake as a host does it: 00 + Hello every 100 ms until Identity."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            self.send(Hello(), flush=True)
            got = self.wait(lambda a: isinstance(a.message, Identity), min(left, 0.1))
            if got is not None:
                assert isinstance(got.message, Identity)
                return got.message
        return None

    def clear(self) -> None:
        self.log = []

    def telemetry(self, arrivals: list[Arrival] | None = None) -> list[tuple[int, Telemetry]]:
        """(seq, message) of the telemetry among `arrivals` (default: the log)."""
        out = []
        for a in self.log if arrivals is None else arrivals:
            if isinstance(a.message, Telemetry):
                out.append((a.seq, a.message))
        return out
