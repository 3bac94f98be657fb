"""The peer's signals, from the server process into the control process: one datagram each.

The link lives on the server's event loop (websockets); the loop that uses the signals runs in
the control process (docs/architecture.md). Between them: one AF_UNIX datagram socket in the
abstract namespace (Linux; no file to clean up), bound by the control process's remote board
(server/remote/board.py) and written, without blocking, by the server. A datagram is one fixed
struct (`FORMAT`), so the loop's side decodes it in ~1 us and never parses JSON in a tick.

A full socket drops the datagram (counted): the loop holds the last signal, and a link that
cannot keep up goes stale and trips — the rendering degrades, never the safety.

Fields: the sample's time on the *local* monotonic clock (the peer's t_s mapped with the clock
offset, plus the local loop's t0), face and plate temperature (C), flux (W), current (A),
voltage (V), contact (0/1), fault bits, the peer's sequence number.
"""

from __future__ import annotations

import socket
import struct
from dataclasses import dataclass

#: time_mono_s, temp_c, plate_c, flux_w, current_a, voltage_v, contact, faults, seq
FORMAT = struct.Struct("<6dBHQ")
#: A coupling half's model estimate (server/control/remote.py `RemoteSignals` extras), both ways
#: between a control process and its server: time_mono_s, object_temp_c, effusivity (NaN: none),
#: exergy_in_j. A different size from `FORMAT`, so one socket carries both.
ESTIMATE = struct.Struct("<4d")


@dataclass(frozen=True, slots=True)
class Estimate:
    """The extras of `RemoteSignals`: the slave's object model (model-mediated) and the
    sender's cumulative exergy (the passivity guard). NaN for a value that is not there."""

    time_mono_s: float
    object_temp_c: float
    effusivity: float
    exergy_in_j: float

    def pack(self) -> bytes:
        return ESTIMATE.pack(
            self.time_mono_s, self.object_temp_c, self.effusivity, self.exergy_in_j
        )

    @classmethod
    def unpack(cls, data: bytes) -> Estimate:
        return cls(*ESTIMATE.unpack(data))


@dataclass(frozen=True, slots=True)
class FeedSample:
    time_mono_s: float
    temp_c: float
    plate_c: float
    flux_w: float
    current_a: float
    voltage_v: float
    contact: bool
    faults: int
    seq: int

    def pack(self) -> bytes:
        return FORMAT.pack(
            self.time_mono_s,
            self.temp_c,
            self.plate_c,
            self.flux_w,
            self.current_a,
            self.voltage_v,
            1 if self.contact else 0,
            self.faults & 0xFFFF,
            self.seq,
        )

    @classmethod
    def unpack(cls, data: bytes) -> FeedSample:
        t, temp, plate, flux, cur, volt, contact, faults, seq = FORMAT.unpack(data)
        return cls(t, temp, plate, flux, cur, volt, bool(contact), faults, seq)


def address(name: str) -> str:
    """The abstract-namespace address of a feed called `name` (a leading NUL: no file). The
    control process binds `name` (into the loop); the server binds `name + OUT` (out of it)."""
    return "\0teletherm-feed-" + name


#: The suffix of the feed out of the control process (its coupling half's estimates).
OUT = "-out"


#: A JSON event out of the control process (the simulated object touched, with its properties):
#: a datagram starting with "{", padded to at least this many bytes so that its size is never
#: one of the structs'.
JSON_MIN_BYTES = 64


def json_datagram(event: dict[str, object]) -> bytes:
    import orjson

    data = orjson.dumps(event)
    return data + b" " * max(0, JSON_MIN_BYTES - len(data))


class FeedSender:
    """The server's end: send a sample without ever blocking (False when dropped)."""

    def __init__(self, name: str) -> None:
        self.addr = address(name)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sent = 0
        self.dropped = 0

    def send(self, sample: FeedSample | Estimate | bytes) -> bool:
        data = sample if isinstance(sample, bytes) else sample.pack()
        try:
            self.sock.sendto(data, self.addr)
        except (BlockingIOError, ConnectionRefusedError, FileNotFoundError, OSError):
            self.dropped += 1  # full, or the control process has not bound it (yet / any more)
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        self.sock.close()


class FeedReceiver:
    """The control process's end: bound at start, drained without blocking once per tick."""

    def __init__(self, name: str) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(address(name))
        self.sock.setblocking(False)
        self.bad = 0
        self.estimate: Estimate | None = None  # the latest one drained
        self.events: list[dict[str, object]] = []  # JSON events drained, oldest first

    def drain(self) -> list[FeedSample]:
        """The samples waiting, oldest first (an estimate is kept in `estimate`)."""
        out: list[FeedSample] = []
        while True:
            try:
                data = self.sock.recv(256)
            except (BlockingIOError, InterruptedError):
                return out
            if len(data) == FORMAT.size:
                out.append(FeedSample.unpack(data))
            elif len(data) == ESTIMATE.size:
                self.estimate = Estimate.unpack(data)
            elif data[:1] == b"{" and len(data) >= JSON_MIN_BYTES:
                import orjson

                try:
                    self.events.append(orjson.loads(data))
                except orjson.JSONDecodeError:
                    self.bad += 1
            else:
                self.bad += 1

    def close(self) -> None:
        self.sock.close()
