"""The loop's scheduler, self-measurement and tick, with a fake clock (no sleeping)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pytest

from drivers.base import BoardInfo, ChannelReading, DriveCommand, DriveMode, Side
from drivers.sim.board import SimBoard
from server.control.loop import BASE_COLUMNS, ControlLoop, LatencyStats, run_periodic
from server.control.schemes import make_controller
from server.control.supervisor import Supervisor


def _controller():  # type: ignore[no-untyped-def]
    # neutral 30 C with the display at 32 C: the drive is on from the first tick
    return make_controller("flux-flux", rate_hz=1000.0, neutral_c=30.0)


class FakeClock:
    """Monotonic time that moves only when slept on or when a tick 'computes'."""

    def __init__(self, t0: float = 100.0) -> None:
        self.t = t0
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        self.t += 1e-7  # each read of the clock costs 0.1 us, so a spin terminates
        return self.t

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.t += seconds


def test_deadlines_are_absolute_and_do_not_drift() -> None:
    clock = FakeClock()
    starts: list[tuple[int, float, float]] = []

    def tick(k: int, deadline: float, now: float, late_us: float) -> float:
        starts.append((k, deadline, now))
        clock.t += 0.3e-3  # 300 us of work
        return 300.0

    counters = run_periodic(
        1000.0, tick, lambda: False, clock=clock, sleep=clock.sleep, max_ticks=500, t0=100.0
    )
    ks = np.array([s[0] for s in starts])
    deadlines = np.array([s[1] for s in starts])
    nows = np.array([s[2] for s in starts])
    assert counters.ticks == 500 and counters.missed_deadlines == 0 and counters.overruns == 0
    np.testing.assert_allclose(deadlines, 100.0 + ks * 1e-3, rtol=0, atol=1e-12)
    assert np.all(nows >= deadlines)  # never early: the spin waits for the deadline
    assert np.all(nows - deadlines < 1e-6)
    # it slept until 200 us before each deadline, then spun
    assert all(s == pytest.approx(1e-3 - 0.3e-3 - 0.2e-3, abs=2e-6) for s in clock.sleeps[1:])


def test_a_long_tick_misses_deadlines_and_skips_them() -> None:
    clock = FakeClock()
    seen: list[int] = []

    def tick(k: int, deadline: float, now: float, late_us: float) -> None:
        seen.append(k)
        if k == 10:
            clock.t += 3.5e-3  # a 3.5 ms stall inside tick 10

    stats = LatencyStats(1000.0, window_s=1.0)
    counters = run_periodic(
        1000.0,
        tick,
        lambda: False,
        clock=clock,
        sleep=clock.sleep,
        max_ticks=20,
        stats=stats,
        t0=100.0,
    )
    # tick 10 ran until 10 + 3.5 ms: deadlines 11, 12, 13 had passed -> tick 11 starts late by
    # 2.5 periods: missed = floor(2.5) = 2 skipped deadlines, and it runs as k = 13.
    assert counters.overruns == 1
    assert counters.missed_deadlines == 2
    assert seen == [*range(1, 11), *range(13, 23)]
    assert stats.max_late_us == pytest.approx(2500.0, abs=5.0)


def test_latency_stats_window_and_since_start_percentiles() -> None:
    stats = LatencyStats(rate_hz=100.0, window_s=1.0)  # window of 100 ticks
    values = np.arange(1000, dtype=float) + 0.5  # 0.5 .. 999.5 us
    for v in values:
        stats.record(v, 2 * v)
    snap = stats.snapshot()
    window = values[-100:]
    assert snap["lateness_us"]["p50"] == pytest.approx(np.percentile(window, 50))
    assert snap["lateness_us"]["p99"] == pytest.approx(np.percentile(window, 99))
    assert snap["lateness_us"]["max"] == 999.5
    since = snap["since_start"]["lateness_us"]
    # 1 us bins: the 500th of 1000 values (499.5) lies in bin 499; the 990th (989.5) in bin 989
    assert since["p50"] == 499.0 and since["p99"] == 989.0 and since["max"] == 999.5
    # compute times 1..2000 us: above 1 ms the bins are 100 us wide
    assert snap["since_start"]["compute_us"]["p99"] == 1900.0


def test_latency_stats_before_any_tick_are_nan() -> None:
    snap = LatencyStats(1000.0).snapshot()
    assert np.isnan(snap["lateness_us"]["p99"]) and np.isnan(
        snap["since_start"]["lateness_us"]["p50"]
    )


def test_a_tick_reads_controls_filters_and_commands() -> None:
    board = SimBoard()
    board.connect()
    sup = Supervisor(rate_hz=1000.0)
    loop = ControlLoop([board], _controller(), sup)
    row = dict(zip(loop.columns, loop.tick(1.0, 0.0, 12.0), strict=True))
    assert loop.columns == BASE_COLUMNS
    sent = loop.last_commands
    assert board.commands[Side.MASTER] == sent[Side.MASTER]  # what the supervisor let through
    assert board.commands[Side.SLAVE] == sent[Side.SLAVE]
    assert sent[Side.MASTER].mode is DriveMode.CURRENT and sent[Side.MASTER].value > 0.0  # cools
    assert row["cmd_master_a"] == sent[Side.MASTER].value
    assert row["cmd_slave_a"] == sent[Side.SLAVE].value and row["drive_on"] == 1.0
    assert row["T_display_c"] == loop.last_readings[Side.MASTER].face_temp_c
    assert row["lateness_us"] == 12.0 and row["tick"] == 1.0
    sup.estop("test")
    row = dict(zip(loop.columns, loop.tick(1.001, 0.001, 0.0), strict=True))
    assert row["drive_on"] == 0.0 and row["cmd_master_a"] == 0.0
    assert board.commands[Side.MASTER].mode is DriveMode.OFF
    assert board.commands[Side.SLAVE].mode is DriveMode.OFF


class OneSide(SimBoard):
    """The simulator seen through one side only, as a one-channel board reports itself."""

    def __init__(self, side: Side) -> None:
        super().__init__()
        self.side = side
        self._one = BoardInfo(f"one-{side}", 1, (side,), {side: super().info.limits[side]})
        self.calls: list[set[Side]] = []

    @property
    def info(self) -> BoardInfo:
        return self._one

    def read(self, now_s: float) -> Mapping[Side, ChannelReading]:
        return {self.side: super().read(now_s)[self.side]}

    def command(self, commands: Mapping[Side, DriveCommand]) -> None:
        self.calls.append(set(commands))
        super().command(commands)


def test_two_one_sided_boards_each_get_their_side_only() -> None:
    master, slave = OneSide(Side.MASTER), OneSide(Side.SLAVE)
    for board in (master, slave):
        board.connect()
    loop = ControlLoop([master, slave], _controller(), Supervisor(rate_hz=1000.0))
    loop.tick(1.0, 0.0, 0.0)
    assert master.calls == [{Side.MASTER}] and slave.calls == [{Side.SLAVE}]
    assert slave.commands[Side.SLAVE] == loop.last_commands[Side.SLAVE]
    assert master.commands[Side.MASTER] == loop.last_commands[Side.MASTER]


def test_a_missing_side_is_refused() -> None:
    with pytest.raises(ValueError, match="slave"):
        ControlLoop([OneSide(Side.MASTER)], _controller(), Supervisor(rate_hz=1000.0))
