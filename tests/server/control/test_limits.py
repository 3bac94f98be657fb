"""SafetyLimits: the defaults the issue fixes, validation naming the field, start-up-only fields."""

from __future__ import annotations

import math

import pytest

from server.control.limits import FIELDS, LimitsError, SafetyLimits, check_neutral
from server.control.supervisor import Supervisor


def test_defaults_are_the_issues_figures() -> None:
    lim = SafetyLimits()
    assert (lim.display_min_c, lim.display_max_c) == (15.0, 43.0)
    assert (lim.absolute_min_c, lim.absolute_max_c) == (5.0, 48.0)
    assert lim.neutral_c == 32.0
    assert lim.max_current_a <= 2.87  # Table I module, Imax at Th = 300 K


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"display_max_c": 49.0}, "display_max_c"),
        ({"display_min_c": 4.0}, "display_min_c"),
        ({"display_max_c": math.nan}, "display_max_c"),
        ({"max_current_a": 5.0}, "max_current_a"),
        ({"absolute_min_c": 40.0, "absolute_max_c": 30.0}, "absolute_min_c"),
        ({"neutral_c": 40.0}, "neutral_c"),
        ({"robot_min_c": 70.0}, "robot_min_c"),
        ({"max_heat_rate_c_per_s": "fast"}, "max_heat_rate_c_per_s"),
        ({"max_cool_rate_c_per_s": 301.0}, "max_cool_rate_c_per_s"),
        ({"max_heat_rate_c_per_s": 71.0}, "max_heat_rate_c_per_s"),
    ],
)
def test_bad_values_name_the_field(changes: dict[str, object], field: str) -> None:
    with pytest.raises(LimitsError) as info:
        SafetyLimits(**changes)  # type: ignore[arg-type]
    assert info.value.field == field
    assert field in str(info.value)


def test_operating_limits_change_but_absolute_only_at_startup() -> None:
    lim = SafetyLimits()
    assert lim.with_operating(display_max_c=40.0).display_max_c == 40.0
    with pytest.raises(LimitsError, match="start-up"):
        lim.with_operating(absolute_max_c=50.0)
    with pytest.raises(LimitsError, match="not a safety limit"):
        lim.with_operating(max_speed=3.0)
    # a start-up setting may narrow (or, within 0-55 C, widen) the absolute range
    narrow = SafetyLimits(absolute_min_c=10.0, absolute_max_c=45.0)
    with pytest.raises(LimitsError, match="display_max_c"):
        narrow.with_operating(display_max_c=46.0)
    sup = Supervisor(narrow, rate_hz=100.0)
    sup.set_limits(narrow.with_operating(display_max_c=44.0))
    assert sup.limits.display_max_c == 44.0
    with pytest.raises(LimitsError, match="start-up"):
        sup.set_limits(SafetyLimits())


def test_describe_gives_every_field_with_its_range() -> None:
    d = SafetyLimits(absolute_min_c=10.0).describe()
    assert set(d) == set(FIELDS)
    assert d["display_min_c"]["min"] == 10.0 and d["display_max_c"]["max"] == 48.0
    assert d["absolute_max_c"]["startup_only"] is True


def test_neutral_zone_is_29_to_35() -> None:
    assert check_neutral(29) == 29.0 and check_neutral(35.0) == 35.0
    for bad in (28.9, 35.1, math.inf, True):
        with pytest.raises(LimitsError, match="neutral_c"):
            check_neutral(bad)  # type: ignore[arg-type]
