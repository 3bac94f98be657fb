"""Limiting made visible: each stretch of clipping is one `limited` event; rates per direction."""

from __future__ import annotations

import pytest

from drivers.base import DriveCommand, Side
from server.control.limiting import LimitCause, LimitTracker
from server.control.offline import Scenario, run_scenario
from server.control.supervisor import Supervisor
from tests.server.control.test_supervisor import DT, RATE, Feed

COOL = {Side.MASTER: DriveCommand.current(2.0), Side.SLAVE: DriveCommand.current(0.0)}
HEAT = {Side.MASTER: DriveCommand.current(-2.0), Side.SLAVE: DriveCommand.current(0.0)}


def ramp(
    sup: Supervisor,
    rate_c_per_s: float,
    cmds: dict[Side, DriveCommand],
    n: int,
    start_c: float = 30.0,
) -> float:
    """The display ramping at `rate_c_per_s` from `start_c`; returns the last current sent."""
    feed = Feed()
    value = 0.0
    for k in range(n):
        t = k * DT
        r = feed(t, master_c=start_c + rate_c_per_s * t)
        sup.check(t, r)
        value = sup.filter(t, r, cmds)[Side.MASTER].value
        if k == 60:  # the 50 ms slope window was filling (and the feed dithers): start afresh
            sup.finish_limiting(t)
            sup.pop_events()
    return value


def test_heating_and_cooling_rates_are_limited_separately() -> None:
    # 15 C/s: beyond the 10 C/s heating limit, inside the 20 C/s cooling limit (limits.py).
    heat = Supervisor(rate_hz=RATE)
    assert ramp(heat, 15.0, HEAT, 300) == pytest.approx(0.0, abs=1e-9)
    cool = Supervisor(rate_hz=RATE)
    assert ramp(cool, -15.0, COOL, 300) == pytest.approx(2.0)
    assert cool.pop_events() == [] and not cool.limiting
    assert heat.limiting
    heat.finish_limiting(0.3)
    events = [e for e in heat.pop_events() if e.kind == "limited"]
    assert events and events[0].cause == "heat_rate"
    assert events[0].values["requested"] == -2.0 and events[0].values["rendered"] > -0.5
    # and cooling faster than its own limit is clipped, named as such
    fast = Supervisor(rate_hz=RATE)
    assert ramp(fast, -25.0, COOL, 300, start_c=40.0) == pytest.approx(0.0, abs=1e-9)
    assert fast.limiting
    fast.finish_limiting(0.3)
    assert [e.cause for e in fast.pop_events() if e.kind == "limited"][-1] == "cool_rate"


def test_a_chattering_clip_is_one_stretch_with_its_duration() -> None:
    tracker = LimitTracker("master")
    events = []
    for k in range(400):  # 0.4 s clipped every other tick, then free
        t = k * DT
        clipped = k < 300 and k % 2 == 0
        cause = LimitCause.FADE_OUT if clipped else None
        ev = tracker.update(t, cause, -2.0, -0.5 if clipped else -2.0, 2.8)
        if ev is not None:
            events.append(ev)
    assert len(events) == 1 and tracker.count == 1
    (ev,) = events
    assert ev.kind == "limited" and ev.cause == "fade_out"
    assert ev.values["duration_s"] == pytest.approx(0.298, abs=1e-9)
    assert ev.values["requested"] == -2.0 and ev.values["rendered"] == -0.5
    assert ev.values["ongoing"] == 0.0


def test_a_tiny_change_is_not_limiting() -> None:
    tracker = LimitTracker("master")
    for k in range(200):
        assert tracker.update(k * DT, LimitCause.CURRENT, 2.81, 2.8, 2.8) is None
    assert tracker.count == 0


def test_hot_aluminum_block_is_reported_as_limited_by_simulate() -> None:
    # The case: T/T on a 70 C aluminum block; the display is held near 41.5 C by the
    # fade-out, which used to be silent.
    res = run_scenario(
        Scenario(
            coupling="temperature-temperature",
            material="aluminum",
            object_temp_c=70.0,
            contact_at_s=0.5,
            duration_s=3.0,
            rate_hz=500.0,
        )
    )
    s = res.summary()
    assert s["safety_events"] == 0
    assert s["limited_events"] >= 1 and s["limited_s"] > 1.5
    causes = {e["cause"] for e in s["limited_event_list"]}
    assert "fade_out" in causes
    worst = max(s["limited_event_list"], key=lambda e: e["values"]["duration_s"])
    assert worst["values"]["requested"] < -1.0 < worst["values"]["rendered"]
    assert s["display_temp_max_c"] < 43.0


def test_a_quiet_run_is_not_limited() -> None:
    res = run_scenario(
        Scenario(coupling="temperature-temperature", material="pine", duration_s=3.0, rate_hz=500.0)
    )
    assert res.summary()["limited_events"] == 0
