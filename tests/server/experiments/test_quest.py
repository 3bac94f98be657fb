"""QUEST against its defining equations and a simulated Weibull observer."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from server.experiments.quest import Quest, QuestError


def test_threshold_is_where_p_equals_p_threshold() -> None:
    q = Quest(start_val=0.0, start_sd=1.0, p_threshold=0.82, beta=3.5, delta=0.01, gamma=0.5)
    assert float(q.p_correct(1.3, 1.3)) == pytest.approx(0.82, abs=1e-12)
    # far above threshold: 1 - delta*(1-gamma); far below: the guess rate gamma
    assert float(q.p_correct(10.0, 0.0)) == pytest.approx(1 - 0.01 * 0.5)
    assert float(q.p_correct(-10.0, 0.0)) == pytest.approx(0.5, abs=1e-9)


def test_prior_only_and_one_answer_by_hand() -> None:
    q = Quest(start_val=0.0, start_sd=0.5, grain=0.001, n_trials=5)
    assert q.quantile() == pytest.approx(0.0, abs=1e-3)
    assert q.sd() == pytest.approx(0.5, rel=1e-3)
    x = q.next_intensity()
    q.add_response(True)
    # Bayes by hand on an independent fine grid: posterior ∝ N(0, 0.5) * p(x; T)
    t = np.linspace(-5, 5, 200001)
    post = np.exp(-0.5 * (t / 0.5) ** 2) * q.p_correct(x, t)
    post /= post.sum()
    assert q.mean() == pytest.approx(float(np.sum(post * t)), abs=2e-3)
    assert q.mean() < 0.0  # a right answer makes a lower threshold likelier


def test_log_axis_and_misuse() -> None:
    q = Quest(start_val=1000.0, start_sd=0.3, log10_axis=True, n_trials=2)
    assert q.next_intensity() == pytest.approx(1000.0, rel=1e-2)
    with pytest.raises(QuestError):
        q.next_intensity()
    q.add_response(False)
    assert q.next_intensity() > 1000.0
    with pytest.raises(QuestError):
        Quest(start_val=0.0, start_sd=1.0, p_threshold=0.4)  # below the guess rate
    with pytest.raises(QuestError):
        Quest(start_val=0.0, start_sd=1.0, n_trials=None)


def test_converges_on_a_simulated_observers_threshold() -> None:
    true_t = 0.7
    rng = random.Random(1983)
    estimates = []
    for _ in range(60):
        q = Quest(start_val=0.0, start_sd=1.0, n_trials=60, grain=0.01)
        while not q.finished:
            x = q.next_intensity()
            q.add_response(rng.random() < float(q.p_correct(x, true_t)))
        estimates.append(q.mean())
    assert sum(estimates) / len(estimates) == pytest.approx(true_t, abs=0.05)
    spread = math.sqrt(sum((e - true_t) ** 2 for e in estimates) / len(estimates))
    assert spread < 0.25


def test_stop_interval() -> None:
    q = Quest(start_val=0.0, start_sd=1.0, n_trials=None, stop_interval=0.6)
    rng = random.Random(0)
    n = 0
    while not q.finished and n < 500:
        x = q.next_intensity()
        q.add_response(rng.random() < float(q.p_correct(x, 0.2)))
        n += 1
    lo, hi = q.credible_interval()
    assert q.finished and hi - lo < 0.6 and n < 500
