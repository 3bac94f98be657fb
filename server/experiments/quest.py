"""QUEST: Bayesian adaptive thresholds (Watson & Pelli 1983), PsychoPy `QuestHandler` semantics.

The observer's psychometric function is a Weibull on the intensity axis x (which should be a log
axis, e.g. log10 effusivity; `log10_axis=True` does the conversion for the caller):

    p(x; T) = delta*gamma + (1 - delta) * (1 - (1 - gamma) * exp(-10^(beta * (x - T + x_T))))

with guess rate `gamma` (0.5 for 2AFC), lapse `delta`, slope `beta`, and x_T chosen so that
p(T; T) = p_threshold (Watson & Pelli 1983, eq. 1; Pelli's QuestCreate):

    x_T = log10(-ln q) / beta,  q = (1 - (p_threshold - delta*gamma)/(1 - delta)) / (1 - gamma).

The threshold T has a Gaussian prior N(start_val, start_sd) on a grid of spacing `grain` spanning
`range` centred on start_val (default: 500 grains, 5.0 at grain 0.01, as PsychoPy's QuestObject
`dim = 500`); each answer multiplies the posterior by p or 1-p. The first trial is at start_val;
each later one at the posterior's `quantile_order` quantile (`method="quantile"`), mean or mode,
clipped to [min_val, max_val]. It stops after `n_trials`, or when the 5-95 % credible interval
is narrower than `stop_interval`.

`quantile_order` is Pelli's optimal quantile (Pelli 1987, "The ideal psychometric procedure",
IOVS 28 (suppl.) 366; Psychtoolbox QuestRecompute; PsychoPy `psychopy/contrib/quest.py`
`recompute`): with pL and pH the psychometric function's lowest and highest values over the
table (x - T in [-dim, dim] grains),

    pE = 1 / (1 + exp((pH ln pH - pL ln pL + (1-pH) ln(1-pH) - (1-pL) ln(1-pL)) / (pL - pH)))
    quantile_order = (pE - pL) / (pH - pL)

which is 0.59 for the 2AFC defaults (gamma 0.5, delta 0.01, beta 3.5; tests/.../test_quest.py).
The quantile is read as PsychoPy does: the running sum of the posterior on the grid, linearly
interpolated; a response's likelihood is taken at its intensity rounded to the grid (PsychoPy's
table look-up, `update`).

Matches PsychoPy's `QuestHandler` (psychopy/data/staircase.py) in: defaults (p_threshold 0.82,
beta 3.5, delta 0.01, gamma 0.5, grain 0.01, range 500 grains, method quantile), the first trial
at start_val, the quantile order, mean and mode, clipping to min/max, the stopping rules
(`n_trials` trials, or the 5-95 % interval below `stop_interval`). Deliberate differences:

- `log10_axis`: intensities may be given in linear units and QUEST runs on their log10 (the
  protocol default, server.experiments.definitions; PsychoPy leaves the log to its caller). With
  it, `stop_interval` is a width on the log10 axis.
- x_T (the offset that puts p_threshold at T) is the closed form below, not PsychoPy's linear
  interpolation in its 0.01-grain table (they differ by < 1e-4 on the axis).
- An intensity outside the table is evaluated exactly; PsychoPy clamps it to the table's edge
  and warns that its "pdf will be inexact".
- `estimate()`, the threshold the report gives, is the posterior median with the quantile
  method (the 0.59 quantile places trials, it is not a threshold estimate; Watson & Pelli
  1983 and King-Smith et al. 1994 recommend the mean or median for the final estimate), the
  mean or mode otherwise.

Pure: no clock, no I/O, deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from server.experiments.errors import ExperimentError

#: The grid's size when `range` is not given, in grains (PsychoPy QuestObject: `dim = 500`).
DEFAULT_DIM = 500


class QuestError(ExperimentError):
    """QUEST used out of order or with impossible parameters."""


@dataclass
class Quest:
    start_val: float
    start_sd: float
    p_threshold: float = 0.82
    n_trials: int | None = 40
    stop_interval: float | None = None
    method: Literal["quantile", "mean", "mode"] = "quantile"
    beta: float = 3.5
    delta: float = 0.01
    gamma: float = 0.5
    grain: float = 0.01
    range: float | None = None
    min_val: float | None = None
    max_val: float | None = None
    log10_axis: bool = False  # intensities given/returned in linear units, QUEST works in log10
    name: str = ""

    intensities: list[float] = field(default_factory=list, init=False)
    data: list[int] = field(default_factory=list, init=False)
    finished: bool = field(default=False, init=False)
    _pending: bool = field(default=False, init=False)
    _grid: NDArray[np.float64] = field(init=False, repr=False)
    _log_post: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.start_sd <= 0 or self.grain <= 0 or self.beta <= 0:
            raise QuestError("start_sd, grain and beta must be positive")
        if not (0 <= self.gamma < 1 and 0 <= self.delta < 1):
            raise QuestError("gamma and delta must be in [0, 1)")
        lo_p = self.delta * self.gamma + (1 - self.delta) * self.gamma
        hi_p = self.delta * self.gamma + (1 - self.delta)
        if not lo_p < self.p_threshold < hi_p:
            raise QuestError(f"p_threshold must lie in ({lo_p:.3g}, {hi_p:.3g})")
        if self.n_trials is None and self.stop_interval is None:
            raise QuestError("give n_trials or stop_interval: otherwise it never stops")
        if self.range is not None and self.range <= 0:
            raise QuestError("range must be positive")
        start = self._to_axis(self.start_val)
        # PsychoPy: dim = 2 * ceil(range / grain / 2) (an even number of grains), else 500
        dim = DEFAULT_DIM if self.range is None else 2 * math.ceil(self.range / self.grain / 2)
        self._dim = max(2, int(dim))
        half = self._dim // 2
        self._start_axis = start
        self._grid = start + self.grain * np.arange(-half, half + 1, dtype=np.float64)
        self._log_post = -0.5 * ((self._grid - start) / self.start_sd) ** 2
        edge = self._dim * self.grain  # the psychometric table spans x - T in [-dim, dim] grains
        p_lo, p_hi = (float(v) for v in self.p_correct(np.array([-edge, edge]), 0.0))
        self.quantile_order = pelli_quantile_order(p_lo, p_hi)

    @property
    def x_threshold(self) -> float:
        q = (1 - (self.p_threshold - self.delta * self.gamma) / (1 - self.delta)) / (1 - self.gamma)
        return math.log10(-math.log(q)) / self.beta

    def p_correct(
        self, x: float | NDArray[np.float64], threshold: float | NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """The Weibull above, on the QUEST axis."""
        z = self.beta * (np.asarray(x) - np.asarray(threshold) + self.x_threshold)
        weib = 1 - (1 - self.gamma) * np.exp(-np.power(10.0, np.minimum(z, 300.0)))
        return np.asarray(self.delta * self.gamma + (1 - self.delta) * weib, dtype=np.float64)

    # -- axis conversion ------------------------------------------------------------------------
    def _to_axis(self, value: float) -> float:
        if self.log10_axis:
            if value <= 0:
                raise QuestError("log10_axis needs positive intensities")
            return math.log10(value)
        return float(value)

    def _from_axis(self, x: float) -> float:
        return 10.0**x if self.log10_axis else x

    # -- posterior ------------------------------------------------------------------------------
    def _posterior(self) -> NDArray[np.float64]:
        w = np.exp(self._log_post - self._log_post.max())
        return np.asarray(w / w.sum(), dtype=np.float64)

    def quantile(self, q: float | None = None) -> float:
        """The posterior's q-quantile of the threshold, in caller units (None: the optimal
        `quantile_order`). Read as PsychoPy's QuestObject.quantile: the running sum of the
        posterior over the grid, interpolated where it grows."""
        order = self.quantile_order if q is None else q
        cdf = np.cumsum(self._posterior())
        grows = np.flatnonzero(np.diff(np.concatenate(([-1.0], cdf))) > 0)
        return self._from_axis(float(np.interp(order * cdf[-1], cdf[grows], self._grid[grows])))

    def mean(self) -> float:
        return self._from_axis(float(np.sum(self._posterior() * self._grid)))

    def mode(self) -> float:
        return self._from_axis(float(self._grid[int(np.argmax(self._log_post))]))

    def sd(self) -> float:
        """Posterior SD of the threshold on the QUEST axis."""
        p = self._posterior()
        mu = float(np.sum(p * self._grid))
        return math.sqrt(float(np.sum(p * (self._grid - mu) ** 2)))

    def credible_interval(self, lo: float = 0.05, hi: float = 0.95) -> tuple[float, float]:
        return self.quantile(lo), self.quantile(hi)

    def estimate(self) -> float:
        """The threshold estimate: the posterior median (quantile method), mean or mode."""
        if self.method == "mean":
            return self.mean()
        if self.method == "mode":
            return self.mode()
        return self.quantile(0.5)

    def recommend(self) -> float:
        """Where the next trial goes (before clipping): start_val first, then the posterior's
        optimal quantile (quantile method), mean or mode — PsychoPy's `_intensity`."""
        if not self.data:
            return float(self.start_val)
        if self.method == "mean":
            return self.mean()
        if self.method == "mode":
            return self.mode()
        return self.quantile()

    # -- the handler's two calls ------------------------------------------------------------
    def next_intensity(self) -> float:
        if self.finished:
            raise QuestError(f"QUEST {self.name!r} is finished")
        if self._pending:
            raise QuestError(f"QUEST {self.name!r} is waiting for a response")
        value = self.recommend()
        if self.min_val is not None:
            value = max(self.min_val, value)
        if self.max_val is not None:
            value = min(self.max_val, value)
        self._pending = True
        self.intensities.append(value)
        return value

    def add_response(self, correct: bool | int, intensity: float | None = None) -> None:
        if not self._pending:
            raise QuestError(f"QUEST {self.name!r} has no trial waiting for a response")
        self._pending = False
        if intensity is not None:
            self.intensities[-1] = float(intensity)
        x = self._to_axis(self.intensities[-1])
        # on the grid, as PsychoPy's table look-up (intensity - start rounded to the grain)
        x = self._start_axis + self.grain * round((x - self._start_axis) / self.grain)
        p = np.clip(self.p_correct(x, self._grid), 1e-12, 1 - 1e-12)
        self._log_post = self._log_post + np.log(p if correct else 1 - p)
        self.data.append(1 if correct else 0)
        done = self.n_trials is not None and len(self.data) >= self.n_trials
        if self.stop_interval is not None:
            lo, hi = self.credible_interval()
            width = self._to_axis(hi) - self._to_axis(lo)
            done = done or width < self.stop_interval
        self.finished = done

    def cancel_pending(self) -> None:
        if self._pending:
            self._pending = False
            self.intensities.pop()


def pelli_quantile_order(p_lo: float, p_hi: float, eps: float = 1e-14) -> float:
    """Pelli's (1987) optimal quantile order from the psychometric function's range [pL, pH]
    (Psychtoolbox QuestRecompute; PsychoPy QuestObject.recompute, same `eps`)."""
    lo, hi = p_lo, p_hi
    entropy = (
        hi * math.log(hi + eps)
        - lo * math.log(lo + eps)
        + (1 - hi + eps) * math.log(1 - hi + eps)
        - (1 - lo + eps) * math.log(1 - lo + eps)
    )
    p_e = 1 / (1 + math.exp(entropy / (lo - hi)))
    return (p_e - lo) / (hi - lo)
