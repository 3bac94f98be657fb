"""The online identifier fed sample by sample from analytic contacts."""

from __future__ import annotations

import json
import math

import pytest

from server.identification.estimator import SensorModel
from server.identification.online import DecisionRule, OnlineIdentifier
from tests.server.identification.synth import analytic_contact

#: The analytic contacts have no sensor layer between thermocouple and interface.
BARE = SensorModel(layer_capacity_j_m2k=0.0)


def run(ident: OnlineIdentifier, c, release_after_s: float | None = None) -> list[dict]:  # type: ignore[no-untyped-def]
    events = []
    for t, temp, flux, on in zip(c.time_s, c.face_temp_c, c.flux_w, c.contact, strict=True):
        if release_after_s is not None and t > c.contact_time_s + release_after_s:
            on = False
        event = ident.feed(float(t), float(temp), float(flux), bool(on))
        if event is not None:
            events.append((float(t), event))
    return events  # type: ignore[return-value]


@pytest.mark.parametrize("rate_hz", [100.0, 1000.0])
def test_one_event_per_contact_within_a_second(rate_hz: float) -> None:
    c = analytic_contact(
        570.0,
        18.0,
        31.0,
        2e-3,
        extra_flux_w_m2=-6000.0,
        rate_hz=rate_hz,
        noise_c=0.01,
        noise_w=0.002,
        seed=5,
        contact_time_s=10.0,
    )
    events = run(OnlineIdentifier(BARE), c)
    assert len(events) == 1
    t, event = events[0]
    assert t - 10.0 <= 1.0 + 1.5 / rate_hz
    assert event["type"] == "identification"
    assert event["group"] == "polymer"
    assert event["effusivity"] == pytest.approx(570.0, rel=0.2)
    assert 0 < event["uncertainty"] < 0.3
    assert event["after_s"] <= 1.0 + 1.0 / rate_hz
    probs = [c["probability"] for c in event["candidates"]]
    assert probs == sorted(probs, reverse=True)
    json.dumps(event, allow_nan=False)  # JSON-safe for the websocket


def test_a_second_contact_gets_its_own_event() -> None:
    c = analytic_contact(
        2500.0, 20.0, 32.0, 1e-3, extra_flux_w_m2=-8000.0, noise_c=0.01, seed=2, rate_hz=200.0
    )
    ident = OnlineIdentifier(
        SensorModel(layer_capacity_j_m2k=0.0, r_series_m2k_w=1e-3, r_series_sd_m2k_w=3e-4)
    )
    first = run(ident, c)
    second = run(
        ident,
        analytic_contact(
            2500.0,
            20.0,
            32.0,
            1e-3,
            extra_flux_w_m2=-8000.0,
            noise_c=0.01,
            seed=3,
            contact_time_s=5.0,
            rate_hz=200.0,
        ),
    )
    assert len(first) == len(second) == 1
    assert second[0][1]["contact_t_s"] == pytest.approx(5.0, abs=3e-3)


def test_release_before_the_minimum_emits_nothing_and_after_it_decides() -> None:
    c = analytic_contact(570.0, 18.0, 31.0, 2e-3, extra_flux_w_m2=-6000.0)
    assert run(OnlineIdentifier(BARE), c, release_after_s=0.2) == []
    rule = DecisionRule(group_probability=1.01)  # never confident: decides at release or deadline
    events = run(OnlineIdentifier(BARE, rule=rule), c, release_after_s=0.6)
    assert len(events) == 1
    assert events[0][1]["after_s"] == pytest.approx(0.6, abs=0.01)


def test_non_finite_samples_are_skipped() -> None:
    ident = OnlineIdentifier(BARE)
    assert ident.feed(0.0, math.nan, 0.0, False) is None
    assert ident.feed(math.inf, 30.0, 0.0, True) is None
    assert not ident.in_contact


def test_feed_batch_equals_feeding_one_by_one() -> None:
    c = analytic_contact(
        570.0, 18.0, 31.0, 2e-3, extra_flux_w_m2=-6000.0, noise_c=0.01, seed=9, rate_hz=200.0
    )
    one = [e for _, e in run(OnlineIdentifier(BARE), c)]
    batch = OnlineIdentifier(BARE).feed_batch(c.time_s, c.face_temp_c, c.flux_w, c.contact)
    assert batch == one
