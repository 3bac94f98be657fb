"""Loop overrun, made on purpose: a slow tick is counted and reported; a persistent one is safe.

The real server runs with a controller that sleeps on demand (tests/reliability/
slow_controller.py, through `LoopSpec.controller_factory`). One 200 ms tick must show up in
`/api/health` as missed deadlines (~200 at 1 kHz) and an overrun — and the loop must carry on at
its rate afterwards (skipped deadlines are not run in a burst). Every tick 4 ms late for 2 s at
1 kHz (the loop can no longer keep its rate) must put the drive in the safe state.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.reliability.serverproc import ServerProcess, free_port, require_serve


@pytest.fixture
def slow_server(tmp_path: Path) -> Iterator[tuple[ServerProcess, Path]]:
    require_serve()
    flag = tmp_path / "slow"
    proc = ServerProcess(
        data_dir=tmp_path / "data",
        port=free_port(),
        module="tests.reliability.slow_controller",
        env={"TELETHERM_TEST_SLOW_FILE": str(flag), "TELETHERM_COUPLING": "flux-temperature"},
    )
    try:
        yield proc.start(timeout_s=90), flag
    finally:
        proc.stop()
        proc.kill()


def _loop(server: ServerProcess) -> dict[str, float]:
    return dict(server.health()["loop"])  # type: ignore[arg-type]


def _wait_ticks(server: ServerProcess, n: int, timeout_s: float = 10.0) -> None:
    start = _loop(server)["ticks"]
    end = time.monotonic() + timeout_s
    while _loop(server)["ticks"] < start + n and time.monotonic() < end:
        time.sleep(0.05)


def test_slow_tick_counted_reported_and_persistent_overrun_goes_safe(slow_server) -> None:
    server, flag = slow_server
    _wait_ticks(server, 500)
    # This machine's own miss rate now (a loaded CI machine starves a SCHED_OTHER loop).
    b0 = _loop(server)
    time.sleep(1.0)
    before = _loop(server)
    base_missed = before["missed_deadlines"] - b0["missed_deadlines"]
    flag.write_text("once 0.2")
    end = time.monotonic() + 10
    while flag.exists() and time.monotonic() < end:
        time.sleep(0.02)
    assert not flag.exists(), "the slow tick never ran"
    time.sleep(0.6)  # the health stats are published every 0.25 s
    after = _loop(server)
    missed = after["missed_deadlines"] - before["missed_deadlines"]
    overruns = after["overruns"] - before["overruns"] if "overruns" in after else None
    print(
        f"one 200 ms tick: {missed} missed deadlines, {overruns} overruns, max lateness "
        f"{after['lateness_us']['max']:.0f} us"
    )
    assert missed >= 150, f"a 200 ms tick at {after['rate_hz']} Hz counted {missed} missed"
    assert overruns is None or overruns >= 1
    assert after["lateness_us"]["max"] >= 150_000 or missed >= 150
    # Carries on at its rate, no burst: the next second has (almost) no new misses.
    t_ticks0 = _loop(server)
    time.sleep(1.0)
    t_ticks1 = _loop(server)
    later_missed = t_ticks1["missed_deadlines"] - t_ticks0["missed_deadlines"]
    assert later_missed < base_missed + 0.1 * t_ticks1["rate_hz"], (later_missed, base_missed)
    assert server.health()["safety"]["state"] == "ok", "one slow tick is not a fault"

    # Persistent overrun: every tick 4 ms late at 1 kHz for 2 s.
    flag.write_text("every 0.004")
    time.sleep(2.0)
    health = server.health()
    flag.unlink()
    persistent = health["loop"]["missed_deadlines"] - t_ticks1["missed_deadlines"]
    print(f"persistent overrun: {persistent} missed in 2 s; safety {health['safety']['state']}")
    assert persistent > 500, "the slow controller did not slow the loop"  # of ~2000 deadlines
    # server.control.loop.OverrunWatch: over half the deadlines of 1 s missed -> latched trip
    assert health["safety"]["state"] != "ok", health["safety"]
    assert "loop_overrun" in health["safety"]["faults"], health["safety"]
