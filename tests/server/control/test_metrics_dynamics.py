"""Lag, settling time and the divergence detector against signals with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.control.metrics import divergence, settling_time, transparency, xcorr_lag

T = np.arange(0.0, 8.0, 0.01)


def test_lag_of_a_delayed_signal() -> None:
    ref = np.sin(2 * np.pi * 0.3 * T) + 0.3 * np.sin(2 * np.pi * 0.77 * T)
    for delay_s in (0.0, 0.25, 0.6):
        k = round(delay_s / 0.01)
        follower = np.concatenate([np.full(k, ref[0]), ref[: T.size - k]])
        assert xcorr_lag(T, ref, follower) == pytest.approx(delay_s, abs=0.011)
    # a display that leads is a negative lag
    assert xcorr_lag(T, np.roll(ref, 30), ref) == pytest.approx(-0.3, abs=0.011)
    assert math.isnan(xcorr_lag(T, np.ones(T.size), ref))


def test_settling_of_an_exponential() -> None:
    # e = 5 exp(-t/0.4): band max(0.25, 0.5) = 0.5 C is entered at t = 0.4 ln 10 = 0.921 s
    e = 5.0 * np.exp(-T / 0.4)
    assert settling_time(T, e) == pytest.approx(0.4 * math.log(10), abs=0.011)
    assert settling_time(T, np.zeros(T.size)) == 0.0
    assert settling_time(T, 1.0 + 0 * T) == math.inf  # never inside 0.25 C


def test_divergence_detector() -> None:
    robot = 25.0 + 7.0 * np.exp(-T / 0.5)
    assert divergence(T, robot + 0.2, robot) == ""  # settled copy: stable
    assert divergence(T, 32 - 1.0 * T, robot).startswith("drift")
    osc = robot + 1.0 * np.sin(2 * np.pi * 2.0 * T)
    assert divergence(T, osc, robot).startswith("oscillation")
    grow = robot + 0.05 * np.exp(T / 1.2) * np.sin(2 * np.pi * 0.4 * T)
    assert divergence(T, grow, robot) != ""
    assert divergence(T[:100], 32 - 5 * T[:100], robot[:100]) == ""  # too short to judge


def test_transparency_reports_the_new_keys_and_unstable_runs() -> None:
    robot = 25.0 + 7.0 * np.exp(-T / 0.5)
    contact = T > 1.0
    good = transparency(T, robot, robot, 0 * T, 0 * T, contact)
    assert good["stable"] is True and good["divergence"] == ""
    assert good["lag_s"] == pytest.approx(0.0, abs=0.011)
    bad = transparency(T, robot + np.sin(2 * np.pi * 2 * T), robot, 0 * T, 0 * T, contact)
    assert bad["stable"] is False and str(bad["divergence"]).startswith("oscillation")
