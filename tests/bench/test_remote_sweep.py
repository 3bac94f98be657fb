"""bench/remote_sweep.py's figures of one trial, against synthetic traces with known answers."""

from __future__ import annotations

import math

import numpy as np

from bench.remote_sweep import onset_s, q2_j, rising_edge_s, trial_figures

RATE_HZ = 200.0


def _t(seconds: float = 6.0) -> np.ndarray:
    return np.arange(0.0, seconds, 1.0 / RATE_HZ)


def test_q2_removes_the_baseline_and_integrates_two_seconds_from_the_touch() -> None:
    t = _t()
    # a 0.2 W baseline all along, 0.5 W more from the touch at 1 s: Q2 = 0.5 W x 2 s = 1 J
    phi = 0.2 + np.where(t >= 1.0, 0.5, 0.0)
    assert math.isclose(q2_j(t, phi, 1.0), 1.0, rel_tol=0.01)
    # the flux after the window (t > 3 s) is not counted
    phi2 = phi + np.where(t >= 3.05, 10.0, 0.0)
    assert math.isclose(q2_j(t, phi2, 1.0), 1.0, rel_tol=0.01)


def test_q2_is_nan_without_a_baseline() -> None:
    t = _t()
    assert math.isnan(q2_j(t, np.zeros_like(t), 0.0))


def test_onset_is_when_the_display_is_0p3_c_away() -> None:
    t = _t()
    # display at 32 C, from the touch at 1 s it cools at 1 C/s after 0.25 s of nothing
    display = 32.0 - np.clip(t - 1.25, 0.0, None)
    assert abs(onset_s(t, display, 1.0) - 0.56) < 0.02  # 20 ms trailing mean: +10 ms
    assert onset_s(t, np.full_like(t, 32.0), 1.0) == math.inf


def test_rising_edge_and_trial_figures() -> None:
    t = _t()
    contact = (t >= 1.5) & (t < 4.5)
    assert rising_edge_s(t, contact.astype(float)) == t[np.argmax(contact)]
    assert rising_edge_s(t, np.zeros_like(t)) is None
    display = 32.0 - 3.0 * (1 - np.exp(-np.clip(t - 1.6, 0.0, None) / 0.5)) * (t < 4.5)
    master = {
        "t_s": t,
        "T_display_c": display,
        "T_robot_c": display,
        "phi_master_w": 0.1 + 0.4 * contact,
        "phi_slave_w": 0.4 * contact,
        "contact": contact.astype(float),
    }
    f = trial_figures(master, 1.5)
    assert f["in_limits"] and f["no_growth"]
    assert math.isclose(f["q2_j"], 0.8, rel_tol=0.02)
    master["T_display_c"] = np.where(t > 2.0, 44.0, display)  # above the 43 C display limit
    assert not trial_figures(master, 1.5)["in_limits"]
