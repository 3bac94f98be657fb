"""The loop's CPU share in health (`loop.cpu_percent`): from the loop's start, over a window."""

from __future__ import annotations

import asyncio
import time

import pytest

from server.runtime.cpu import CpuWindow
from server.runtime.parts import LoopSpec
from server.runtime.service import Runtime


class Clocks:
    def __init__(self) -> None:
        self.wall_s = 100.0
        self.cpu_s = 7.0  # CPU spent before the loop started: imports, set-up

    def run(self, wall_s: float, busy: float) -> None:
        self.wall_s += wall_s
        self.cpu_s += wall_s * busy


def test_set_up_time_before_the_start_is_not_counted() -> None:
    clocks = Clocks()
    cpu = CpuWindow(5.0, wall=lambda: clocks.wall_s, cpu=lambda: clocks.cpu_s)
    cpu.start()
    clocks.run(0.25, busy=0.4)
    assert cpu.percent() == pytest.approx(40.0)


def test_the_share_is_over_the_last_window() -> None:
    clocks = Clocks()
    cpu = CpuWindow(5.0, wall=lambda: clocks.wall_s, cpu=lambda: clocks.cpu_s)
    cpu.start()
    for _ in range(40):  # 10 s at 90 %
        clocks.run(0.25, busy=0.9)
        cpu.percent()
    for _ in range(24):  # then 6 s at 20 %: the busy part has left the 5 s window
        clocks.run(0.25, busy=0.2)
        share = cpu.percent()
    assert share == pytest.approx(20.0)


async def first_stats(rt: Runtime, timeout_s: float = 60.0) -> None:
    """Poll until the loop's first stats have come (a condition, not a pause)."""
    deadline = time.monotonic() + timeout_s
    while not rt.stats and time.monotonic() < deadline:
        await asyncio.sleep(0.01)
    assert rt.stats, "no stats from the loop"


def test_health_reads_the_loop_share_right_after_start_up() -> None:
    """The real control process on the simulator (numpy, scipy and the plant: about a second of
    CPU before its first tick): its first stats must not count that set-up."""

    async def scenario() -> float:
        rt = Runtime(LoopSpec(rate_hz=500.0, realtime=False), runner="process", history_s=2.0)
        await rt.start()
        try:
            await first_stats(rt)
            return float(rt.stats["loop"]["cpu_percent"])
        finally:
            await rt.stop()

    first = asyncio.run(scenario())
    # one loop thread on one core (sleeping between ticks at 500 Hz): never above one core
    assert 0.0 <= first <= 105.0, first


def test_health_before_the_first_stats_has_the_keys_the_stats_bring() -> None:
    """`/api/health` before the loop's first stats (a loaded machine: a second or more) reads
    the same loop keys its callers index, with nothing counted yet (the Dec 22 CI failure:
    `loop.uptime_s` was missing then)."""

    async def scenario() -> tuple[dict[str, object], dict[str, object]]:
        rt = Runtime(LoopSpec(rate_hz=200.0, realtime=False), runner="thread", history_s=2.0)
        before = dict(rt.status()["loop"])  # not started: no stats can have come
        await rt.start()
        try:
            await first_stats(rt)
            return before, dict(rt.status()["loop"])
        finally:
            await rt.stop()

    before, after = asyncio.run(scenario())
    for key in ("ticks", "missed_deadlines", "overruns", "uptime_s", "lateness_us", "compute_us"):
        assert key in before, key
        assert type(before[key]) is type(after[key]) or before[key] is None, key
    assert before["uptime_s"] == 0.0 and before["ticks"] == 0
