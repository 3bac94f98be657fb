"""The spin window is chosen from the measured oversleep of `sleep` (fake clock)."""

from __future__ import annotations

import numpy as np
import pytest

from server.control.loop import SpinWindow, run_periodic
from tests.server.runtime.test_loop import FakeClock


def test_the_spin_covers_the_measured_oversleep_and_no_more() -> None:
    spin = SpinWindow(200e-6, 1000.0, window_s=1.0)
    rng = np.random.default_rng(1)
    for x in rng.uniform(5e-6, 30e-6, 1000):
        spin.observe(float(x))
    assert spin.s == 200e-6  # unchanged until asked, in a tick's slack
    chosen = spin.update()
    assert chosen == pytest.approx(30e-6 + 10e-6, abs=1e-6)  # p99.9 + 10 us margin
    for _ in range(1000):
        spin.observe(5e-3)  # a machine whose sleeps overshoot by 5 ms: capped at the maximum
    assert spin.update() == 200e-6
    for _ in range(1000):
        spin.observe(0.0)
    assert spin.update() == 20e-6  # and never below the minimum


def test_a_fixed_spin_stays() -> None:
    spin = SpinWindow(200e-6, 1000.0, window_s=1.0, adapt=False)
    for _ in range(2000):
        spin.observe(1e-6)
    assert spin.update() == 200e-6


def test_the_scheduler_feeds_it_and_then_sleeps_to_the_chosen_spin() -> None:
    clock = FakeClock()

    def oversleep(seconds: float) -> None:
        clock.sleep(seconds + 25e-6)  # every sleep returns 25 us late

    spin = SpinWindow(200e-6, 1000.0, window_s=0.2)

    def tick(k: int, deadline: float, now: float, late_us: float) -> float:
        clock.t += 0.3e-3
        return 300.0

    run_periodic(
        1000.0,
        tick,
        lambda: False,
        clock=clock,
        sleep=oversleep,
        max_ticks=300,
        t0=100.0,
        spin=spin,
        after_tick=(lambda slack: spin.update(),),
    )
    assert spin.n == 300  # one oversleep per tick (each slept: 300 us of work, 1 ms period)
    assert spin.s == pytest.approx(35e-6, abs=1e-6)
    # now it asks to sleep to 35 us before the deadline (1000 - 300 - 35 us), and sleeps 25 more
    assert clock.sleeps[-1] == pytest.approx(1e-3 - 0.3e-3 - 35e-6 + 25e-6, abs=2e-6)
