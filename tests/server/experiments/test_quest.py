"""QUEST against its defining equations and a simulated Weibull observer."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from server.experiments.quest import Quest, QuestError
from tests.server.experiments.psychopy_quest import QuestObject, handler_intensities

PSYCHOPY_DIM = 500  # QuestObject's grid when `range` is not given


def test_threshold_is_where_p_equals_p_threshold() -> None:
    q = Quest(start_val=0.0, start_sd=1.0, p_threshold=0.82, beta=3.5, delta=0.01, gamma=0.5)
    assert float(q.p_correct(1.3, 1.3)) == pytest.approx(0.82, abs=1e-12)
    # far above threshold: 1 - delta*(1-gamma); far below: the guess rate gamma
    assert float(q.p_correct(10.0, 0.0)) == pytest.approx(1 - 0.01 * 0.5)
    assert float(q.p_correct(-10.0, 0.0)) == pytest.approx(0.5, abs=1e-9)


def test_prior_only_and_one_answer_by_hand() -> None:
    q = Quest(start_val=0.0, start_sd=0.5, grain=0.001, range=5.0, n_trials=5)
    assert q.quantile(0.5) == pytest.approx(0.0, abs=1e-3)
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


def test_quantile_order_is_pellis_059_for_the_2afc_defaults() -> None:
    q = Quest(start_val=0.0, start_sd=1.0)
    assert q.quantile_order == pytest.approx(0.59, abs=0.005)  # issue 14 item 17
    ref = QuestObject(0.0, 1.0, 0.82, 3.5, 0.01, 0.5)
    assert q.quantile_order == pytest.approx(ref.quantileOrder, abs=1e-9)


def test_default_range_is_psychopys_500_grains() -> None:
    q = Quest(start_val=2.0, start_sd=0.3, grain=0.02)
    assert q._grid.size == PSYCHOPY_DIM + 1
    assert q._grid[-1] - q._grid[0] == pytest.approx(PSYCHOPY_DIM * 0.02)
    assert q._grid[PSYCHOPY_DIM // 2] == pytest.approx(2.0)  # centred on the guess


@pytest.mark.parametrize(
    ("params", "seed"),
    [
        ({}, 1),
        ({"p_threshold": 0.75, "beta": 2.0, "delta": 0.02, "grain": 0.02}, 2),
        ({"range": 3.0}, 3),
        ({"gamma": 0.01, "p_threshold": 0.63, "range": 2.0, "grain": 0.005}, 4),
    ],
)
def test_trial_placement_matches_psychopys_quest_handler(params: dict, seed: int) -> None:
    """The same answers give the same intensities as PsychoPy's QuestHandler (quantile method),
    to 1e-3 on the axis (its x_T is interpolated in a 0.01 table; ours is the closed form)."""
    rng = random.Random(seed)
    responses = [int(rng.random() < 0.7) for _ in range(40)]
    start, sd = 0.4, 0.8
    want, ref = handler_intensities(start, sd, responses, **params)
    q = Quest(start_val=start, start_sd=sd, n_trials=None, stop_interval=1e-9, **params)
    got = []
    for r in responses:
        got.append(q.next_intensity())
        q.add_response(r)
    got.append(q.next_intensity())
    np.testing.assert_allclose(got, want, atol=1e-3)
    assert q.mean() == pytest.approx(ref.mean(), abs=1e-3)
    assert q.quantile(0.5) == pytest.approx(ref.quantile(0.5), abs=1e-3)


def test_clipping_matches_psychopy() -> None:
    responses = [1] * 15  # always right: QUEST walks down into the floor
    want, _ = handler_intensities(0.0, 1.0, responses, min_val=-0.5)
    q = Quest(start_val=0.0, start_sd=1.0, n_trials=None, stop_interval=1e-9, min_val=-0.5)
    got = []
    for r in responses:
        got.append(q.next_intensity())
        q.add_response(r)
    np.testing.assert_allclose(got, want[:-1], atol=1e-3)
    assert min(got) == -0.5
