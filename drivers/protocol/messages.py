"""The messages of the board protocol and their bodies on the wire (docs/protocol.md).

Every multi-byte field is little-endian; every physical value is an IEEE-754 float32 in SI
units (degrees Celsius, watts, amperes, volts), so a message holds only values a float32 can
represent. `pack()` gives a message's body; `unpack(body)` parses one and raises
`MessageError` (never anything else) when the body is not exactly what the type prescribes:
wrong length, reserved bits set, an unknown enum value, a non-finite command or limit.

Host -> board: Hello, Command, Heartbeat, Config.
Board -> host: Telemetry, Identity, FaultReport, Nack, HeartbeatAck, ConfigAck.
Channel order in Command and Telemetry is the order the board declared in its Identity.

Pure data; imports only `drivers.base` enums.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import ClassVar

from drivers.base import DriveMode, Side

PROTOCOL_VERSION = 1
MAX_CHANNELS = 2
BOARD_ID_SIZE = 16
FIRMWARE_SIZE = 16
BOARD_CHANNEL = 0xFF  # FaultReport.channel for a fault of the whole board


class MessageError(ValueError):
    """A message body that does not match its type's layout."""


class MsgType(IntEnum):
    """The first byte of every frame."""

    HELLO = 0x01
    COMMAND = 0x10
    HEARTBEAT = 0x11
    CONFIG = 0x12
    TELEMETRY = 0x80
    IDENTITY = 0x81
    FAULT_REPORT = 0x83
    NACK = 0x84
    HEARTBEAT_ACK = 0x91
    CONFIG_ACK = 0x92


class NackReason(IntEnum):
    """Why a board refused a host frame (the frame itself passed its CRC)."""

    UNKNOWN_TYPE = 1
    BAD_LENGTH = 2
    BAD_VALUE = 3
    UNSUPPORTED_VERSION = 4
    WRONG_CHANNEL_COUNT = 5


class Sensor(IntEnum):
    """Bit numbers of Identity.sensors."""

    FACE_TEMP = 0
    PLATE_TEMP = 1
    FLUX = 2
    CURRENT = 3
    VOLTAGE = 4
    CONTACT = 5


SENSOR_NAMES: dict[Sensor, str] = {
    Sensor.FACE_TEMP: "face_temp",
    Sensor.PLATE_TEMP: "plate_temp",
    Sensor.FLUX: "flux",
    Sensor.CURRENT: "current",
    Sensor.VOLTAGE: "voltage",
    Sensor.CONTACT: "contact",
}
ALL_SENSORS = (1 << len(Sensor)) - 1
SIDE_CODES: dict[Side, int] = {Side.MASTER: 0, Side.SLAVE: 1}
CODE_SIDES: dict[int, Side] = {v: k for k, v in SIDE_CODES.items()}


def f32(value: float) -> float:
    """`value` rounded to the nearest float32: exactly what the wire will carry (a finite value
    beyond float32's range becomes +-inf, as a C cast does)."""
    try:
        return float(_F32.unpack(_F32.pack(value))[0])
    except OverflowError:
        return math.copysign(math.inf, value)


_F32 = struct.Struct("<f")


def _unpack(fmt: str, body: bytes) -> tuple[int | float, ...]:
    if len(body) != struct.calcsize(fmt):
        raise MessageError(f"body is {len(body)} bytes, expected {struct.calcsize(fmt)}")
    return struct.unpack(fmt, body)


def _text(raw: bytes, what: str) -> str:
    text = raw.rstrip(b"\0")
    if any(b < 0x20 or b > 0x7E for b in text):
        raise MessageError(f"{what} is not printable ASCII")
    return text.decode("ascii")


def _pack_text(text: str, size: int, what: str) -> bytes:
    raw = text.encode("ascii")
    if len(raw) > size or any(b < 0x20 or b > 0x7E for b in raw) or text != text.rstrip("\0"):
        raise MessageError(f"{what} must be <= {size} printable ASCII characters")
    return raw.ljust(size, b"\0")


def _channel_count(n: int, what: str) -> None:
    if not 1 <= n <= MAX_CHANNELS:
        raise MessageError(f"{what} has {n} channels, expected 1..{MAX_CHANNELS}")


# ---------------------------------------------------------------- host -> board


@dataclass(frozen=True, slots=True)
class Hello:
    """Ask the board to identify itself (answer: Identity). Body: u8 protocol version."""

    TYPE: ClassVar[MsgType] = MsgType.HELLO
    protocol_version: int = PROTOCOL_VERSION

    def pack(self) -> bytes:
        return struct.pack("<B", self.protocol_version)

    @classmethod
    def unpack(cls, body: bytes) -> Hello:
        (version,) = _unpack("<B", body)
        return cls(int(version))


@dataclass(frozen=True, slots=True)
class Setpoint:
    """One channel's drive setpoint: mode (DriveMode) and value (A, V or duty in [-1, 1])."""

    mode: DriveMode
    value: float = 0.0


_SETPOINT = struct.Struct("<Bf")


@dataclass(frozen=True, slots=True)
class Command:
    """Drive setpoints for every channel of the board, in Identity order.

    Body: per channel u8 mode, f32 value. The only message that feeds the board's watchdog.
    """

    TYPE: ClassVar[MsgType] = MsgType.COMMAND
    channels: tuple[Setpoint, ...]

    def pack(self) -> bytes:
        _channel_count(len(self.channels), "Command")
        out = bytearray()
        for sp in self.channels:
            if not math.isfinite(sp.value):
                raise MessageError("a command value must be finite")
            out += _SETPOINT.pack(int(sp.mode), sp.value)
        return bytes(out)

    @classmethod
    def unpack(cls, body: bytes) -> Command:
        n, rest = divmod(len(body), _SETPOINT.size)
        if rest:
            raise MessageError(f"Command body of {len(body)} bytes is not whole channels")
        _channel_count(n, "Command")
        channels = []
        for mode, value in _SETPOINT.iter_unpack(body):
            if mode not in DriveMode._value2member_map_:
                raise MessageError(f"unknown drive mode {mode}")
            if not math.isfinite(value):
                raise MessageError("non-finite command value")
            channels.append(Setpoint(DriveMode(mode), float(value)))
        return cls(tuple(channels))


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """Link check; the board answers HeartbeatAck at once. Body: u32 token. Never feeds the
    watchdog (a host whose control loop died must not keep the drive on by pinging)."""

    TYPE: ClassVar[MsgType] = MsgType.HEARTBEAT
    token: int

    def pack(self) -> bytes:
        return struct.pack("<I", self.token)

    @classmethod
    def unpack(cls, body: bytes) -> Heartbeat:
        (token,) = _unpack("<I", body)
        return cls(int(token))


@dataclass(frozen=True, slots=True)
class Config:
    """Set the telemetry rate (Hz) and the watchdog time (ms). Body: u16 rate, u16 watchdog."""

    TYPE: ClassVar[MsgType] = MsgType.CONFIG
    telemetry_rate_hz: int
    watchdog_ms: int

    def pack(self) -> bytes:
        return struct.pack("<HH", self.telemetry_rate_hz, self.watchdog_ms)

    @classmethod
    def unpack(cls, body: bytes) -> Config:
        rate, watchdog = _unpack("<HH", body)
        return cls(int(rate), int(watchdog))


# ---------------------------------------------------------------- board -> host


@dataclass(frozen=True, slots=True)
class TelemetryChannel:
    """One channel's sample (see drivers.base.ChannelReading for the sign conventions)."""

    face_temp_c: float
    plate_temp_c: float
    flux_w: float
    current_a: float
    voltage_v: float
    faults: int  # drivers.base.Fault bits (u16)
    contact: bool


_TELEMETRY_HEAD = struct.Struct("<IH")
_TELEMETRY_CHANNEL = struct.Struct("<fffffHB")


@dataclass(frozen=True, slots=True)
class Telemetry:
    """A sample of every channel. Body: u32 board time (us, wraps), u16 seq of the last valid
    Command applied, then per channel 5 x f32, u16 faults, u8 flags (bit 0 contact)."""

    TYPE: ClassVar[MsgType] = MsgType.TELEMETRY
    board_time_us: int
    cmd_seq: int
    channels: tuple[TelemetryChannel, ...]

    def pack(self) -> bytes:
        _channel_count(len(self.channels), "Telemetry")
        out = bytearray(_TELEMETRY_HEAD.pack(self.board_time_us, self.cmd_seq))
        for ch in self.channels:
            out += _TELEMETRY_CHANNEL.pack(
                ch.face_temp_c,
                ch.plate_temp_c,
                ch.flux_w,
                ch.current_a,
                ch.voltage_v,
                ch.faults,
                1 if ch.contact else 0,
            )
        return bytes(out)

    @classmethod
    def unpack(cls, body: bytes) -> Telemetry:
        n, rest = divmod(len(body) - _TELEMETRY_HEAD.size, _TELEMETRY_CHANNEL.size)
        if rest or len(body) < _TELEMETRY_HEAD.size:
            raise MessageError(f"Telemetry body of {len(body)} bytes is not whole channels")
        _channel_count(n, "Telemetry")
        time_us, cmd_seq = _TELEMETRY_HEAD.unpack_from(body)
        channels = []
        for face, plate, flux, cur, volt, faults, flags in _TELEMETRY_CHANNEL.iter_unpack(
            body[_TELEMETRY_HEAD.size :]
        ):
            if flags & ~1:
                raise MessageError(f"reserved telemetry flag bits set: {flags:#04x}")
            channels.append(TelemetryChannel(face, plate, flux, cur, volt, faults, bool(flags)))
        return cls(time_us, cmd_seq, tuple(channels))


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    """A channel's side and hardware limits, as declared in the Identity."""

    side: Side
    max_current_a: float
    max_voltage_v: float
    min_temp_c: float
    max_temp_c: float


_IDENTITY_HEAD = struct.Struct(f"<B{BOARD_ID_SIZE}s{FIRMWARE_SIZE}sBBHHB")
_CHANNEL_INFO = struct.Struct("<Bffff")


@dataclass(frozen=True, slots=True)
class Identity:
    """The board's answer to Hello. Body: u8 protocol version, 16 s board id, 16 s firmware
    (printable ASCII, NUL-padded), u8 flags (bit 0 simulated), u8 sensor bits (Sensor),
    u16 telemetry rate Hz, u16 watchdog ms, u8 channel count, then per channel u8 side
    (0 master, 1 slave), f32 max current A, f32 max voltage V, f32 min temp C, f32 max temp C."""

    TYPE: ClassVar[MsgType] = MsgType.IDENTITY
    protocol_version: int
    board_id: str
    firmware: str
    simulated: bool
    sensors: int
    telemetry_rate_hz: int
    watchdog_ms: int
    channels: tuple[ChannelInfo, ...]

    def pack(self) -> bytes:
        _channel_count(len(self.channels), "Identity")
        out = bytearray(
            _IDENTITY_HEAD.pack(
                self.protocol_version,
                _pack_text(self.board_id, BOARD_ID_SIZE, "board_id"),
                _pack_text(self.firmware, FIRMWARE_SIZE, "firmware"),
                1 if self.simulated else 0,
                self.sensors,
                self.telemetry_rate_hz,
                self.watchdog_ms,
                len(self.channels),
            )
        )
        for ch in self.channels:
            limits = (ch.max_current_a, ch.max_voltage_v, ch.min_temp_c, ch.max_temp_c)
            if not all(math.isfinite(v) for v in limits):
                raise MessageError("channel limits must be finite")
            out += _CHANNEL_INFO.pack(SIDE_CODES[ch.side], *limits)
        return bytes(out)

    @classmethod
    def unpack(cls, body: bytes) -> Identity:
        if len(body) < _IDENTITY_HEAD.size:
            raise MessageError(f"Identity body of {len(body)} bytes is too short")
        version, raw_id, raw_fw, flags, sensors, rate, watchdog, n = _IDENTITY_HEAD.unpack_from(
            body
        )
        _channel_count(n, "Identity")
        if len(body) != _IDENTITY_HEAD.size + n * _CHANNEL_INFO.size:
            raise MessageError(f"Identity body of {len(body)} bytes does not hold {n} channels")
        if flags & ~1 or sensors & ~ALL_SENSORS:
            raise MessageError("reserved Identity bits set")
        channels = []
        for side, *limits in _CHANNEL_INFO.iter_unpack(body[_IDENTITY_HEAD.size :]):
            if side not in CODE_SIDES or not all(math.isfinite(v) for v in limits):
                raise MessageError("bad channel side or non-finite limit")
            channels.append(ChannelInfo(CODE_SIDES[side], *limits))
        if len({ch.side for ch in channels}) != n:
            raise MessageError("a side is declared twice")
        return cls(
            version,
            _text(raw_id, "board_id"),
            _text(raw_fw, "firmware"),
            bool(flags),
            sensors,
            rate,
            watchdog,
            tuple(channels),
        )


@dataclass(frozen=True, slots=True)
class FaultReport:
    """Sent once when a fault is raised. Body: u32 board time us, u8 channel index
    (0xFF = the whole board), u16 bits just raised, u16 bits now active, u32 detail
    (for WATCHDOG: ms since the last valid Command)."""

    TYPE: ClassVar[MsgType] = MsgType.FAULT_REPORT
    board_time_us: int
    channel: int
    raised: int
    active: int
    detail: int = 0

    def pack(self) -> bytes:
        return struct.pack(
            "<IBHHI", self.board_time_us, self.channel, self.raised, self.active, self.detail
        )

    @classmethod
    def unpack(cls, body: bytes) -> FaultReport:
        time_us, channel, raised, active, detail = _unpack("<IBHHI", body)
        if channel != BOARD_CHANNEL and channel >= MAX_CHANNELS:
            raise MessageError(f"fault report for channel {channel}")
        return cls(int(time_us), int(channel), int(raised), int(active), int(detail))


@dataclass(frozen=True, slots=True)
class Nack:
    """The board refused a host frame that passed its CRC. Body: u8 type, u16 seq, u8 reason."""

    TYPE: ClassVar[MsgType] = MsgType.NACK
    rejected_type: int
    rejected_seq: int
    reason: NackReason

    def pack(self) -> bytes:
        return struct.pack("<BHB", self.rejected_type, self.rejected_seq, int(self.reason))

    @classmethod
    def unpack(cls, body: bytes) -> Nack:
        rtype, rseq, reason = _unpack("<BHB", body)
        if reason not in NackReason._value2member_map_:
            raise MessageError(f"unknown NACK reason {reason}")
        return cls(int(rtype), int(rseq), NackReason(int(reason)))


@dataclass(frozen=True, slots=True)
class HeartbeatAck:
    """Answer to Heartbeat, sent at once. Body: u32 token (echoed), u32 board time us."""

    TYPE: ClassVar[MsgType] = MsgType.HEARTBEAT_ACK
    token: int
    board_time_us: int

    def pack(self) -> bytes:
        return struct.pack("<II", self.token, self.board_time_us)

    @classmethod
    def unpack(cls, body: bytes) -> HeartbeatAck:
        token, time_us = _unpack("<II", body)
        return cls(int(token), int(time_us))


@dataclass(frozen=True, slots=True)
class ConfigAck:
    """Answer to Config. Body: u8 accepted (0/1), u16 rate Hz and u16 watchdog ms in force."""

    TYPE: ClassVar[MsgType] = MsgType.CONFIG_ACK
    accepted: bool
    telemetry_rate_hz: int
    watchdog_ms: int

    def pack(self) -> bytes:
        return struct.pack(
            "<BHH", 1 if self.accepted else 0, self.telemetry_rate_hz, self.watchdog_ms
        )

    @classmethod
    def unpack(cls, body: bytes) -> ConfigAck:
        accepted, rate, watchdog = _unpack("<BHH", body)
        if accepted > 1:
            raise MessageError("ConfigAck.accepted must be 0 or 1")
        return cls(bool(accepted), int(rate), int(watchdog))


Message = (
    Hello
    | Command
    | Heartbeat
    | Config
    | Telemetry
    | Identity
    | FaultReport
    | Nack
    | HeartbeatAck
    | ConfigAck
)
MESSAGE_TYPES: dict[MsgType, type[Message]] = {
    cls.TYPE: cls
    for cls in (
        Hello,
        Command,
        Heartbeat,
        Config,
        Telemetry,
        Identity,
        FaultReport,
        Nack,
        HeartbeatAck,
        ConfigAck,
    )
}
