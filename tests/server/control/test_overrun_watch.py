"""The persistent-overrun rule (server.control.loop.OverrunWatch) and its trip through the
supervisor. Fed lateness figures directly: no clock, no sleeping. Expected counts are worked out
by hand from the rule: a tick started L us late at period P us missed floor(L / P) deadlines."""

from __future__ import annotations

import pytest

from drivers.base import DriveMode, Side
from drivers.sim.board import SimBoard
from server.control.loop import ControlLoop, OverrunWatch
from server.control.schemes import make_controller
from server.control.supervisor import Supervisor

RATE_HZ = 1000.0


def test_on_time_and_slightly_late_ticks_never_trip() -> None:
    watch = OverrunWatch(RATE_HZ)
    # late by up to 0.99 ms: no deadline missed at 1 kHz
    assert not any(watch.update(990.0 * (k % 2)) for k in range(5000))
    assert watch.missed_fraction == 0.0 and watch.late_ticks == 0


def test_one_long_stall_is_counted_not_a_fault() -> None:
    watch = OverrunWatch(RATE_HZ)
    for _ in range(1000):
        assert not watch.update(10.0)
    # a 600 ms stall: 600 deadlines missed in one tick (more than half the window), but one tick
    assert not watch.update(600_000.0)
    assert watch.late_ticks == 1
    assert not any(watch.update(10.0) for _ in range(2000))


def test_every_tick_late_trips_within_the_window() -> None:
    watch = OverrunWatch(RATE_HZ)
    for _ in range(500):
        watch.update(10.0)
    # every tick 3.2 ms late: 3 deadlines missed per tick, 3 of every 4 deadlines missed
    trips = [watch.update(3200.0) for _ in range(400)]
    first = trips.index(True)
    # the window (1000 deadlines) holds n late ticks (4n deadlines, 3n missed) and 1000 - 4n on
    # time: 3n > 500 -> n >= 167 (and n >= 20 late ticks)
    assert first + 1 == 167
    assert all(trips[first:])
    # once full of late ticks: 250 ticks of 4 deadlines, 3/4 missed
    assert watch.late_ticks == 250 and watch.missed_fraction == pytest.approx(0.75)


def test_few_late_ticks_need_the_minimum_count() -> None:
    watch = OverrunWatch(RATE_HZ, min_late_ticks=20)
    # 19 ticks each 50 ms late: 950 of 969 deadlines missed, but only 19 late ticks
    assert not any(watch.update(50_000.0) for _ in range(19))
    assert watch.update(50_000.0)  # the 20th


def test_bad_rate_is_refused() -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        OverrunWatch(0.0)


def _controller():  # type: ignore[no-untyped-def]
    # neutral 30 C with the display at 32 C: the drive is on from the first tick
    return make_controller("flux-flux", rate_hz=RATE_HZ, neutral_c=30.0)


def _loop() -> tuple[ControlLoop, SimBoard, Supervisor]:
    board = SimBoard()
    board.connect()
    sup = Supervisor(rate_hz=RATE_HZ)
    return ControlLoop([board], _controller(), sup, rate_hz=RATE_HZ), board, sup


def test_persistent_overrun_latches_loop_overrun_through_the_supervisor() -> None:
    loop, board, sup = _loop()
    t = 1.0
    for _ in range(200):
        loop.tick(t, t - 1.0, 20.0)
        t += 1e-3
    assert sup.faults == [] and board.commands[Side.MASTER].mode is DriveMode.CURRENT
    sup.pop_events()
    for _ in range(300):  # each tick 4 ms after the last, started 3.5 ms late
        loop.tick(t, t - 1.0, 3500.0)
        t += 4e-3
    assert sup.faults == ["loop_overrun"]
    assert board.commands[Side.MASTER].mode is DriveMode.OFF
    assert board.commands[Side.SLAVE].mode is DriveMode.OFF
    events = [e for e in sup.pop_events() if e.kind == "trip"]
    assert len(events) == 1  # latched: one event, not one per tick
    ev = events[0]
    assert ev.cause == "loop_overrun" and 1.0 < ev.time_s < t
    assert ev.values["late_ticks"] >= 20 and ev.values["missed_fraction"] > 0.5
    assert ev.values["lateness_us"] == 3500.0
    # still overrunning: the reset is refused; back on time (the window drained): it clears
    assert not sup.reset()
    loop.tick(t, t - 1.0, 3500.0)
    for _ in range(1500):
        t += 1e-3
        loop.tick(t, t - 1.0, 20.0)
    assert sup.reset() and sup.faults == []
    loop.tick(t + 1e-3, t, 20.0)
    assert board.commands[Side.MASTER].mode is DriveMode.CURRENT


def test_without_a_rate_the_loop_has_no_rule() -> None:
    board = SimBoard()
    board.connect()
    sup = Supervisor(rate_hz=RATE_HZ)
    loop = ControlLoop([board], _controller(), sup)
    assert loop.overrun is None
    for k in range(500):
        loop.tick(1.0 + 4e-3 * k, 4e-3 * k, 3500.0)
    assert sup.faults == []
