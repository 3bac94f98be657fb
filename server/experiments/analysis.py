"""Analysis of a session: percent correct, confusion matrices, d', psychometric fits, thresholds.

References for the formulas:
- Percent correct with Wilson score intervals (Wilson 1927; Agresti & Coull 1998).
- d' (Green & Swets 1966; Macmillan & Creelman, "Detection Theory: A User's Guide", 2nd ed.
  2005): yes/no d' = z(H) - z(F); 2AFC d' = sqrt(2) z(Pc). Rates of 0 or 1 are corrected by
  1/(2N) (Macmillan & Kaplan 1985: 0 -> 1/(2N), 1 -> 1 - 1/(2N)) or, with
  `correction="loglinear"`, by adding 0.5 to every count (Hautus 1995).
- Psychometric functions psi(x) = gamma + (1 - gamma - lambda) F(x; alpha, beta), with F the
  logistic, Weibull or cumulative normal, fitted by maximum likelihood on binomial counts
  (Wichmann & Hill 2001a), lapse rate bounded to [0, 0.06] (their recommendation); confidence
  intervals by parametric bootstrap, percentile method (Wichmann & Hill 2001b).
- Staircase thresholds: the mean of the last k reversals (Levitt 1971); method-of-limits
  thresholds: the mean |stop temperature - baseline| over the ramps of each direction (QST,
  Rolke et al. 2006). Transparency per trial from `server.control.metrics.transparency`.

Pure functions over arrays and dicts, plus `trial_transparency`, which reads a trial's samples.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special

# scipy.optimize and scipy.stats are imported where used: together ~1.5 s of the server's
# start-up on this machine (issue 14 item 4), for functions that run only when a report is
# asked for. The normal distribution's functions come from scipy.special (ndtr, ndtri).

Family = Literal["logistic", "weibull", "normal"]


def _norm_ppf(p: Any) -> Any:
    """The standard normal's quantile function (scipy.stats.norm.ppf), from scipy.special."""
    return special.ndtri(p)


def _norm_pdf(x: Any) -> Any:
    """The standard normal's density, exp(-x^2/2)/sqrt(2 pi)."""
    return np.exp(-0.5 * np.square(x)) / math.sqrt(2.0 * math.pi)


LAPSE_MAX = 0.06


# -- percent correct and confusion ---------------------------------------------------------
def wilson_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    if n == 0:
        return (math.nan, math.nan)
    z = float(_norm_ppf(0.5 + level / 2))
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def percent_correct(
    rows: Iterable[Mapping[str, Any]], by: str = "condition"
) -> dict[str, dict[str, Any]]:
    """Per value of `by`: n, n_correct, p and its 95 % Wilson interval (scored trials only)."""
    counts: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for row in rows:
        if row.get("practice") or row.get("correct") is None:
            continue
        key = str(row.get(by))
        counts[key][0] += 1
        counts[key][1] += 1 if row["correct"] else 0
    out = {}
    for key, (n, k) in sorted(counts.items()):
        lo, hi = wilson_interval(k, n)
        out[key] = {"n": n, "n_correct": k, "p": k / n, "ci95": [lo, hi]}
    return out


def confusion_matrix(
    presented: Sequence[str], answered: Sequence[str], labels: Sequence[str] | None = None
) -> tuple[list[str], NDArray[np.int64]]:
    """Counts: row = presented, column = answered, in the order of `labels`."""
    if len(presented) != len(answered):
        raise ValueError("presented and answered differ in length")
    names = list(labels) if labels is not None else sorted(set(presented) | set(answered))
    index = {name: i for i, name in enumerate(names)}
    m = np.zeros((len(names), len(names)), dtype=np.int64)
    for p, a in zip(presented, answered, strict=True):
        if p in index and a in index:
            m[index[p], index[a]] += 1
    return names, m


# -- d' ---------------------------------------------------------------------------------------
def _rate(k: float, n: float, correction: str) -> float:
    if n <= 0:
        raise ValueError("a rate needs at least one trial")
    if correction == "loglinear":
        return (k + 0.5) / (n + 1.0)
    if correction != "half":
        raise ValueError("correction must be 'half' (1/(2N)) or 'loglinear'")
    rate = k / n
    if rate <= 0.0:
        return 1.0 / (2.0 * n)
    if rate >= 1.0:
        return 1.0 - 1.0 / (2.0 * n)
    return rate


def dprime_yes_no(
    hits: int, n_signal: int, false_alarms: int, n_noise: int, correction: str = "half"
) -> float:
    """d' = z(H) - z(F), with rates of 0 or 1 corrected (module docstring)."""
    h = _rate(hits, n_signal, correction)
    f = _rate(false_alarms, n_noise, correction)
    return float(_norm_ppf(h) - _norm_ppf(f))


def criterion_yes_no(
    hits: int, n_signal: int, false_alarms: int, n_noise: int, correction: str = "half"
) -> float:
    """c = -(z(H) + z(F)) / 2."""
    h = _rate(hits, n_signal, correction)
    f = _rate(false_alarms, n_noise, correction)
    return float(-(_norm_ppf(h) + _norm_ppf(f)) / 2)


def dprime_2afc(n_correct: int, n: int, correction: str = "half") -> float:
    """d' = sqrt(2) z(Pc) for two-alternative forced choice (unbiased observer)."""
    return float(math.sqrt(2.0) * _norm_ppf(_rate(n_correct, n, correction)))


def dprime_nafc(pc: float, m: int) -> float:
    """d' for m-AFC from proportion correct: solves Pc = int phi(x - d') Phi(x)^(m-1) dx."""
    if m < 2 or not 1.0 / m < pc < 1.0:
        return 0.0 if pc <= 1.0 / m else math.inf

    def pc_of(d: float) -> float:
        x = np.linspace(-10, 10 + d, 4001)
        y = _norm_pdf(x - d) * special.ndtr(x) ** (m - 1)
        return float(np.trapezoid(y, x))

    from scipy import optimize

    return float(optimize.brentq(lambda d: pc_of(d) - pc, 0.0, 12.0))


# -- psychometric functions -------------------------------------------------------------------
def core(family: Family, x: ArrayLike, alpha: float, beta: float) -> NDArray[np.float64]:
    """F(x; alpha, beta) in [0, 1]; alpha is where F = 0.5 (logistic, normal) or 1 - 1/e."""
    xa = np.asarray(x, dtype=float)
    if family == "logistic":
        return np.asarray(special.expit((xa - alpha) / beta), dtype=np.float64)
    if family == "normal":
        return np.asarray(special.ndtr((xa - alpha) / beta), dtype=np.float64)
    if family == "weibull":
        z = np.clip(xa, 0.0, None) / alpha
        return np.asarray(1.0 - np.exp(-(z**beta)), dtype=np.float64)
    raise ValueError(f"unknown family {family!r}")


def psi(
    family: Family, x: ArrayLike, alpha: float, beta: float, guess: float, lapse: float
) -> NDArray[np.float64]:
    return guess + (1.0 - guess - lapse) * core(family, x, alpha, beta)


@dataclass
class PsychometricFit:
    family: Family
    alpha: float
    beta: float
    guess: float
    lapse: float
    log_likelihood: float
    n_trials: int
    ci95: dict[str, tuple[float, float]] = field(default_factory=dict)

    def threshold(self, p_core: float = 0.5) -> float:
        """x where F (the core, without guess and lapse) equals `p_core`."""
        a, b = self.alpha, self.beta
        if self.family == "logistic":
            return a + b * math.log(p_core / (1 - p_core))
        if self.family == "normal":
            return a + b * float(_norm_ppf(p_core))
        return a * (-math.log(1 - p_core)) ** (1 / b)

    def as_dict(self) -> dict[str, Any]:
        return {
            "family": self.family,
            "alpha": self.alpha,
            "beta": self.beta,
            "guess": self.guess,
            "lapse": self.lapse,
            "log_likelihood": self.log_likelihood,
            "n_trials": self.n_trials,
            "threshold": self.threshold(),
            "ci95": {k: list(v) for k, v in self.ci95.items()},
        }


def _nll(
    params: NDArray[np.float64],
    family: Family,
    x: NDArray[np.float64],
    k: NDArray[np.float64],
    n: NDArray[np.float64],
    guess: float | None,
    lapse: float | None,
) -> float:
    alpha, log_beta = params[0], params[1]
    i = 2
    g = guess if guess is not None else params[i]
    i += guess is None
    lam = lapse if lapse is not None else params[i]
    if family == "weibull" and alpha <= 0:
        return 1e12
    p = np.clip(
        psi(family, x, float(alpha), math.exp(log_beta), float(g), float(lam)), 1e-10, 1 - 1e-10
    )
    return float(-np.sum(k * np.log(p) + (n - k) * np.log(1 - p)))


def fit_psychometric(
    x: ArrayLike,
    k: ArrayLike,
    n: ArrayLike,
    family: Family = "logistic",
    guess: float | None = 0.5,
    lapse: float | None = None,
    bootstrap: int = 0,
    seed: int = 0,
) -> PsychometricFit:
    """ML fit to k successes of n at levels x. `guess`/`lapse` None: free (lapse in [0, 0.06])."""
    from scipy import optimize

    xa, ka, na = (np.asarray(v, dtype=float) for v in (x, k, n))
    if not (xa.shape == ka.shape == na.shape) or xa.size < 2:
        raise ValueError("x, k and n need the same shape and at least two levels")
    if np.any(ka > na) or np.any(ka < 0):
        raise ValueError("need 0 <= k <= n")
    span = float(np.ptp(xa)) or 1.0
    start_alpha = float(np.median(xa))
    start = [start_alpha, math.log(span / 4 if family != "weibull" else 2.0)]
    bounds: list[tuple[float | None, float | None]] = [
        (float(xa.min()) - 2 * span, float(xa.max()) + 2 * span),
        (math.log(span * 1e-3) if family != "weibull" else math.log(0.1), math.log(span * 10 + 20)),
    ]
    if family == "weibull":
        bounds[0] = (max(1e-9, float(xa.min()) * 0.1), float(xa.max()) * 3)
    if guess is None:
        start.append(0.05)
        bounds.append((0.0, 0.5))
    if lapse is None:
        start.append(0.01)
        bounds.append((0.0, LAPSE_MAX))

    def solve(
        kk: NDArray[np.float64], starts: Sequence[NDArray[np.float64]] | None = None
    ) -> NDArray[np.float64]:
        if starts is None:
            starts = [
                np.array([a0 if family != "weibull" else max(a0, 1e-6), *start[1:]])
                for a0 in (start_alpha, float(xa.min()) + span / 4, float(xa.max()) - span / 4)
            ]
        best = None
        for p0 in starts:
            res = optimize.minimize(
                _nll,
                p0,
                args=(family, xa, kk, na, guess, lapse),
                method="SLSQP",
                bounds=bounds,
            )
            if best is None or res.fun < best.fun:
                best = res
        assert best is not None
        return np.asarray(best.x, dtype=np.float64)

    params = solve(ka)

    def unpack(p: NDArray[np.float64]) -> tuple[float, float, float, float]:
        i = 2
        g = guess if guess is not None else float(p[i])
        i += guess is None
        lam = lapse if lapse is not None else float(p[i])
        return float(p[0]), math.exp(float(p[1])), float(g), float(lam)

    alpha, beta, g, lam = unpack(params)
    fit = PsychometricFit(
        family, alpha, beta, g, lam, -_nll(params, family, xa, ka, na, guess, lapse), int(na.sum())
    )
    if bootstrap > 0:
        rng = np.random.default_rng(seed)
        p_hat = psi(family, xa, alpha, beta, g, lam)
        draws = []
        for _ in range(bootstrap):
            kk = rng.binomial(na.astype(np.int64), p_hat).astype(float)
            a_b, b_b, g_b, l_b = unpack(solve(kk, [params]))  # from the ML estimate
            t_b = PsychometricFit(family, a_b, b_b, g_b, l_b, 0.0, 0).threshold()
            draws.append((a_b, b_b, t_b, l_b))
        arr = np.asarray(draws)
        for j, name in enumerate(("alpha", "beta", "threshold", "lapse")):
            lo, hi = np.percentile(arr[:, j], [2.5, 97.5])
            fit.ci95[name] = (float(lo), float(hi))
    return fit


# -- thresholds -------------------------------------------------------------------------------
def track_reversals(intensities: Sequence[float]) -> list[float]:
    """Reversal intensities of an up-down track: where the direction of the moves changes."""
    revs: list[float] = []
    last_dir = 0
    for i in range(len(intensities) - 1):
        step = intensities[i + 1] - intensities[i]
        if step == 0:
            continue
        d = 1 if step > 0 else -1
        if last_dir and d != last_dir:
            revs.append(float(intensities[i]))
        last_dir = d
    return revs


def staircase_threshold(
    reversals: Sequence[float], n_last: int = 6, geometric: bool = False
) -> float:
    revs = list(reversals)[-n_last:]
    if not revs:
        return math.nan
    if geometric:
        return float(10 ** np.mean(np.log10(revs)))
    return float(np.mean(revs))


def qst_thresholds(rows: Iterable[Mapping[str, Any]], baseline_c: float) -> dict[str, Any]:
    """Method of limits: mean |stop - baseline| per direction over the stopped ramps."""
    stops: dict[str, list[float]] = defaultdict(list)
    cutoffs: dict[str, int] = defaultdict(int)
    for row in rows:
        direction = str(row.get("condition"))
        if row.get("outcome") == "cutoff":
            cutoffs[direction] += 1
        elif row.get("value") is not None and not row.get("practice"):
            stops[direction].append(abs(float(row["value"]) - baseline_c))
    out = {}
    for direction in sorted(set(stops) | set(cutoffs)):
        vals = stops.get(direction, [])
        out[direction] = {
            "threshold_c": float(np.mean(vals)) if vals else math.nan,
            "sd_c": float(np.std(vals, ddof=1)) if len(vals) > 1 else math.nan,
            "n": len(vals),
            "cutoffs": cutoffs.get(direction, 0),
        }
    return out
