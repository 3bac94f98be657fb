"""QUEST: Bayesian adaptive thresholds (Watson & Pelli 1983), PsychoPy `QuestHandler` semantics.

The observer's psychometric function is a Weibull on the intensity axis x (which should be a log
axis, e.g. log10 effusivity; `log10_axis=True` does the conversion for the caller):

    p(x; T) = delta*gamma + (1 - delta) * (1 - (1 - gamma) * exp(-10^(beta * (x - T + x_T))))

with guess rate `gamma` (0.5 for 2AFC), lapse `delta`, slope `beta`, and x_T chosen so that
p(T; T) = p_threshold (Watson & Pelli 1983, eq. 1; Pelli's QuestCreate):

    x_T = log10(-ln q) / beta,  q = (1 - (p_threshold - delta*gamma)/(1 - delta)) / (1 - gamma).

The threshold T has a Gaussian prior N(start_val, start_sd) on a grid of spacing `grain` spanning
`range` (default 10 prior SDs); each answer multiplies the posterior by p or 1-p. The next
intensity is the posterior's quantile (median by default), mean or mode (`method`), clipped to
[min_val, max_val]. It stops after `n_trials`, or when the 5-95 % credible interval is narrower
than `stop_interval`.

Pure: no clock, no I/O, deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray


class QuestError(Exception):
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
        start = self._to_axis(self.start_val)
        span = self.range if self.range is not None else 10.0 * self.start_sd
        half = max(1, round(span / 2 / self.grain))
        self._grid = start + self.grain * np.arange(-half, half + 1, dtype=np.float64)
        self._log_post = -0.5 * ((self._grid - start) / self.start_sd) ** 2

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

    def quantile(self, q: float = 0.5) -> float:
        """The posterior's q-quantile of the threshold, in caller units."""
        p = self._posterior()
        cdf = np.cumsum(p) - p / 2  # the CDF at the grid points' centres: no half-bin bias
        return self._from_axis(float(np.interp(q, cdf, self._grid)))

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
        if self.method == "mean":
            return self.mean()
        if self.method == "mode":
            return self.mode()
        return self.quantile(0.5)

    # -- the handler's two calls ------------------------------------------------------------
    def next_intensity(self) -> float:
        if self.finished:
            raise QuestError(f"QUEST {self.name!r} is finished")
        if self._pending:
            raise QuestError(f"QUEST {self.name!r} is waiting for a response")
        value = self.estimate()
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
