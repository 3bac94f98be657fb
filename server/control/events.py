"""What the safety supervisor reports: its state, the causes of a trip, and the event of each trip.

Every trip, e-stop and reset is a `SafetyEvent` with the time (the loop's `now_s`, seconds), the
cause, the side and the values that triggered it, so the recorder, the websocket and the log can
say exactly what happened (STYLE principle 8: the loop publishes, everyone else subscribes).
`as_dict()` gives JSON-ready keys that do not collide with the runtime's event envelope
(`event`, `t_s`).

Pure module: imports only the standard library.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum


class SafetyState(StrEnum):
    """The supervisor's state. Anything but OK is latched until `reset()`."""

    OK = "ok"
    TRIPPED = "tripped"  # a fault latched: both sides in the safe state
    ESTOP = "estop"  # latched emergency stop: both drives off


class SafeAction(StrEnum):
    """What the safe state does with the drives (the most severe latched cause wins)."""

    NONE = "none"  # normal operation: commands pass, limited
    NEUTRAL = "neutral"  # slave off; display returns gently to neutral (sensor still trusted)
    OFF = "off"  # both drives off (data cannot be trusted, or e-stop)


class Cause(StrEnum):
    """Why the supervisor tripped."""

    SENSOR_MISSING = "sensor_missing"
    SENSOR_NAN = "sensor_nan"
    SENSOR_RANGE = "sensor_range"
    SENSOR_FROZEN = "sensor_frozen"
    SENSOR_STALE = "sensor_stale"
    BOARD_FAULT = "board_fault"
    OVER_CURRENT = "over_current"
    OVER_VOLTAGE = "over_voltage"
    BAD_COMMAND = "bad_command"
    DISPLAY_OVER_TEMP = "display_over_temp"
    DISPLAY_UNDER_TEMP = "display_under_temp"
    DISPLAY_RATE = "display_rate"
    WARM_DWELL = "warm_dwell"
    LOOP_OVERRUN = "loop_overrun"  # the loop lost its rate (server.control.loop.OverrunWatch)
    STORAGE_ERROR = "storage_error"  # a recording could not be written (server.app, recorder)
    ESTOP = "estop"


#: The safe action each cause demands. Temperature-limit causes keep the display under active,
#: gentle control back to neutral (with the finger on it, that is safer than letting it drift);
#: every cause that means the data or the drive cannot be trusted switches both drives off.
ACTION: dict[Cause, SafeAction] = {
    Cause.SENSOR_MISSING: SafeAction.OFF,
    Cause.SENSOR_NAN: SafeAction.OFF,
    Cause.SENSOR_RANGE: SafeAction.OFF,
    Cause.SENSOR_FROZEN: SafeAction.OFF,
    Cause.SENSOR_STALE: SafeAction.OFF,
    Cause.BOARD_FAULT: SafeAction.OFF,
    Cause.OVER_CURRENT: SafeAction.OFF,
    Cause.OVER_VOLTAGE: SafeAction.OFF,
    Cause.BAD_COMMAND: SafeAction.OFF,
    Cause.DISPLAY_RATE: SafeAction.OFF,
    Cause.DISPLAY_OVER_TEMP: SafeAction.NEUTRAL,
    Cause.DISPLAY_UNDER_TEMP: SafeAction.NEUTRAL,
    Cause.WARM_DWELL: SafeAction.NEUTRAL,
    Cause.LOOP_OVERRUN: SafeAction.OFF,
    Cause.STORAGE_ERROR: SafeAction.OFF,
    Cause.ESTOP: SafeAction.OFF,
}


@dataclass(frozen=True, slots=True)
class SafetyEvent:
    """One trip, e-stop or reset. `kind`: "trip", "estop", "reset" or "reset_refused"."""

    time_s: float
    kind: str
    cause: str
    message: str
    side: str | None = None
    values: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        return {
            "time_s": self.time_s,
            "kind": self.kind,
            "cause": self.cause,
            "message": self.message,
            "side": self.side,
            "values": dict(self.values),
        }
