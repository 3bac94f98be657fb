"""A check's cost is bounded, and a deadline makes an answer flagged as such (issue 14 item 11).

The model evaluations are counted independently of the identifier's own books (the module's
`forward` wrapped), on contacts whose posteriors are sharp, broad (the profile likelihood), or
undefined (no heat flows). The deadline is the identifier's injected clock, played by the test:
nothing here is timed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from server.identification import estimator
from server.identification.budget import PAIRS_PER_EVALUATION, Budget
from server.identification.estimator import FIT_MIN_EVALUATIONS, Noise, SensorModel, estimate
from server.identification.online import DecisionRule, OnlineIdentifier
from server.identification.profile import PROFILE_COARSE_EVALUATIONS, profile_log_e
from server.identification.subscriber import TelemetryIdentifier
from tests.server.identification.synth import Contact, analytic_contact
from tests.server.identification.test_subscriber_load import LOOP_COLUMNS, batches, contact_rows
from tests.support.wait import wait_until

BARE = SensorModel(layer_capacity_j_m2k=0.0)


def contacts() -> dict[str, Contact]:
    """Sharp (a pumped finger on acrylic), broad (a held face on foam; a metal behind a large
    interface resistance) and empty (finger and object at one temperature: no heat flows)."""
    return {
        "acrylic": analytic_contact(
            570.0, 18.0, 31.0, 2e-3, extra_flux_w_m2=-6000.0, noise_c=0.01, seed=1, rate_hz=250.0
        ),
        "foam": analytic_contact(37.0, 20.0, 32.0, 1e-3, noise_c=0.01, seed=2, rate_hz=100.0),
        "copper": analytic_contact(
            24000.0, 20.0, 32.0, 2e-3, noise_c=0.02, noise_w=0.002, seed=3, rate_hz=1000.0
        ),
        "nothing": analytic_contact(570.0, 31.0, 31.0, 1e-3, noise_c=0.02, seed=4, rate_hz=100.0),
    }


class Counted:
    """Counts forward-model evaluations per check, by wrapping `estimator.forward`."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, ident: OnlineIdentifier) -> None:
        self.units = 0
        self.per_check: list[int] = []
        real_forward = estimator.forward

        def forward(data, r, w, c):  # type: ignore[no-untyped-def]
            self.units += -(-max(np.size(r), np.size(w)) // PAIRS_PER_EVALUATION)
            return real_forward(data, r, w, c)

        real_check = ident._check

        def check(*args: Any, **kwargs: Any) -> dict[str, Any] | None:
            before = self.units
            try:
                return real_check(*args, **kwargs)
            finally:
                self.per_check.append(self.units - before)

        monkeypatch.setattr(estimator, "forward", forward)
        monkeypatch.setattr(ident, "_check", check)


def feed(ident: OnlineIdentifier, c: Contact, batch: int = 5) -> list[dict[str, Any]]:
    events = []
    for i in range(0, c.time_s.size, batch):
        sl = slice(i, i + batch)
        events += ident.feed_batch(c.time_s[sl], c.face_temp_c[sl], c.flux_w[sl], c.contact[sl])
    return events


@pytest.mark.parametrize("cap", [40, 120, DecisionRule().max_evaluations])
@pytest.mark.parametrize("name", ["acrylic", "foam", "copper", "nothing"])
def test_no_check_spends_more_than_its_cap_whatever_the_posterior(
    monkeypatch: pytest.MonkeyPatch, name: str, cap: int
) -> None:
    rule = DecisionRule(group_probability=1.01, max_evaluations=cap)  # never early: every check
    ident = OnlineIdentifier(BARE, rule=rule)
    counted = Counted(monkeypatch, ident)
    events = feed(ident, contacts()[name])
    assert len(events) == 1  # a capped check still answers
    assert counted.per_check and max(counted.per_check) <= cap, counted.per_check
    ev = events[0]
    assert ev["budget"]["evaluations"] == counted.per_check[-1]  # the event's own count is true
    assert ev["budget"]["max_evaluations"] == cap
    assert ev["decided_at_deadline"] is False
    if cap == 40:  # far below what the first check needs uncapped (~100-1,000): it was cut
        assert ev["budget"]["cut"] == "evaluations" or max(counted.per_check) == cap


def test_uncapped_the_checks_spend_more_than_the_small_caps(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The caps above bind: without them the same contacts spend far more per check."""
    rule = DecisionRule(group_probability=1.01, max_evaluations=1 << 30)
    for c in contacts().values():
        ident = OnlineIdentifier(BARE, rule=rule)
        counted = Counted(monkeypatch, ident)
        feed(ident, c)
        assert max(counted.per_check) > 120


def test_a_fit_stops_on_its_budget_and_says_so() -> None:
    c = contacts()["copper"]
    full = estimate(c.time_s, c.face_temp_c, c.flux_w, 0.0, BARE, noise=Noise(0.02, 9.0))
    assert not full.cut and full.evaluations > FIT_MIN_EVALUATIONS
    budget = Budget(FIT_MIN_EVALUATIONS + 2)
    short = estimate(
        c.time_s, c.face_temp_c, c.flux_w, 0.0, BARE, noise=Noise(0.02, 9.0), budget=budget
    )
    assert short.cut and budget.cut == "evaluations"
    assert short.evaluations == budget.evaluations <= FIT_MIN_EVALUATIONS + 2
    assert math.isfinite(short.effusivity)  # the best point so far, with its Laplace spread


def clock(after_calls: int | None = None) -> tuple[Callable[[], bool], dict[str, bool]]:
    """An `expired` the test controls: True once `state["due"]` is set, or after n calls."""
    state = {"due": False}
    calls = [0]

    def expired() -> bool:
        calls[0] += 1
        return state["due"] or (after_calls is not None and calls[0] > after_calls)

    return expired, state


def test_a_deadline_before_the_last_check_answers_with_the_previous_estimate() -> None:
    c = contacts()["acrylic"]
    expired, state = clock()
    ident = OnlineIdentifier(BARE, rule=DecisionRule(group_probability=1.01), expired=expired)
    on = c.time_s > c.contact_time_s + 0.9  # the 0.8 s check has run; the 0.95 s one has not
    k = int(np.argmax(on))
    assert (
        feed(ident, Contact(c.time_s[:k], c.face_temp_c[:k], c.flux_w[:k], c.contact[:k], 0.0))
        == []
    )
    state["due"] = True
    events = feed(ident, Contact(c.time_s[k:], c.face_temp_c[k:], c.flux_w[k:], c.contact[k:], 0.0))
    assert len(events) == 1
    ev = events[0]
    assert ev["decided_at_deadline"] is True and ev["budget"]["cut"] == "deadline"
    assert ev["budget"]["evaluations"] == 0  # nothing new was fitted: no time for it
    assert ev["after_s"] == pytest.approx(0.8, abs=0.02)  # the 0.8 s check's estimate
    assert ev["group"] == "polymer"


def test_a_deadline_in_the_middle_of_a_check_decides_with_what_it_computed(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The clock comes due part-way through the first check (after its touch timing, which
    the clock never cuts): the check decides then, on 0.4 s of contact, flagged."""
    c = contacts()["acrylic"]
    free = OnlineIdentifier(BARE, rule=DecisionRule(group_probability=1.01))
    whole = Counted(monkeypatch, free)
    feed(free, c)
    expired, _ = clock(after_calls=3)
    ident = OnlineIdentifier(BARE, rule=DecisionRule(group_probability=1.01), expired=expired)
    cut = Counted(monkeypatch, ident)
    events = feed(ident, c)
    assert len(events) == 1
    ev = events[0]
    assert ev["decided_at_deadline"] is True and ev["budget"]["cut"] == "deadline"
    assert ev["after_s"] < 0.45  # the first check's samples
    assert len(cut.per_check) == 1 and cut.per_check[0] < whole.per_check[0]
    assert ev["group"] == "polymer" and ev["effusivity"] == pytest.approx(570.0, rel=0.3)


def test_the_workers_deadline_cuts_a_check_and_is_counted() -> None:
    """Real worker thread, a deadline already passed at the touch (0 s): the first check is
    cut after its touch timing and decides; the event and `status()` say so."""
    got: list[dict[str, Any]] = []
    ident = TelemetryIdentifier(
        LOOP_COLUMNS,
        got.append,
        OnlineIdentifier(BARE, rule=DecisionRule(group_probability=1.01)),
        deadline_wall_s=0.0,
    ).start()
    try:
        for b in batches(contact_rows()):
            ident.offer(b)
        wait_until(
            lambda: len(got) == 1 and ident.status()["backlog_batches"] == 0, what="one answer"
        )
    finally:
        ident.close()
    ev = got[0]
    assert ev["decided_at_deadline"] is True and ev["budget"]["cut"] == "deadline"
    assert ev["group"] == "polymer"
    assert ident.status()["decided_at_deadline"] == 1


def test_the_profile_is_coarse_to_fine_and_stops_when_told() -> None:
    """Stopped in its coarse stage there is no profile (a few R values are none); stopped
    before its refinement, the coarse profile, flagged incomplete."""
    c = contacts()["copper"]
    window = estimator.Window()
    data = estimator.bin_contact(c.time_s, c.face_temp_c, c.flux_w, 0.0, window, BARE)
    prob = estimator.FitProblem(data, BARE, window, Noise(0.02, 9.0))
    bounds = (math.log(1e-5), math.log(0.05))
    asked: list[int] = []

    def yes_for(n_yes: int) -> Callable[[int], bool]:
        asked.clear()

        def proceed(n: int) -> bool:
            asked.append(n)
            return len(asked) <= n_yes

        return proceed

    full = profile_log_e(prob.profile, 2e-3, bounds)
    assert full is not None and full[2] is True
    assert profile_log_e(prob.profile, 2e-3, bounds, yes_for(3)) is None
    coarse = profile_log_e(prob.profile, 2e-3, bounds, yes_for(10))  # the 10 coarse calls
    assert coarse is not None and coarse[2] is False
    assert len(asked) == 11  # asked once more, before the first refinement step
    assert sum(asked[:10]) == PROFILE_COARSE_EVALUATIONS
    assert coarse[1].shape == full[1].shape and not np.allclose(coarse[1], full[1])
