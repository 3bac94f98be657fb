"""Analysis against textbook values and known generating parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.experiments import analysis as A


def test_dprime_textbook_values() -> None:
    # Macmillan & Creelman (2005), Table A5.1 / worked examples: H .8, F .2 -> d' 1.68
    assert A.dprime_yes_no(80, 100, 20, 100) == pytest.approx(1.683, abs=1e-3)
    # H .84, F .16 -> ~1.99 (z(.84) = 0.994)
    assert A.dprime_yes_no(84, 100, 16, 100) == pytest.approx(1.989, abs=1e-3)
    assert A.criterion_yes_no(80, 100, 20, 100) == pytest.approx(0.0, abs=1e-12)
    # 2AFC: Pc .76 -> d' = sqrt(2) * z(.76) = 1.0 (Macmillan & Creelman ch. 7)
    assert A.dprime_2afc(76, 100) == pytest.approx(math.sqrt(2) * 0.7063, abs=1e-3)
    # m-AFC with m = 2 must agree with the 2AFC formula
    assert A.dprime_nafc(0.76, 2) == pytest.approx(A.dprime_2afc(76, 100), abs=1e-3)
    # m-AFC: the d' found must give back Pc by an independent quadrature of Green & Swets'
    # integral Pc = int phi(x - d') Phi(x)^(m-1) dx (4AFC Pc .5 -> d' 0.84)
    from scipy import integrate, stats

    for m, pc in ((3, 0.6), (4, 0.5), (8, 0.7)):
        d = A.dprime_nafc(pc, m)
        back = integrate.quad(
            lambda x, d=d, m=m: stats.norm.pdf(x - d) * stats.norm.cdf(x) ** (m - 1), -12, 12
        )[0]
        assert back == pytest.approx(pc, abs=1e-4)
    assert A.dprime_nafc(0.5, 4) == pytest.approx(0.837, abs=0.005)


def test_dprime_corrections_for_perfect_rates() -> None:
    # 1/(2N): H 20/20 -> 1 - 1/40 = 0.975 (z 1.960); F 0/20 -> 0.025 (z -1.960)
    assert A.dprime_yes_no(20, 20, 0, 20) == pytest.approx(2 * 1.95996, abs=1e-4)
    # log-linear (Hautus 1995): (20.5/21, 0.5/21)
    h, f = 20.5 / 21, 0.5 / 21
    from scipy.stats import norm

    assert A.dprime_yes_no(20, 20, 0, 20, "loglinear") == pytest.approx(norm.ppf(h) - norm.ppf(f))
    assert math.isfinite(A.dprime_2afc(50, 50))
    with pytest.raises(ValueError):
        A.dprime_yes_no(1, 0, 0, 1)


def test_percent_correct_and_wilson() -> None:
    rows = [{"condition": "a", "correct": i < 8} for i in range(10)]
    rows += [
        {"condition": "b", "correct": True},
        {"condition": "b", "correct": None},
        {"condition": "a", "correct": True, "practice": True},
    ]
    pc = A.percent_correct(rows)
    assert pc["a"]["n"] == 10 and pc["a"]["p"] == 0.8 and pc["b"]["n"] == 1
    lo, hi = pc["a"]["ci95"]
    assert lo == pytest.approx(0.4902, abs=1e-3) and hi == pytest.approx(0.9433, abs=1e-3)


def test_confusion_matrix() -> None:
    labels, m = A.confusion_matrix(
        ["cu", "cu", "oak", "oak", "oak"], ["cu", "oak", "oak", "oak", "cu"], ["cu", "oak"]
    )
    assert labels == ["cu", "oak"]
    assert m.tolist() == [[1, 1], [1, 2]]


@pytest.mark.slow  # a Monte-Carlo of fits
@pytest.mark.parametrize("family", ["logistic", "normal", "weibull"])
def test_fit_recovers_known_parameters(family: A.Family) -> None:
    rng = np.random.default_rng(42)
    alpha, beta, guess, lapse = (
        (5.0, 1.0, 0.5, 0.02) if family != "weibull" else (5.0, 3.0, 0.5, 0.02)
    )
    x = np.linspace(2.0, 8.0, 7) if family != "weibull" else np.linspace(1.5, 9.0, 7)
    n = np.full(x.shape, 400)
    k = rng.binomial(n, A.psi(family, x, alpha, beta, guess, lapse))
    fit = A.fit_psychometric(x, k, n, family=family, guess=0.5, bootstrap=100, seed=1)
    assert fit.alpha == pytest.approx(alpha, rel=0.05)
    assert fit.beta == pytest.approx(beta, rel=0.25)
    assert 0.0 <= fit.lapse <= A.LAPSE_MAX
    lo, hi = fit.ci95["alpha"]
    assert lo < alpha < hi and hi - lo < 1.0


def test_fit_logistic_threshold_definition() -> None:
    fit = A.PsychometricFit("logistic", 3.0, 0.5, 0.5, 0.0, 0.0, 0)
    assert fit.threshold(0.5) == 3.0
    assert fit.threshold(0.75) == pytest.approx(3.0 + 0.5 * math.log(3))
    w = A.PsychometricFit("weibull", 2.0, 3.0, 0.5, 0.0, 0.0, 0)
    assert A.core("weibull", w.threshold(0.8), 2.0, 3.0) == pytest.approx(0.8)


def test_reversals_and_thresholds() -> None:
    track = [10, 8, 6, 7, 7, 6, 7]
    assert A.track_reversals(track) == [6, 7, 6]
    assert A.staircase_threshold([6, 7, 6, 8], n_last=2) == 7.0
    assert A.staircase_threshold([10, 1000], geometric=True) == pytest.approx(100.0)
    rows = [
        {"condition": "cold", "value": 30.8, "outcome": "stopped"},
        {"condition": "cold", "value": 31.2, "outcome": "stopped"},
        {"condition": "warm", "value": None, "outcome": "cutoff"},
        {"condition": "warm", "value": 33.5, "outcome": "stopped"},
    ]
    q = A.qst_thresholds(rows, 32.0)
    assert q["cold"]["threshold_c"] == pytest.approx(1.0) and q["cold"]["n"] == 2
    assert q["warm"]["cutoffs"] == 1 and q["warm"]["threshold_c"] == pytest.approx(1.5)
