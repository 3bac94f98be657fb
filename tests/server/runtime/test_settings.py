"""Settings refuse unsafe or nonsensical values, naming the setting."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from server.identification.subscriber import DEADLINE_WALL_S
from server.settings import Settings


def test_defaults_are_the_documented_ones(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("HOST", "PORT", "RATE", "DATA_DIR", "TOKEN", "COUPLING"):
        monkeypatch.delenv(f"TELETHERM_{name}", raising=False)
    s = Settings()
    assert (s.host, s.port, s.rate, str(s.data_dir)) == ("127.0.0.1", 8000, 1000.0, "data")
    assert s.simulated and s.coupling == "none" and s.token is None


def test_environment_variables_are_read(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TELETHERM_RATE", "500")
    monkeypatch.setenv("TELETHERM_MASTER_PORT", "loop://")
    monkeypatch.setenv("TELETHERM_LIMITS", '{"display_max_c": 42}')
    s = Settings()
    assert s.rate == 500.0 and not s.simulated
    assert s.safety_limits().display_max_c == 42.0
    assert s.with_overrides(rate=2000).rate == 2000.0  # a flag wins over the variable


def test_the_identification_deadline_is_read(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("TELETHERM_IDENT_DEADLINE_S", raising=False)
    assert Settings().ident_deadline_s == DEADLINE_WALL_S  # one default
    monkeypatch.setenv("TELETHERM_IDENT_DEADLINE_S", "10")
    assert Settings().ident_deadline_s == 10.0


@pytest.mark.parametrize(
    ("values", "field", "words"),
    [
        ({"rate": 50}, "rate", "100-2000"),
        ({"rate": 2001}, "rate", "100-2000"),
        ({"limits": {"display_max_c": 60}}, "limits", "display_max_c"),
        ({"limits": {"absolute_max_c": 70}}, "limits", "absolute_max_c"),
        ({"limits": {"max_current_a": 10}}, "limits", "max_current_a"),
        ({"limits": {"no_such_limit": 1}}, "limits", "no_such_limit"),
        ({"neutral_c": 40}, "neutral_c", "neutral"),
        ({"coupling": "telepathy"}, "coupling", "telepathy"),
        ({"port": 70000}, "port", ""),
        ({"loop_cpu": "fast"}, "loop_cpu", "auto|none"),
        ({"ident_deadline_s": 0}, "ident_deadline_s", "greater than 0"),
        ({"ident_deadline_s": 61}, "ident_deadline_s", "less than or equal to 60"),
    ],
)
def test_unsafe_values_are_refused_by_name(values: dict, field: str, words: str) -> None:
    with pytest.raises(ValidationError) as err:
        Settings(**values)
    (error,) = err.value.errors()
    assert error["loc"] == (field,)
    assert words in error["msg"]


def test_neutral_must_lie_inside_the_display_limits() -> None:
    with pytest.raises(ValidationError, match="outside the display limits"):
        Settings(neutral_c=34.0, limits={"display_max_c": 33.0, "display_min_c": 20.0})
