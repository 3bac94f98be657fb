"""Safety limits, declared once: the supervisor enforces them, REST and the console check by them.

Every figure a safety decision uses lives in `SafetyLimits` (STYLE principle 7: the pymeasure
Keithley 2510 driver whose docstring and code disagree on the limit is the drift this prevents).
`FIELDS` gives, for each field, its unit and the range a *runtime* change may take; the server's
REST validation and the console read them from here instead of repeating numbers.

Two tiers of display (contact-face) temperature limits:

* the operating limits `display_min_c .. display_max_c` (default 15-43 C), changeable at run time;
* the absolute limits `absolute_min_c .. absolute_max_c` (default 5-48 C), which the operating
  limits must lie inside and which only a start-up setting can change: `Supervisor.set_limits`
  refuses a new value for them (`with_operating` keeps them).

Where the defaults come from (see /work/shared/REFERENCES.md section 3 for the survey):

* 15-43 C continuous: ISO 13732-1 puts the contact burn threshold at ~43 C for >= 8 h of contact;
  cold pain starts at ~10-15 C (ISO 13732-3). IEC 60601-1 allows 43 C on applied parts >= 10 min.
* 5-48 C absolute: IEC 60601-1 allows 48 C for 1-10 min; numbness at ~7 C (ISO 13732-3).
* heating and cooling rates limited separately (the display's face, sensed): heating 10 C/s by
  default (Medoc Pathway ATS ramps at up to 8 C/s, QST protocols 1-5 C/s; heat is the burn risk),
  cooling 20 C/s (a fingertip's skin on a metal block drops several kelvin in its first 0.1-0.5 s,
  Ho & Jones 2006 via REFERENCES.md section 1, so rendering metal is a fast cooling transient,
  and cooling towards an object's temperature cannot burn). Caps a runtime change may not pass:
  heating 70 C/s (the Medoc CHEPS contact heat-evoked potential stimulator heats at up to 70 C/s),
  cooling 300 C/s (the QST.Lab TCS II is used at up to 300 C/s cooling) - both inside the
  unchanged absolute 5-48 C, which bounds where any ramp can go.
* 40 C for at most 60 s: "warm" dwell guard, well inside ISO 13732-1 (48 C is tolerated 10 min).
* 2.8 A / 3.7 V: the seed's Table I module (31 couples) gives Imax 2.87 A and Vmax ~3.76 V at
  Th = 300 K (Mechanical Engineers' Handbook vol. 4 p. 422 balance, computed in REFERENCES.md 2).
* frozen after 20 ms (and at least 8 samples) of bit-identical face temperature and flux: at the
  display's fastest slew (~25 C/s, REFERENCES.md section 2) that lets it drift < 0.5 C unseen; a
  converter with noise >= 1 LSB repeats 8 readings of both in a row with probability < 1e-6.
* stale after 50 ms without a new sample (~1.2 C at full slew, inside the 1.5 C guard).
* 32 C neutral, return at 2 C/s: QST baseline 32 C, return ramps 1-5 C/s (Rolke et al. 2006).

Pure module: imports only the standard library.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

from server.control.errors import InvalidArgument

#: The widest absolute range a start-up setting may request (Medoc Pathway ATS range, 0-55 C).
HARD_MIN_C = 0.0
HARD_MAX_C = 55.0

#: The neutral zone (seed section III-A: "the thermal neutral or physiological zero", 29-35 C).
NEUTRAL_MIN_C = 29.0
NEUTRAL_MAX_C = 35.0
NEUTRAL_DEFAULT_C = 32.0


class LimitsError(InvalidArgument):
    """A safety limit was given an invalid or unsafe value. The message names the field."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}", field)


@dataclass(frozen=True, slots=True)
class FieldSpec:
    """How a SafetyLimits field may be set: unit, runtime range, and whether only start-up may."""

    unit: str
    minimum: float
    maximum: float
    startup_only: bool = False
    doc: str = ""


#: Per field: unit and the range a value may take. Temperatures are further constrained by
#: the cross-field rules in `SafetyLimits.__post_init__` (operating inside absolute, min < max).
FIELDS: dict[str, FieldSpec] = {
    "display_min_c": FieldSpec("C", HARD_MIN_C, HARD_MAX_C, doc="display face, lowest allowed"),
    "display_max_c": FieldSpec("C", HARD_MIN_C, HARD_MAX_C, doc="display face, highest allowed"),
    "absolute_min_c": FieldSpec("C", HARD_MIN_C, HARD_MAX_C, True, "bound on display_min_c"),
    "absolute_max_c": FieldSpec("C", HARD_MIN_C, HARD_MAX_C, True, "bound on display_max_c"),
    "robot_min_c": FieldSpec("C", -40.0, 150.0, doc="robot face: not driven colder than this"),
    "robot_max_c": FieldSpec("C", -40.0, 150.0, doc="robot face: not driven hotter than this"),
    "max_heat_rate_c_per_s": FieldSpec(
        "C/s", 0.1, 70.0, doc="display face heating rate (cap: Medoc CHEPS 70 C/s)"
    ),
    "max_cool_rate_c_per_s": FieldSpec(
        "C/s", 0.1, 300.0, doc="display face cooling rate (cap: QST.Lab TCS II 300 C/s)"
    ),
    "max_current_a": FieldSpec("A", 0.0, 2.87, doc="Peltier current magnitude (Table I Imax)"),
    "max_voltage_v": FieldSpec("V", 0.0, 3.76, doc="Peltier voltage magnitude (Table I Vmax)"),
    "warm_c": FieldSpec("C", 30.0, 48.0, doc="threshold of the warm-dwell guard"),
    "max_time_warm_s": FieldSpec("s", 0.0, 600.0, doc="longest dwell above warm_c"),
    "guard_c": FieldSpec("C", 0.0, 5.0, doc="heating fades out this far inside display_max_c"),
    "taper_c": FieldSpec("C", 0.1, 5.0, doc="width of the fade before the guard"),
    "lookahead_s": FieldSpec("s", 0.0, 2.0, doc="temperature predicted this far ahead"),
    "sensor_min_c": FieldSpec("C", -100.0, 0.0, doc="a face reading below this is a sensor fault"),
    "sensor_max_c": FieldSpec("C", 50.0, 300.0, doc="a face reading above this is a sensor fault"),
    "max_flux_w": FieldSpec("W", 1.0, 1000.0, doc="a flux reading beyond +-this is a sensor fault"),
    "frozen_s": FieldSpec("s", 0.005, 10.0, doc="identical readings this long: frozen sensor"),
    "stale_s": FieldSpec("s", 0.001, 10.0, doc="no new sample this long: stale link"),
    "neutral_c": FieldSpec("C", NEUTRAL_MIN_C, NEUTRAL_MAX_C, doc="safe-state target"),
    "return_rate_c_per_s": FieldSpec("C/s", 0.1, 5.0, doc="safe-state ramp to neutral"),
    "return_current_a": FieldSpec("A", 0.0, 2.87, doc="safe-state current magnitude"),
}


@dataclass(frozen=True, slots=True)
class SafetyLimits:
    """Every limit the supervisor enforces. Immutable; build a new one to change a limit.

    Temperatures in C, rates in C/s, times in s, currents in A, voltages in V, fluxes in W.
    Invariants (checked on construction, `LimitsError` naming the field otherwise):
    every field inside its `FIELDS` range; absolute_min_c <= display_min_c < display_max_c
    <= absolute_max_c; robot_min_c < robot_max_c; neutral_c inside the display limits.
    """

    display_min_c: float = 15.0
    display_max_c: float = 43.0
    absolute_min_c: float = 5.0
    absolute_max_c: float = 48.0
    robot_min_c: float = 0.0
    robot_max_c: float = 60.0
    max_heat_rate_c_per_s: float = 10.0
    max_cool_rate_c_per_s: float = 20.0
    max_current_a: float = 2.8
    max_voltage_v: float = 3.7
    warm_c: float = 40.0
    max_time_warm_s: float = 60.0
    guard_c: float = 1.5
    taper_c: float = 2.0
    lookahead_s: float = 0.3
    sensor_min_c: float = -50.0
    sensor_max_c: float = 160.0
    max_flux_w: float = 100.0
    frozen_s: float = 0.02
    stale_s: float = 0.05
    neutral_c: float = NEUTRAL_DEFAULT_C
    return_rate_c_per_s: float = 2.0
    return_current_a: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            spec = FIELDS[f.name]
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise LimitsError(f.name, f"must be a number, got {value!r}")
            if not math.isfinite(value):
                raise LimitsError(f.name, f"must be finite, got {value!r}")
            if not spec.minimum <= value <= spec.maximum:
                raise LimitsError(
                    f.name,
                    f"{value:g} {spec.unit} is outside "
                    f"{spec.minimum:g}..{spec.maximum:g} {spec.unit}",
                )
        if self.absolute_min_c >= self.absolute_max_c:
            raise LimitsError("absolute_min_c", "must be below absolute_max_c")
        if self.display_min_c < self.absolute_min_c:
            raise LimitsError(
                "display_min_c",
                f"{self.display_min_c:g} C is below the absolute limit {self.absolute_min_c:g} C",
            )
        if self.display_max_c > self.absolute_max_c:
            raise LimitsError(
                "display_max_c",
                f"{self.display_max_c:g} C is above the absolute limit {self.absolute_max_c:g} C",
            )
        if self.display_max_c - self.display_min_c < 2 * (self.guard_c + self.taper_c):
            raise LimitsError(
                "display_max_c",
                "display range must be wider than twice guard_c + taper_c "
                f"({2 * (self.guard_c + self.taper_c):g} C)",
            )
        if self.robot_min_c >= self.robot_max_c:
            raise LimitsError("robot_min_c", "must be below robot_max_c")
        if not self.display_min_c <= self.neutral_c <= self.display_max_c:
            raise LimitsError("neutral_c", "must lie inside the display limits")

    def with_operating(self, **changes: Any) -> SafetyLimits:
        """A copy with some operating limits changed; the start-up-only fields are refused."""
        for name in changes:
            if name not in FIELDS:
                raise LimitsError(name, "is not a safety limit")
            if FIELDS[name].startup_only and changes[name] != getattr(self, name):
                raise LimitsError(name, "can only be changed by a start-up setting")
        return replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}

    def describe(self) -> dict[str, dict[str, Any]]:
        """Per field: value, unit and allowed range, for REST schemas and the console's inputs.

        For display_min_c/display_max_c the range is narrowed to the absolute limits in force.
        """
        out: dict[str, dict[str, Any]] = {}
        for name, spec in FIELDS.items():
            lo, hi = spec.minimum, spec.maximum
            if name in ("display_min_c", "display_max_c"):
                lo, hi = self.absolute_min_c, self.absolute_max_c
            out[name] = {
                "value": float(getattr(self, name)),
                "unit": spec.unit,
                "min": lo,
                "max": hi,
                "startup_only": spec.startup_only,
                "doc": spec.doc,
            }
        return out


def check_neutral(temp_c: float) -> float:
    """Validate a neutral-zone setpoint (seed: 29-35 C): returns it as float, or LimitsError."""
    if isinstance(temp_c, bool) or not isinstance(temp_c, int | float) or not math.isfinite(temp_c):
        raise LimitsError("neutral_c", f"must be a finite number, got {temp_c!r}")
    if not NEUTRAL_MIN_C <= temp_c <= NEUTRAL_MAX_C:
        raise LimitsError(
            "neutral_c",
            f"{temp_c:g} C is outside the thermal neutral zone "
            f"{NEUTRAL_MIN_C:g}-{NEUTRAL_MAX_C:g} C",
        )
    return float(temp_c)
