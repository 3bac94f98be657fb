"""Ranked material candidates, with probabilities, from an effusivity posterior.

Each catalogue material is a hypothesis "the object's 1/e is w_m, give or take the catalogue's own
spread" (handbook values of one named material scatter by ~10 %: Callister vs Incropera in
REFERENCES sec. 1). A contact's estimator posterior is Gaussian in log w (w = 1/e), so the
evidence for material m is N(log w_m; log w_hat, s^2 + rel_sd^2), s = sd(w)/w. One more
hypothesis, "unknown", spreads its prior log-uniformly over 10..1e5 W s^0.5 m^-2 K^-1: it wins
when the data pin e down far from every catalogue entry. Bayes' rule with a uniform prior over
materials does the rest.

This is honest about what thermal cues cannot separate: copper and aluminum differ by ~1.5x in e,
marble and granite by 5 %, oak/PVC and pine/rubber by 3-5 %; their probabilities split rather
than a confident wrong answer.

A library is a plain tuple of `Candidate`s: the catalogue (`catalogue_library`) or a lab's own
calibrated objects (`library_from_json`). Imports: numpy, the material catalogue, the estimator.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from drivers.sim.materials import MATERIALS, Material
from server.identification.estimator import EffusivityEstimate

UNKNOWN = "unknown"

FloatArray = NDArray[np.float64]

#: Odds (best : other) under which another candidate counts as a look-alike of the best.
LOOKALIKE_ODDS = 4.0

#: Relative spread of a lab's own calibrated objects (each object's e measured, e.g. by touching
#: it under a known object temperature: ~1-2 % repeatability, docs/identification.md), against
#: the ~8 % of handbook values for a named material.
CALIBRATED_REL_SD = 0.02

#: Groups reported in accuracies (`Material.group`); "tissue" (the operator's skin) is no object.
OBJECT_GROUPS = ("metal", "stone_glass", "polymer", "wood", "foam")


@dataclass(frozen=True, slots=True)
class Candidate:
    """One object class the classifier can name: effusivity (W s^0.5 m^-2 K^-1) and its spread."""

    name: str
    group: str
    effusivity: float
    rel_sd: float = 0.08

    def __post_init__(self) -> None:
        if not (math.isfinite(self.effusivity) and self.effusivity > 0):
            raise ValueError(f"{self.name}: effusivity must be positive, got {self.effusivity!r}")
        if not (math.isfinite(self.rel_sd) and 0 < self.rel_sd < 1):
            raise ValueError(f"{self.name}: rel_sd must be in (0, 1), got {self.rel_sd!r}")


@dataclass(frozen=True, slots=True)
class Ranked:
    """A candidate with its posterior probability."""

    name: str
    group: str
    probability: float
    effusivity: float | None

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "group": self.group,
            "probability": round(self.probability, 4),
            "effusivity": None if self.effusivity is None else round(self.effusivity, 1),
        }


@dataclass(frozen=True, slots=True)
class Classification:
    """Ranked candidates (best first, "unknown" among them) and the group probabilities."""

    candidates: tuple[Ranked, ...]
    groups: dict[str, float]

    @property
    def best(self) -> Ranked:
        return self.candidates[0]

    @property
    def lookalikes(self) -> tuple[str, ...]:
        """Candidates this contact cannot tell from the best: posterior odds against them under
        `LOOKALIKE_ODDS` (e.g. oak and PVC, 4 % apart in e, unless T0 is known; copper and
        aluminum when the interface resistance dominates). Best first is not repeated."""
        top = self.candidates[0]
        if top.name == UNKNOWN or top.probability <= 0:
            return ()
        return tuple(
            c.name
            for c in self.candidates[1:]
            if c.name != UNKNOWN and c.probability * LOOKALIKE_ODDS >= top.probability
        )

    @property
    def best_group(self) -> str:
        return max(self.groups, key=lambda g: self.groups[g])

    def probability(self, name: str) -> float:
        return next((c.probability for c in self.candidates if c.name == name), 0.0)


def catalogue_library(
    materials: Iterable[Material] | None = None, rel_sd: float = 0.08
) -> tuple[Candidate, ...]:
    """Every object material of the catalogue (skin excluded) as a candidate."""
    source = MATERIALS.values() if materials is None else materials
    return tuple(
        Candidate(m.name, m.group, m.effusivity, rel_sd) for m in source if m.group != "tissue"
    )


def library_from_json(path: Path) -> tuple[Candidate, ...]:
    """A lab's own objects: `[{"name", "group", "effusivity", "rel_sd"?}, ...]`."""
    try:
        rows = json.loads(Path(path).read_text())
        return tuple(
            Candidate(
                str(r["name"]),
                str(r["group"]),
                float(r["effusivity"]),
                float(r.get("rel_sd", 0.08)),
            )
            for r in rows
        )
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a candidate library ({exc})") from exc


class Classifier:
    """Posterior over a library's candidates plus "unknown", from an `EffusivityEstimate`."""

    def __init__(
        self,
        library: Sequence[Candidate] | None = None,
        unknown_prior: float = 0.05,
        e_range: tuple[float, float] = (10.0, 1e5),
        bad_fit_chi2: float = 50.0,
        min_lift: float = 2.0,
    ) -> None:
        """`min_lift`: unless the data raise some candidate's probability to this multiple of
        its prior, the answer is "unknown" (a contact with no contrast; a face held at one
        temperature while T0 is unknown)."""
        self.library = tuple(library) if library is not None else catalogue_library()
        if not self.library:
            raise ValueError("empty candidate library")
        if not 0 < unknown_prior < 1:
            raise ValueError("unknown_prior must be in (0, 1)")
        self.unknown_prior = unknown_prior
        self.bad_fit_chi2 = bad_fit_chi2
        self.min_lift = min_lift
        self._log_w = np.array([-math.log(c.effusivity) for c in self.library])
        self._rel_sd = np.array([c.rel_sd for c in self.library])
        # "unknown": log-uniform in e over e_range, i.e. uniform in log w.
        self._log_grid = np.linspace(-math.log(e_range[1]), -math.log(e_range[0]), 800)

    def _gaussian_evidence(self, est: EffusivityEstimate) -> tuple[FloatArray, float]:
        """Evidence of each candidate and of "unknown" for a Gaussian posterior in log w (the
        estimator's Laplace fit is in log w); a candidate's spread adds in quadrature."""
        log_hat, s = math.log(est.w_mean), max(est.relative_uncertainty, 1e-6)
        var = s**2 + self._rel_sd**2
        like = np.exp(-0.5 * (self._log_w - log_hat) ** 2 / var) / np.sqrt(2 * math.pi * var)
        g = np.exp(-0.5 * ((self._log_grid - log_hat) / s) ** 2) / (math.sqrt(2 * math.pi) * s)
        like_unknown = float(np.trapezoid(g, self._log_grid)) / (
            self._log_grid[-1] - self._log_grid[0]
        )
        return like, like_unknown

    def _profile_evidence(
        self, grid_log_e: FloatArray, dchi2: FloatArray
    ) -> tuple[FloatArray, float]:
        """The same from a profile likelihood exp(-dchi2/2) over log e (broad posteriors): each
        candidate's spread by 3-point Gauss-Hermite, "unknown" as the likelihood's mean over its
        log-uniform range. Relative likelihoods for both, so their ratio is what counts."""
        lik = np.exp(-0.5 * np.asarray(dchi2))

        def at(log_e: FloatArray) -> FloatArray:
            return np.interp(log_e, grid_log_e, lik)

        log_e, h = -self._log_w, math.sqrt(3.0) * self._rel_sd
        like = (at(log_e - h) + 4.0 * at(log_e) + at(log_e + h)) / 6.0
        unknown = at(-self._log_grid)
        like_unknown = float(np.trapezoid(unknown, self._log_grid)) / (
            self._log_grid[-1] - self._log_grid[0]
        )
        return like, like_unknown

    def classify_nothing(self) -> Classification:
        """The answer when a contact could not be fitted at all: "unknown" with certainty."""
        ranked = [Ranked(UNKNOWN, UNKNOWN, 1.0, None)] + [
            Ranked(c.name, c.group, 0.0, c.effusivity) for c in self.library
        ]
        return Classification(tuple(ranked), {UNKNOWN: 1.0})

    def classify(self, est: EffusivityEstimate) -> Classification:
        if not (est.w_mean > 0 and math.isfinite(est.w_sd)):
            return self.classify_nothing()
        if est.profile_log_e is not None and est.profile_dchi2 is not None:
            like, like_unknown = self._profile_evidence(est.profile_log_e, est.profile_dchi2)
        else:
            like, like_unknown = self._gaussian_evidence(est)
        prior_m = (1.0 - self.unknown_prior) / len(self.library)
        joint = np.append(like * prior_m, like_unknown * self.unknown_prior)
        total = float(joint.sum())
        post = (
            joint / total
            if total > 0 and math.isfinite(total) and est.chi2_per_dof <= self.bad_fit_chi2
            # A bad fit: the contact does not look like a semi-infinite body at all.
            else np.append(np.zeros(len(self.library)), 1.0)
        )
        if float(post[:-1].max()) < min(self.min_lift * prior_m, 0.5):
            # The data hardly moved any candidate off its prior (no contrast; or a face held
            # at one temperature with T0 unknown): naming the argmax would present a coin toss
            # as an answer.
            post = np.append(np.zeros(len(self.library)), 1.0)
        ranked = [
            Ranked(c.name, c.group, float(p), c.effusivity)
            for c, p in zip(self.library, post[:-1], strict=True)
        ]
        ranked.append(Ranked(UNKNOWN, UNKNOWN, float(post[-1]), None))
        ranked.sort(key=lambda r: -r.probability)
        groups: dict[str, float] = {}
        for r in ranked:
            groups[r.group] = groups.get(r.group, 0.0) + r.probability
        return Classification(tuple(ranked), groups)
