"""Loop overrun, made on purpose: a slow tick is counted and reported; a persistent one is safe.

The real server runs with a controller that sleeps on demand (tests/reliability/
slow_controller.py, through `LoopSpec.controller_factory`). One 200 ms tick must show up in
`/api/health` as missed deadlines (~50 at 250 Hz) and an overrun — and the loop must carry on at
its rate afterwards (skipped deadlines are not run in a burst, judged on the loop's own tick count
and uptime). Every tick 10 ms long at 250 Hz (the loop can no longer keep its rate) must put the
drive in the safe state.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.support.server import ServerProcess, free_port
from tests.support.wait import wait_until

pytestmark = pytest.mark.process  # the real `teletherm serve` (or CLI) subprocess is the point

#: 250 Hz and real-time where permitted (SCHED_FIFO; tests/conftest.py turns it off for the other
#: servers): a SCHED_OTHER loop on a busy 2-core machine misses deadlines of its own, and those
#: can reach the overrun rule's threshold, which this test must reach only with its slow ticks.
#: The rule scales with the rate (server.control.loop.OverrunWatch).
RATE_HZ = 250.0
SLOW_TICK_S = 0.2
#: Every tick this long at RATE_HZ misses 2 of every 3 deadlines: over the rule's half.
PERSISTENT_TICK_S = 0.010


@pytest.fixture
def slow_server(tmp_path: Path) -> Iterator[tuple[ServerProcess, Path]]:
    flag = tmp_path / "slow"
    proc = ServerProcess(
        data_dir=tmp_path / "data",
        port=free_port(),
        module="tests.reliability.slow_controller",
        env={
            "TELETHERM_TEST_SLOW_FILE": str(flag),
            "TELETHERM_COUPLING": "flux-temperature",
            "TELETHERM_RATE": str(RATE_HZ),
            "TELETHERM_REALTIME": "true",
        },
    )
    try:
        yield proc.start(), flag
    finally:
        proc.stop()
        proc.kill()


def _loop(server: ServerProcess) -> dict[str, Any]:
    return dict(server.health()["loop"])


def _wait_ticks(server: ServerProcess, n: int) -> dict[str, float]:
    start = _loop(server)["ticks"]
    return wait_until(
        lambda: (loop := _loop(server))["ticks"] >= start + n and loop,
        what=f"{n} more ticks",
    )


def test_slow_tick_counted_reported_and_persistent_overrun_goes_safe(slow_server) -> None:
    server, flag = slow_server
    before = _wait_ticks(server, 500)
    flag.write_text(f"once {SLOW_TICK_S}")
    wait_until(lambda: not flag.exists(), what="the slow tick to run")
    # The health stats are published every 0.25 s (of the loop's time): wait for the one that
    # shows the slow tick's skipped deadlines (SLOW_TICK_S * RATE_HZ = 50).
    expect_missed = 0.9 * SLOW_TICK_S * RATE_HZ
    after = wait_until(
        lambda: (
            (loop := _loop(server))["missed_deadlines"] - before["missed_deadlines"]
            >= expect_missed
            and loop["overruns"] > before["overruns"]
            and loop
        ),
        what="the slow tick's missed deadlines and overrun in /api/health",
    )
    missed = after["missed_deadlines"] - before["missed_deadlines"]
    overruns = after["overruns"] - before["overruns"]
    slowest_us = after["since_start"]["compute_us"]["max"]  # type: ignore[index]
    print(f"one slow tick: {missed} missed deadlines, {overruns} overruns, {slowest_us:.0f} us")
    assert slowest_us >= 0.95e6 * SLOW_TICK_S, f"the slowest tick took {slowest_us:.0f} us"
    # Carries on at its rate, no burst: the skipped deadlines are not run afterwards. Judged on
    # the loop's own numbers (ticks against its uptime), so a starved machine (fewer ticks) passes
    # and a catch-up burst (more ticks than the rate allows) fails.
    t0 = _loop(server)
    t1 = wait_until(
        lambda: (loop := _loop(server))["uptime_s"] - t0["uptime_s"] >= 1.0 and loop,
        what="one more second of the loop's time",
    )
    ticks = t1["ticks"] - t0["ticks"]
    allowed = t1["rate_hz"] * (t1["uptime_s"] - t0["uptime_s"]) + 5
    assert 0 < ticks <= allowed, f"{ticks} ticks in a window with room for {allowed:.0f}"
    safety = server.health()["safety"]
    assert safety["state"] == "ok", f"one slow tick is not a fault: {safety} {t1}"

    # Persistent overrun: every tick 10 ms long at 250 Hz, until the loop gives up.
    flag.write_text(f"every {PERSISTENT_TICK_S}")
    try:
        health = wait_until(
            lambda: (h := server.health())["safety"]["state"] != "ok" and h,
            what="the persistent overrun to trip the supervisor",
        )
    finally:
        flag.unlink()
    persistent = health["loop"]["missed_deadlines"] - t1["missed_deadlines"]
    print(f"persistent overrun: {persistent} missed; safety {health['safety']['state']}")
    # server.control.loop.OverrunWatch: over half the deadlines of 1 s missed -> latched trip
    assert persistent >= 0.5 * RATE_HZ, f"tripped after only {persistent} missed deadlines"
    assert "loop_overrun" in health["safety"]["faults"], health["safety"]
