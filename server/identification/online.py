"""Incremental identification: fed the slave's samples as they come, emits one event per contact.

The loop (any rate from 100 Hz) hands each slave sample, or a batch, to `OnlineIdentifier.feed`.
Before contact it keeps the last second of samples to measure the sensor noise; once the contact
switch closes it collects the transient and, every `check_every_s`, re-estimates (`estimator`) and
re-classifies (`classifier`). It decides when the answer is settled (group probability and the best
candidate stable over two checks, after at least `min_after_s`) or at `deadline_s` (1 s: the
issue's "within a second of contact"), and returns the event

    {"type": "identification", "candidates": [...], "effusivity": ..., "uncertainty": ...,
     "after_s": ..., ...}

exactly once per contact. A release before the decision decides with what there is (if at least
`min_after_s` of contact was seen), else drops the contact silently. Never raises on bad samples:
non-finite samples are skipped, and a contact whose data cannot be fitted yields an "unknown".

The object's temperature. The transient pins down the product e (T_face - T0) far better than e
and T0 apart: with the face held near constant temperature the flux is e (T_face - T0)/sqrt(pi t),
whatever the split (bench/identification_limits.py measures it: with T0 unknown, sd(log e) is
~13 % in open loop, ~3 % in the temperature-controlled schemes). A lab that conditions its objects
knows T0 (a plate's set point, a logged room temperature): `set_object_temperature` makes it the
prior of T0 for the contacts that start after it, and every event says which prior it used. A
declaration carries the samples' time it was made at (`from_t_s`): a contact takes the prior in
force at its touch, however far behind the samples the identifier is fed (a worker that lags must
not hand a declaration made after the release to the contact it is still working on).

Holes. `abandon` forgets the contact in progress (no event) and ignores contact samples up to the
next release: after a hole in the samples (dropped batches) a contact whose touch was not seen
must not be taken for a new touch and identified from its middle. The next contact is accepted
only with `MIN_HISTORY_S` of free samples before it (the touch instant and the face's trend are
extrapolated from them).

Bounded cost. `feed_batch` makes at most one intermediate check per batch (a worker catching up
on a backlog feeds one long batch and skips the checks it overtakes), and `decide_now` decides at
once with the samples fed so far (the caller's clock says the answer is due). Each check runs under
a `budget.Budget`: at most `DecisionRule.max_evaluations` forward-model evaluations whatever the
posterior, and, through `expired` (the caller's clock, injected), no new work once the answer is
due: the check then decides with what it has computed (the fits made so far, or the previous
check's estimate) and the event says so (`decided_at_deadline`, `budget`). The clock only cuts a
check that has something to answer with, so a contact is never left with nothing.

Time is a parameter (the samples' own `t_s`); nothing here sleeps or reads a clock. Imports:
numpy and the identification package only.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from server.identification.budget import CUT_DEADLINE, Budget
from server.identification.classifier import UNKNOWN, Classification, Classifier
from server.identification.estimator import (
    FIT_MIN_EVALUATIONS,
    PROFILE_ABOVE,
    PROFILE_COARSE_EVALUATIONS,
    EffusivityEstimate,
    IdentificationError,
    Noise,
    SensorModel,
    Window,
    estimate,
)

#: Free samples a contact needs before its touch after a hole (s): `bin_contact` extrapolates the
#: face temperature and flux at the touch from the 0.1 s before it.
MIN_HISTORY_S = 0.1

#: At most this many declarations are remembered ahead of the samples being fed.
MAX_DECLARATIONS = 64


@dataclass(frozen=True, slots=True)
class DecisionRule:
    """When the online identifier commits to an answer (times in s after contact).

    `max_evaluations`: forward-model evaluations one check may spend (`budget.Budget`; ~0.3 ms
    each). On the simulator's contacts (bench/identification_eval.py, 100-1000 Hz) the first
    check, which also times the touch, spends up to ~1,250 at 100 Hz (21 candidate instants),
    the later ones up to ~370: 1,600 never cuts them, and bounds a check at ~0.5 s of CPU
    where an unbounded one could run for seconds (40 LM iterations of 9 evaluations per fit)."""

    min_after_s: float = 0.4
    deadline_s: float = 0.95
    check_every_s: float = 0.2
    group_probability: float = 0.97
    candidate_probability: float = 0.85
    max_candidates: int = 6
    max_evaluations: int = 1600

    def __post_init__(self) -> None:
        if not (0 < self.min_after_s <= self.deadline_s and self.check_every_s > 0):
            raise ValueError(f"bad decision rule {self!r}")
        if self.max_evaluations < FIT_MIN_EVALUATIONS + PROFILE_COARSE_EVALUATIONS:
            raise ValueError(
                "max_evaluations must leave room for one fit and a coarse profile "
                f"({FIT_MIN_EVALUATIONS + PROFILE_COARSE_EVALUATIONS}), got {self.max_evaluations}"
            )


@dataclass(frozen=True, slots=True)
class ObjectTemperature:
    """What the experimenter declares of the next objects' temperature: `temp_c` +- `sd_c` (C)."""

    temp_c: float
    sd_c: float = 0.3

    def __post_init__(self) -> None:
        if not (math.isfinite(self.temp_c) and -20.0 <= self.temp_c <= 80.0):
            raise ValueError(f"object temperature must be in -20..80 C, got {self.temp_c!r}")
        if not (math.isfinite(self.sd_c) and 0.01 <= self.sd_c <= 20.0):
            raise ValueError(f"its uncertainty must be in 0.01..20 K, got {self.sd_c!r}")


def make_event(
    est: EffusivityEstimate | None,
    result: Classification,
    contact_t_s: float,
    max_candidates: int = 6,
    object_temp: ObjectTemperature | None = None,
    face_temp_c: float | None = None,
    budget: Budget | None = None,
    decided_at_deadline: bool = False,
) -> dict[str, Any]:
    """The telemetry event for one decided contact (JSON-safe: no inf or NaN).

    `face_temp_c`: the finger's face temperature just before the touch; with the object's
    estimated temperature it gives `contrast_k`, the temperature difference that drove the
    transient (under ~5 K little heat flows and little can be told: docs/identification.md).
    `budget`: the deciding check's (its evaluations, their cap, and what cut it short: null,
    "evaluations" or "deadline"); `decided_at_deadline`: the caller's deadline made the answer
    (a check cut short, or `decide_now`)."""

    def finite(x: float, digits: int) -> float | None:
        return round(x, digits) if math.isfinite(x) else None

    event: dict[str, Any] = {
        "type": "identification",
        "event": "identification",  # the runtime's event listeners dispatch on "event"
        "candidates": [c.as_dict() for c in result.candidates[:max_candidates]],
        "best": result.best.name,
        "group": result.best_group,
        "group_probability": round(result.groups[result.best_group], 4),
        "contact_t_s": round(contact_t_s, 6),
        "effusivity": None,
        "effusivity_low": None,
        "effusivity_high": None,
        "uncertainty": None,
        "object_temp_c": None,
        "contrast_k": None,
        "after_s": None,
        "lookalikes": list(result.lookalikes),
        # The prior of T0 this contact used: the declared temperature, or null (none declared).
        "object_temp_declared_c": None if object_temp is None else object_temp.temp_c,
        "object_temp_declared_sd_c": None if object_temp is None else object_temp.sd_c,
        "decided_at_deadline": bool(decided_at_deadline),
        "budget": {
            "evaluations": 0 if budget is None else budget.evaluations,
            "max_evaluations": None if budget is None else budget.limit,
            "cut": None if budget is None else budget.cut,
        },
    }
    if est is not None:
        lo, hi = est.effusivity_interval
        event.update(
            effusivity=finite(est.effusivity, 1),
            effusivity_low=finite(lo, 1),
            effusivity_high=finite(hi, 1),
            uncertainty=finite(est.relative_uncertainty, 4),
            object_temp_c=finite(est.temp_c, 3),
            contrast_k=None if face_temp_c is None else finite(abs(face_temp_c - est.temp_c), 2),
            after_s=round(est.after_s, 4),
        )
    return event


class OnlineIdentifier:
    """One per slave channel. Feed samples in time order; collect the events it returns."""

    def __init__(
        self,
        model: SensorModel | None = None,
        classifier: Classifier | None = None,
        window: Window | None = None,
        rule: DecisionRule | None = None,
        precontact_s: float = 1.0,
        expired: Callable[[], bool] | None = None,
    ) -> None:
        """`expired`: the caller's clock, True once the answer of the contact being decided is
        due (e.g. `TelemetryIdentifier`'s wall-clock deadline); None: no deadline."""
        self.model = model or SensorModel()
        self.classifier = classifier or Classifier()
        self.window = window or Window()
        self.rule = rule or DecisionRule()
        self.precontact_s = precontact_s
        self.expired = expired
        self._budget = Budget(self.rule.max_evaluations)  # the current (or last) check's
        self._pre: deque[tuple[float, float, float]] = deque()
        self._post_t: list[float] = []
        self._post_temp: list[float] = []
        self._post_flux: list[float] = []
        self._contact_t: float | None = None
        self._last_free_t: float | None = None
        self._noise: Noise | None = None
        self._decided = False
        self._next_check = 0.0
        self._last_best: tuple[str, str] | None = None
        self._last_est: EffusivityEstimate | None = None
        self._contact_range = (0.0, 0.0)
        self._tc_fixed = True
        # Declarations as (from_t_s, value), sorted by time; the first is in force now.
        self._declarations: list[tuple[float, ObjectTemperature | None]] = [(-math.inf, None)]
        self._contact_declared: ObjectTemperature | None = None
        self._skipping = False  # after a hole: contact samples are ignored up to a release
        self._history_from: float | None = None  # after a hole: free samples since then
        self._hurry = False  # `decide_now`: the next check is final
        #: Contacts given no answer because their touch (or the second before it) was not seen.
        self.contacts_abandoned = 0
        self._contact_model = self.model
        empty = np.zeros(0)
        self._pre_arrays: tuple[np.ndarray, ...] = (empty, empty, empty)

    @property
    def in_contact(self) -> bool:
        return self._contact_t is not None

    @property
    def object_temperature(self) -> ObjectTemperature | None:
        """The latest declaration (in force for the contacts after every one fed so far)."""
        return self._declarations[-1][1]

    @property
    def declarations(self) -> tuple[tuple[float, ObjectTemperature | None], ...]:
        """(from_t_s, declared) in time order, the first in force at the samples fed last."""
        return tuple(self._declarations)

    def set_object_temperature(
        self, declared: ObjectTemperature | None, from_t_s: float = -math.inf
    ) -> None:
        """Declare (or, with None, forget) the temperature of the objects touched from
        `from_t_s` on (the samples' clock, s; by default from every contact not yet begun).

        A contact takes the declaration in force at its touch; one in progress keeps the prior
        it started with. Call from the thread that feeds (`TelemetryIdentifier` does).
        """
        t = float(from_t_s)
        if math.isnan(t):
            raise ValueError("a declaration's time must be a number")
        keep = [d for d in self._declarations if d[0] < t]
        if not keep:
            keep = [(-math.inf, self._declarations[0][1])] if t > -math.inf else []
        keep.append((t, declared))
        self._declarations = keep[-MAX_DECLARATIONS:]

    def _declared_at(self, t_s: float) -> ObjectTemperature | None:
        """The declaration in force at `t_s`; the ones before it are forgotten."""
        times = [d[0] for d in self._declarations]
        k = max(bisect.bisect_right(times, t_s) - 1, 0)
        del self._declarations[:k]
        return self._declarations[0][1]

    def adopt_history(self, old: OnlineIdentifier) -> None:
        """Take over `old`'s free samples (raw readings: no model in them) when a new sensor
        model replaces it between contacts, so that a touch right after the swap has its
        pre-contact history and is identified like any other (without it, one within
        `MIN_HISTORY_S` of the swap was abandoned as "too little seen"). Out of contact only:
        a contact in progress keeps the identifier it began with."""
        if old._contact_t is not None or old._skipping:
            return
        self._pre = deque(old._pre)
        self._last_free_t = old._last_free_t
        self._history_from = old._history_from

    def abandon(self) -> None:
        """A hole in the samples: forget the contact in progress without an answer, ignore
        contact samples up to the next release, and accept the next touch only after
        `MIN_HISTORY_S` of free samples (the pre-contact history has the hole in it)."""
        if self.deciding:
            self.contacts_abandoned += 1
        # In contact: the rest of it is skipped; out of it, the next touch meets the history rule.
        self._skipping = self._contact_t is not None
        self._contact_t = None
        self._decided = False
        self._pre.clear()
        self._last_free_t = None
        self._history_from = None
        self._hurry = False

    def decide_now(self) -> dict[str, Any] | None:
        """The answer is due (the caller's clock): decide now with what there is. That is the
        latest check's estimate when there is one (no new fit: the answer costs a
        classification), else one final fit on the samples fed so far, or, with less than
        `min_after_s` of contact yet, the first check that has it. Returns the event when
        decided now; every answer this makes says `"decided_at_deadline": true`."""
        if self._contact_t is None or self._decided:
            return None
        self._hurry = True
        if self._last_est is not None:
            self._budget = Budget(self.rule.max_evaluations)
            self._budget.cut = CUT_DEADLINE
            return self._conclude(self._last_est, final=True, at_deadline=True)
        if not self._post_t:
            return None
        after = self._post_t[-1] - self._contact_t
        if after + 1e-9 < self.rule.min_after_s:
            self._next_check = self.rule.min_after_s
            return None
        return self._check(after, final=True, at_deadline=True)

    @property
    def contact_first_t_s(self) -> float | None:
        """The first contact sample's time of the contact being decided (None: none)."""
        if self._contact_t is None or self._decided or not self._post_t:
            return None
        return self._post_t[0]

    @property
    def hurried(self) -> bool:
        """`decide_now` was called and waits for `min_after_s` of contact samples."""
        return self._hurry and self.deciding

    @property
    def deciding(self) -> bool:
        """In a contact whose answer is not given yet."""
        return self._contact_t is not None and not self._decided

    def feed(
        self, t_s: float, face_temp_c: float, flux_w: float, contact: bool
    ) -> dict[str, Any] | None:
        """One slave sample. Returns the identification event when this sample decides it."""
        return self._feed(t_s, face_temp_c, flux_w, contact, -math.inf)

    def _feed(
        self, t_s: float, face_temp_c: float, flux_w: float, contact: bool, batch_end_t_s: float
    ) -> dict[str, Any] | None:
        if not (math.isfinite(t_s) and math.isfinite(face_temp_c) and math.isfinite(flux_w)):
            return None
        if not contact:
            event = self._release(t_s) if self._contact_t is not None else None
            self._skipping = False
            if self._history_from is None:
                self._history_from = t_s
            self._pre.append((t_s, face_temp_c, flux_w))
            while self._pre and self._pre[0][0] < t_s - self.precontact_s:
                self._pre.popleft()
            self._last_free_t = t_s
            return event
        if self._skipping:
            return None
        if self._contact_t is None:
            if self._history_from is None or t_s - self._history_from < MIN_HISTORY_S - 1e-9:
                self._skipping = True  # too little seen before this touch: not identified
                self.contacts_abandoned += 1
                return None
            self._start(t_s)
        if self._decided:
            return None
        self._post_t.append(t_s)
        self._post_temp.append(face_temp_c)
        self._post_flux.append(flux_w)
        assert self._contact_t is not None
        after = t_s - self._contact_t
        if after + 1e-9 < self._next_check:
            return None
        final = self._hurry or after >= self.rule.deadline_s - 1e-9
        self._next_check = min(after + self.rule.check_every_s, self.rule.deadline_s)
        if not final and self._contact_t + self._next_check <= batch_end_t_s + 1e-9:
            return None  # the next check falls inside this batch: this one is overtaken
        return self._check(after, final=final, at_deadline=self._hurry)

    def feed_batch(
        self,
        t_s: Iterable[float],
        face_temp_c: Iterable[float],
        flux_w: Iterable[float],
        contact: Iterable[bool],
    ) -> list[dict[str, Any]]:
        """Many samples at once (e.g. a telemetry batch); returns the events in order.

        A check is skipped when the next one falls due inside the same batch (the deadline's and
        the release's are always made): at most one intermediate check per batch, so a worker
        catching up on a backlog in one long batch does a bounded amount of work. A batch shorter
        than `DecisionRule.check_every_s` gives exactly what feeding one by one gives."""
        rows = [
            (float(t), float(temp), float(flux), bool(c))
            for t, temp, flux, c in zip(t_s, face_temp_c, flux_w, contact, strict=True)
        ]
        finite = [r[0] for r in rows if math.isfinite(r[0])]
        end = finite[-1] if finite else -math.inf
        events = []
        for t, temp, flux, c in rows:
            event = self._feed(t, temp, flux, c, end)
            if event is not None:
                events.append(event)
        return events

    def _start(self, t_s: float) -> None:
        last = self._last_free_t
        delay = self.model.switch_delay_s
        # The touch happened between the last free sample and this one, each less the switch's
        # delay; the first check picks the instant within that interval that fits best.
        hi = t_s - delay
        lo = hi if last is None or t_s - last > 0.05 else last - delay
        self._contact_range = (lo, hi)
        self._contact_t = 0.5 * (lo + hi)
        # The declaration in force at the touch (the first contact sample's time).
        self._contact_declared = declared = self._declared_at(t_s)
        self._contact_model = (
            self.model
            if declared is None
            else replace(self.model, temp_prior_c=declared.temp_c, temp_prior_sd_c=declared.sd_c)
        )
        self._tc_fixed = lo == hi
        pre = list(self._pre)
        self._pre_arrays = tuple(np.array([p[i] for p in pre], dtype=float) for i in range(3))
        self._noise = Noise.from_precontact(
            [p[1] for p in pre if p[0] < lo], [p[2] for p in pre if p[0] < lo], self._contact_model
        )
        self._post_t, self._post_temp, self._post_flux = [], [], []
        self._decided = False
        self._hurry = False
        self._last_best = None
        self._last_est = None
        self._next_check = self.rule.min_after_s

    def _release(self, t_s: float) -> dict[str, Any] | None:
        event = None
        if not self._decided and self._contact_t is not None and self._post_t:
            after = self._post_t[-1] - self._contact_t
            if after >= self.rule.min_after_s - 1e-9:
                event = self._check(after, final=True)
        self._contact_t = None
        self._hurry = False
        self._pre.clear()
        return event

    def _estimate(self, after_s: float, final: bool) -> EffusivityEstimate | None:
        """This check's estimate, within `self._budget` (see the module's "Bounded cost")."""
        assert self._contact_t is not None
        budget = self._budget
        pre_t, pre_temp, pre_flux = self._pre_arrays
        t = np.concatenate((pre_t, self._post_t))
        temp = np.concatenate((pre_temp, self._post_temp))
        flux = np.concatenate((pre_flux, self._post_flux))
        fallback: EffusivityEstimate | None = None  # the touch timing's best fit
        if not self._tc_fixed:
            self._contact_t, fallback = self._choose_contact_instant(t, temp, flux, after_s)
            self._tc_fixed = True
        last = self._last_est
        start = None if last is None else (last.r_series_m2k_w, last.effusivity)
        est: EffusivityEstimate | None = None
        if budget.cut is not None:
            pass  # the timing search was cut short: its best fit is the answer
        elif self._contact_range[0] == self._contact_range[1]:
            if budget.allows(FIT_MIN_EVALUATIONS):
                est = self._fit(t, temp, flux, self._contact_t, after_s, start)
        else:
            est = self._marginal_over_timing(t, temp, flux, after_s, start)
        est = est or fallback
        if est is None and budget.deadline_cut:
            est = last  # nothing new in time: the previous check's estimate
        if (
            final
            and est is not None
            and not est.relative_uncertainty <= PROFILE_ABOVE
            and budget.allows(FIT_MIN_EVALUATIONS + PROFILE_COARSE_EVALUATIONS)
        ):
            # Broad: the classifier needs the profile likelihood, not the Gaussian (estimator).
            # Only for the answer: a broad posterior never decides early anyway.
            wide = self._fit(
                t,
                temp,
                flux,
                self._contact_t,
                after_s,
                (est.r_series_m2k_w, est.effusivity),
                profile=True,
            )
            if wide is not None and wide.profile_log_e is not None:
                est = replace(
                    est, profile_log_e=wide.profile_log_e, profile_dchi2=wide.profile_dchi2
                )
        self._last_est = est
        return est

    def _marginal_over_timing(
        self,
        t: np.ndarray,
        temp: np.ndarray,
        flux: np.ndarray,
        after_s: float,
        start: tuple[float, float] | None,
    ) -> EffusivityEstimate | None:
        """Mix the fits at touch instants around the best one, weighted by their likelihood.

        The touch instant is known only to within the switch's interval, and the fit trades it
        against (T0, R, e): 1 ms can move e by tens of per cent at 100-250 Hz. So e's posterior is
        the mixture over instants (weights exp(-chi^2/2) on the same samples), not one fit's.
        The instants are fitted from the best one outwards (each side continues from its
        neighbour), so a check its budget cuts short mixes the instants nearest the best; fits
        its budget stopped before they converged count only when no other fit is there.
        """
        assert self._contact_t is not None
        lo = self._contact_range[0]
        budget = self._budget
        fits: list[tuple[float, EffusivityEstimate]] = []
        centre_start = start
        for side in ((0.0, -5e-4, -1e-3), (5e-4, 1e-3)):
            start = centre_start
            for off in side:
                if not budget.allows(FIT_MIN_EVALUATIONS):
                    break
                tc = self._contact_t + off
                est = self._fit(t, temp, flux, tc, after_s, start, skip_s=0.0, history_end=lo)
                if est is not None:
                    fits.append((tc, est))
                    start = (est.r_series_m2k_w, est.effusivity)
                    budget.clock_armed = True  # there is an answer now
                    if off == 0.0:
                        centre_start = start
        if not fits:
            return None
        whole = [f for f in fits if not f[1].cut]
        fits = whole or fits
        chi = np.array([e.chi2_per_dof * max(e.n_points - 3, 1) for _, e in fits])
        wts = np.exp(-0.5 * (chi - chi.min()))
        wts /= wts.sum()
        w = np.array([e.w_mean for _, e in fits])
        w_mean = float(wts @ w)
        w_var = float(wts @ (np.array([e.w_sd for _, e in fits]) ** 2 + (w - w_mean) ** 2))
        t0 = np.array([e.temp_c for _, e in fits])
        t0_mean = float(wts @ t0)
        t0_var = float(wts @ (np.array([e.temp_sd_c for _, e in fits]) ** 2 + (t0 - t0_mean) ** 2))
        best = fits[int(np.argmax(wts))][1]
        self._contact_t = float(wts @ np.array([tc for tc, _ in fits]))
        return replace(
            best, w_mean=w_mean, w_sd=math.sqrt(w_var), temp_c=t0_mean, temp_sd_c=math.sqrt(t0_var)
        )

    def _choose_contact_instant(
        self, t: np.ndarray, temp: np.ndarray, flux: np.ndarray, after_s: float
    ) -> tuple[float, EffusivityEstimate | None]:
        """The touch instant within the switch's interval that best explains the whole transient,
        its first samples included (they carry the timing: a few ms off biases e by 2x).

        Returns (instant, the fit at the best candidate or None); when the check's budget stops
        the search (`budget.cut`), the best instant so far (the check answers with its fit)."""
        lo, hi = self._contact_range
        budget = self._budget
        n = int(np.clip(round((hi - lo) / 5e-4) + 1, 3, 21))
        candidates = np.linspace(lo, hi, n)
        costs = np.full(n, math.inf)
        ests: list[EffusivityEstimate | None] = [None] * n
        # Continuation: each candidate starts from its neighbour's solution, so the cost curve
        # is that of one optimum followed along tc, not of whichever local optimum a grid finds.
        # From the middle outwards, alternating sides: cut short (by the evaluation cap: the
        # clock does not cut this search, whose partial answers are poor: a candidate instant a
        # few ms off biases e by 2x), the candidates tried are the ones nearest the middle.
        mid = n // 2
        order = [mid]
        for d in range(1, n):
            order += [i for i in (mid - d, mid + d) if 0 <= i < n]
        starts: dict[int, tuple[float, float] | None] = {-1: None, 1: None}
        tried = 0
        for i in order:
            if not budget.allows(FIT_MIN_EVALUATIONS):
                break
            side = -1 if i < mid else 1
            start = starts[side]
            tc = float(candidates[i])
            est = self._fit(t, temp, flux, tc, after_s, start, skip_s=0.0, history_end=lo)
            tried += 1
            costs[i] = est.chi2_per_dof if est is not None else math.inf
            ests[i] = est
            if est is not None:
                solution = (est.r_series_m2k_w, est.effusivity)
                starts[side] = solution
                if i == mid:
                    starts[-side] = solution
        if not tried:
            return 0.5 * (lo + hi), None
        k = int(np.argmin(costs))
        if not math.isfinite(costs[k]):
            return 0.5 * (lo + hi), None
        best = ests[k]
        if tried < n:  # cut short: the best so far
            return float(candidates[k]), best
        if 0 < k < n - 1:  # parabola through the best and its neighbours
            c0, c1, c2 = costs[k - 1], costs[k], costs[k + 1]
            curv = c0 - 2 * c1 + c2
            if curv > 0:
                step = candidates[1] - candidates[0]
                return float(candidates[k] + 0.5 * step * (c0 - c2) / curv), best
        return float(candidates[k]), best

    def _fit(
        self,
        t: np.ndarray,
        temp: np.ndarray,
        flux: np.ndarray,
        contact_t: float,
        after_s: float,
        start: tuple[float, float] | None,
        skip_s: float | None = None,
        history_end: float | None = None,
        profile: bool = False,
    ) -> EffusivityEstimate | None:
        window = Window(
            skip_s=self.window.skip_s if skip_s is None else skip_s,
            end_s=max(after_s, self.window.skip_s + 4 * self.window.bin_s),
            # Timing the touch: every sample its own bin, so all candidates see the same data.
            bin_s=self.window.bin_s if history_end is None else 1e-6,
        )
        if start is not None and not all(math.isfinite(x) and x > 0 for x in start):
            start = None
        try:
            return estimate(
                t,
                temp,
                flux,
                contact_t,
                self._contact_model,
                window,
                self._noise,
                start,
                history_end,
                profile,
                self._budget,
            )
        except IdentificationError:
            return None

    def _check(
        self, after_s: float, final: bool, at_deadline: bool = False
    ) -> dict[str, Any] | None:
        """One check under a fresh budget; the clock may cut it once there is an answer to give
        (a previous check's estimate), and a check it cut decides."""
        assert self._contact_t is not None
        self._budget = Budget(self.rule.max_evaluations, self.expired)
        self._budget.clock_armed = self._last_est is not None
        est = self._estimate(after_s, final)
        cut_by_clock = self._budget.deadline_cut
        return self._conclude(est, final or cut_by_clock, at_deadline or cut_by_clock)

    def _conclude(
        self, est: EffusivityEstimate | None, final: bool, at_deadline: bool = False
    ) -> dict[str, Any] | None:
        """Classify `est` and return the event if it decides (always when `final`)."""
        assert self._contact_t is not None
        if est is None:
            if not final:
                return None
            result = self.classifier.classify_nothing()
        else:
            result = self.classifier.classify(est)
        best = (result.best.name, result.best_group)
        stable = best == self._last_best
        self._last_best = best
        confident = (
            result.groups[result.best_group] >= self.rule.group_probability
            and (
                result.best.probability >= self.rule.candidate_probability
                or result.best.group == "metal"  # metals among themselves: the group is the answer
            )
            and result.best.name != UNKNOWN
        )
        if not (final or (stable and confident)):
            return None
        self._decided = True
        pre_temp = self._pre_arrays[1]
        return make_event(
            est,
            result,
            self._contact_t,
            self.rule.max_candidates,
            self._contact_declared,
            float(pre_temp[-1]) if pre_temp.size else None,
            self._budget,
            at_deadline,
        )
