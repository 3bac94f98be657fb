"""The board interface: what the control loop sees of a Peltier channel, real or simulated.

A *board* carries one or two *channels* (sides): the seed's Fig. 8 has one I/O board for
both the master display and the slave robot finger; two separate one-channel boards must
work too. The loop never sees a serial port, only this interface (STYLE principle 2):

    board.connect()                      # handshake; raises BoardError if the board is absent
    readings = board.read(now_s)         # latest reading per side, never blocks
    board.command({Side.MASTER: DriveCommand.current(0.4)})   # never blocks
    board.safe_off()                     # drive off on every channel, idempotent, never raises
    board.close()

Sign conventions (seed eqs. 8 and 11): a master reading's `flux_w` is heat flowing from the
operator's finger into the display; a slave reading's `flux_w` is heat flowing from the robot
finger into the touched object. Temperatures in degrees Celsius, time in seconds, SI otherwise.

This module imports nothing from `server` (the dependency rule in pyproject's import-linter).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag, StrEnum
from typing import Protocol, runtime_checkable


class Side(StrEnum):
    """Which half of the teleoperator a channel drives."""

    MASTER = "master"  # thermal display under the operator's fingertip
    SLAVE = "slave"  # robot finger touching the object


class DriveMode(IntEnum):
    """How a drive command's `value` is interpreted (the wire encodes these numbers)."""

    OFF = 0
    CURRENT = 1  # value in A; positive current cools the contact face (pumps heat to the sink)
    VOLTAGE = 2  # value in V, same polarity as CURRENT
    PWM = 3  # value is a duty cycle in [-1, 1], same polarity


class Fault(IntFlag):
    """Status/fault bits a board reports with each reading (wire: a u16)."""

    NONE = 0
    WATCHDOG = 1 << 0  # no valid command within the board's watchdog time: drive is off
    OVERTEMP = 1 << 1  # board-side temperature limit tripped
    OVERCURRENT = 1 << 2
    SENSOR = 1 << 3  # thermocouple open / flux sensor out of range
    SUPPLY = 1 << 4  # drive supply under/over voltage
    DRIVE_DISABLED = 1 << 5  # drive is off (by command, watchdog or fault)
    CONFIG = 1 << 6  # rejected configuration
    LINK = 1 << 7  # host-side: link lost or reading stale (set by the driver, never by the board)


@dataclass(frozen=True, slots=True)
class ChannelReading:
    """One telemetry sample of one side.

    `face_temp_c` is the sensed contact-face temperature (display surface on the master,
    robot fingertip on the slave); `plate_temp_c` the Peltier's heat-sink-side plate.
    `board_time_s` is the board's own clock; `received_s` the host's monotonic clock when
    the sample arrived. `stale` is set by the driver when no fresh sample has arrived within
    its staleness limit: a stale reading must never be used to drive (the supervisor trips).
    """

    side: Side
    board_time_s: float
    face_temp_c: float
    plate_temp_c: float
    flux_w: float
    current_a: float
    voltage_v: float
    contact: bool
    faults: Fault = Fault.NONE
    received_s: float = 0.0
    stale: bool = False
    seq: int = 0

    @property
    def finite(self) -> bool:
        """True when every physical field is a finite number."""
        return all(
            math.isfinite(v)
            for v in (self.face_temp_c, self.plate_temp_c, self.flux_w, self.current_a)
        )


@dataclass(frozen=True, slots=True)
class DriveCommand:
    """A drive setpoint for one side. Build with the class methods, not by hand."""

    mode: DriveMode
    value: float = 0.0

    @classmethod
    def off(cls) -> DriveCommand:
        return cls(DriveMode.OFF, 0.0)

    @classmethod
    def current(cls, current_a: float) -> DriveCommand:
        return cls(DriveMode.CURRENT, float(current_a))

    @classmethod
    def voltage(cls, voltage_v: float) -> DriveCommand:
        return cls(DriveMode.VOLTAGE, float(voltage_v))

    @property
    def enabled(self) -> bool:
        return self.mode is not DriveMode.OFF


@dataclass(frozen=True, slots=True)
class ChannelLimits:
    """Hardware limits a board declares for one channel in its handshake."""

    max_current_a: float
    max_voltage_v: float
    min_temp_c: float
    max_temp_c: float


@dataclass(frozen=True, slots=True)
class BoardInfo:
    """What a board says about itself in the handshake."""

    board_id: str
    protocol_version: int
    sides: tuple[Side, ...]
    limits: Mapping[Side, ChannelLimits]
    sensors: tuple[str, ...] = ("face_temp", "plate_temp", "flux", "current", "voltage", "contact")
    firmware: str = ""
    simulated: bool = False


@dataclass(slots=True)
class LinkStats:
    """Counters a board link keeps for the health endpoint. All counts since connect."""

    connected: bool = False
    frames_rx: int = 0
    frames_tx: int = 0
    crc_errors: int = 0
    decode_errors: int = 0
    lost_frames: int = 0  # gaps in the board's sequence numbers
    resyncs: int = 0  # delimiter hunts after garbage
    reconnects: int = 0
    stale_reads: int = 0
    rtt_p50_s: float = math.nan
    rtt_p99_s: float = math.nan
    last_seen_age_s: float = math.inf
    extra: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = {
            name: getattr(self, name) for name in self.__slots__ if name != "extra"
        }
        out.update(self.extra)
        return out


class BoardError(Exception):
    """Root of the drivers' exception tree: a board could not be reached or misbehaved."""


class BoardNotConnected(BoardError):
    """An operation needed a connected board."""


@runtime_checkable
class Board(Protocol):
    """A Peltier board carrying one or two sides. Implementations: SimBoard, SerialBoard."""

    @property
    def info(self) -> BoardInfo: ...

    def connect(self) -> None:
        """Open the link and handshake. Raises BoardError when the board does not answer."""

    def read(self, now_s: float) -> Mapping[Side, ChannelReading]:
        """Latest reading of each side this board carries, at host time `now_s` (monotonic).

        Never blocks. A simulated board advances its physics to `now_s` here.
        """
        ...

    def command(self, commands: Mapping[Side, DriveCommand]) -> None:
        """Send drive setpoints for some or all of this board's sides. Never blocks."""

    def safe_off(self) -> None:
        """Drive off on every side. Idempotent; must not raise (called from `finally`)."""

    def close(self) -> None:
        """Drive off, then release the link. Idempotent."""

    def stats(self) -> LinkStats: ...
