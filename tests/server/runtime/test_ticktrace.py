"""The tick trace names the phase that made a tick late (fake clock: the slow phase is made
slow by moving the clock, so each case is exact and cannot pass by chance)."""

from __future__ import annotations

import gc
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import pytest

from drivers.base import ChannelReading, Side
from drivers.sim.board import SimBoard
from server.control import ticktrace as tt
from server.control.loop import ControlLoop, SchedulerCounters, run_periodic
from server.control.schemes import make_controller
from server.control.supervisor import Supervisor
from tests.server.runtime.test_loop import FakeClock

RATE_HZ = 1000.0
SLOW_TICK = 20


class SlowAt:
    """Calls `inner`, and on the `at`-th call moves the fake clock by `delay_s` first."""

    def __init__(self, clock: FakeClock, at: int, delay_s: float) -> None:
        self.clock, self.at, self.delay_s, self.calls = clock, at, delay_s, 0

    def __call__(self) -> None:
        self.calls += 1
        if self.calls == self.at:
            self.clock.t += self.delay_s


class SlowBoard(SimBoard):
    def __init__(self, slow: Callable[[], None], **kw: Any) -> None:
        super().__init__(**kw)
        self.slow = slow

    def read(self, now_s: float | None = None) -> Mapping[Side, ChannelReading]:
        self.slow()
        return super().read(now_s)


class SlowController:
    def __init__(self, slow: Callable[[], None]) -> None:
        self.inner = make_controller("flux-flux", rate_hz=RATE_HZ, neutral_c=30.0)
        self.slow = slow

    def update(self, master: ChannelReading, slave: ChannelReading) -> Any:
        self.slow()
        return self.inner.update(master, slave)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def run(
    *,
    board_slow: Callable[[], None] = lambda: None,
    control_slow: Callable[[], None] = lambda: None,
    hook_slow: Callable[[], None] = lambda: None,
    clock: FakeClock,
    sleep: Callable[[float], None] | None = None,
    ticks: int = 60,
) -> tuple[tt.TickTrace, SchedulerCounters]:
    board = SlowBoard(board_slow)
    board.connect()
    loop = ControlLoop(
        [board], SlowController(control_slow), Supervisor(rate_hz=RATE_HZ), clock=clock
    )
    trace = tt.TickTrace(RATE_HZ, capacity=1000, clock=clock)
    loop.trace = trace

    def tick(k: int, deadline: float, now: float, late_us: float) -> None:  # as the runtime's
        trace.row[tt.M_COMMANDS] = clock()
        loop.tick(now, now - 100.0, late_us)
        trace.row[tt.M_PUBLISH] = clock()

    counters = run_periodic(
        RATE_HZ,
        tick,
        lambda: False,
        clock=clock,
        sleep=sleep or clock.sleep,
        max_ticks=ticks,
        t0=100.0,
        after_tick=(lambda slack: hook_slow(),),
        trace=trace,
    )
    return trace, counters


def late_causes(trace: tt.TickTrace) -> dict[int, str]:
    rows = trace.rows()
    late = rows[:, tt.C_CAUSE] != tt.ON_TIME
    return {
        int(t): tt.CAUSES[int(c)]
        for t, c in zip(rows[late, tt.C_TICK], rows[late, tt.C_CAUSE], strict=True)
    }


def test_an_on_time_loop_has_no_late_tick_and_every_phase_marked() -> None:
    clock = FakeClock()
    trace, counters = run(clock=clock)
    rows = trace.rows()
    assert rows.shape == (60, tt.NCOLS) and counters.missed_deadlines == 0
    assert late_causes(trace) == {}
    assert not np.isnan(rows[:, tt.M_START : tt.M_END + 1]).any()
    assert (tt.phase_durations_us(rows) >= 0).all()
    assert trace.header[0] == 60


@pytest.mark.parametrize(
    ("where", "cause"),
    [("board", "read"), ("controller", "control"), ("hook", "after")],
)
def test_a_slow_phase_is_named_as_the_cause_of_the_ticks_it_made_late(
    where: str, cause: str
) -> None:
    clock = FakeClock()
    slow = SlowAt(clock, SLOW_TICK, 3.5e-3)  # the next tick starts 2.5 ms late: 2 missed
    trace, counters = run(
        clock=clock,
        board_slow=slow if where == "board" else lambda: None,
        control_slow=slow if where == "controller" else lambda: None,
        hook_slow=slow if where == "hook" else lambda: None,
    )
    assert late_causes(trace) == {SLOW_TICK + 1: cause}
    assert counters.missed_deadlines == 2
    assert trace.counts() == {"late": {cause: 1}, "missed": {cause: 2}}
    summary = tt.summarize(trace.rows(), 1000.0, trace.late_us)
    assert summary["causes"] == {"late": {cause: 1}, "missed": {cause: 2}}
    assert summary["phases_us"][cause if cause != "after" else "after"]["max"] >= 3500.0


def test_a_late_wake_up_is_the_os_not_a_phase() -> None:
    clock = FakeClock()
    oversleep = SlowAt(clock, SLOW_TICK, 0.4e-3)

    def sleep(seconds: float) -> None:
        clock.sleep(seconds)
        oversleep()

    trace, counters = run(clock=clock, sleep=sleep)
    causes = late_causes(trace)
    assert list(causes.values()) == ["wakeup"] and counters.missed_deadlines == 0
    (tick,) = causes
    row = trace.rows()[tick - 1]
    assert row[tt.C_WOKE] == pytest.approx(200.0, abs=5.0)  # woke 200 us after the deadline
    assert row[tt.C_LATE] == pytest.approx(200.0, abs=5.0)


class PreemptedClock(FakeClock):
    """A fake clock that jumps 0.5 ms at its 3rd read after the `at`-th sleep: mid-spin."""

    def __init__(self, at: int) -> None:
        super().__init__()
        self.at, self.reads = at, -1

    def __call__(self) -> float:
        if self.reads >= 0:
            self.reads += 1
            if self.reads == 3:
                self.t += 0.5e-3
        return super().__call__()

    def sleep(self, seconds: float) -> None:
        super().sleep(seconds)
        self.reads = 0 if len(self.sleeps) == self.at else -1


def test_a_preempted_spin_is_named_spin() -> None:
    clock = PreemptedClock(SLOW_TICK)
    trace, counters = run(clock=clock)
    causes = late_causes(trace)
    assert list(causes.values()) == ["spin"] and counters.missed_deadlines == 0
    row = trace.rows()[next(iter(causes)) - 1]
    assert row[tt.C_WOKE] < 0 < row[tt.C_LATE]  # woke before the deadline, started after it


def test_a_collection_inside_the_slow_tick_is_named_gc() -> None:
    clock = FakeClock()
    state = {"calls": 0, "in_gc": False}

    def collect() -> None:
        state["calls"] += 1
        if state["calls"] == SLOW_TICK:
            state["in_gc"] = True
            gc.collect()
            state["in_gc"] = False

    def long_gc(phase: str, _info: Any) -> None:  # runs after the trace's own callback
        if phase == "start" and state["in_gc"]:
            clock.t += 3e-3

    board = SimBoard()
    board.connect()
    loop = ControlLoop([board], SlowController(collect), Supervisor(rate_hz=RATE_HZ), clock=clock)
    trace = tt.TickTrace(RATE_HZ, capacity=1000, clock=clock)
    loop.trace = trace
    trace.install_gc()
    gc.callbacks.append(long_gc)
    try:
        run_periodic(
            RATE_HZ,
            lambda k, d, now, late: loop.tick(now, now - 100.0, late) and None,
            lambda: False,
            clock=clock,
            sleep=clock.sleep,
            max_ticks=40,
            t0=100.0,
            trace=trace,
        )
    finally:
        gc.callbacks.remove(long_gc)
        trace.uninstall_gc()
    assert late_causes(trace) == {SLOW_TICK + 1: "gc"}
    assert trace.rows()[SLOW_TICK - 1, tt.C_GC] >= 3000.0


def test_the_ring_keeps_the_last_rows_in_order() -> None:
    clock = FakeClock()
    board = SimBoard()
    board.connect()
    trace = tt.TickTrace(RATE_HZ, capacity=50, clock=clock)
    run_periodic(
        RATE_HZ,
        lambda k, d, now, late: None,
        lambda: False,
        clock=clock,
        sleep=clock.sleep,
        max_ticks=120,
        t0=100.0,
        trace=trace,
    )
    rows = trace.rows()
    assert rows.shape[0] == 50
    np.testing.assert_array_equal(rows[:, tt.C_TICK], np.arange(71, 121))
    for last in (0, 7, 30, 50, 80):  # the last rows only, across the ring's wrap
        want = np.arange(121 - min(last, 50), 121)
        got = tt.ordered_rows(trace.ring, trace.n, last)[:, tt.C_TICK]
        np.testing.assert_array_equal(got, want)
    # unmarked phases (a bare tick function) count as no time, the rest is the hook phase
    assert late_causes(trace) == {}
