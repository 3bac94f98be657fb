"""The clock-offset estimate: exact on a symmetric path, within its bound on an asymmetric one,
and the minimum-RTT exchange wins over queued ones."""

from __future__ import annotations

import math
import random

import pytest

from server.remote.clock import ClockEstimator


def exchange(est: ClockEstimator, t1: float, offset: float, out_s: float, back_s: float) -> None:
    """A ping at local t1, `out_s` there and `back_s` back; peer clock = local + offset."""
    t2 = t1 + out_s + offset
    t3 = t2 + 0.0001
    t4 = (t3 - offset) + back_s
    est.add(t1, t2, t3, t4)


def test_symmetric_path_gives_the_exact_offset() -> None:
    est = ClockEstimator()
    exchange(est, 10.0, offset=-3.25, out_s=0.05, back_s=0.05)
    assert est.offset_s == pytest.approx(-3.25, abs=1e-12)
    assert est.rtt_s == pytest.approx(0.1, abs=1e-12)


def test_queueing_is_filtered_by_the_minimum_rtt() -> None:
    rng = random.Random(1)
    est = ClockEstimator(window_s=30.0)
    true = 0.1234
    for k in range(200):
        # 50 ms each way, plus queueing of 0-100 ms on either direction, independently
        exchange(est, k * 0.1, true, 0.05 + rng.expovariate(30), 0.05 + rng.expovariate(30))
    err = abs(est.offset_s - true)
    assert err <= est.error_bound_s
    assert err < 0.002  # a single exchange errs by up to half its asymmetry: ~tens of ms
    assert est.rtt_stats()["min"] == pytest.approx(est.best().rtt_s)  # type: ignore[union-attr]


def test_the_window_forgets_old_exchanges() -> None:
    est = ClockEstimator(window_s=5.0)
    exchange(est, 0.0, 1.0, 0.001, 0.001)  # a very good one, long ago
    for k in range(1, 60):
        exchange(est, k * 0.2, 2.0, 0.01, 0.01)  # the clock stepped: the window follows
    assert est.offset_s == pytest.approx(2.0)


def test_inconsistent_times_are_rejected() -> None:
    est = ClockEstimator()
    assert est.add(1.0, 5.0, 5.0, 0.5) is None  # reply before the request: a stepped clock
    assert est.rejected == 1 and not est.ready and math.isnan(est.offset_s)
