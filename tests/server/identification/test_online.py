"""The online identifier fed sample by sample from analytic contacts."""

from __future__ import annotations

import json
import math

import pytest

from server.identification.estimator import SensorModel
from server.identification.online import DecisionRule, ObjectTemperature, OnlineIdentifier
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
    ident = OnlineIdentifier(BARE)
    size = 4  # 20 ms at 200 Hz: a loop's batch, shorter than the checks' interval
    batch: list[dict] = []  # type: ignore[type-arg]
    for i in range(0, c.time_s.size, size):
        sl = slice(i, i + size)
        batch += ident.feed_batch(c.time_s[sl], c.face_temp_c[sl], c.flux_w[sl], c.contact[sl])
    assert batch == one


def test_a_long_batch_costs_one_check_not_one_per_due_time(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A worker catching up on a backlog feeds it as one batch: the checks it overtakes are
    skipped (on today's main every due check ran: four estimates for this contact)."""
    c = analytic_contact(
        570.0, 18.0, 31.0, 2e-3, extra_flux_w_m2=-6000.0, noise_c=0.01, seed=9, rate_hz=200.0
    )
    ident = OnlineIdentifier(BARE, rule=DecisionRule(group_probability=1.01))  # never early
    calls: list[float] = []
    real = ident._estimate

    def counting(after_s: float, final: bool):  # type: ignore[no-untyped-def]
        calls.append(after_s)
        return real(after_s, final)

    monkeypatch.setattr(ident, "_estimate", counting)
    events = ident.feed_batch(c.time_s, c.face_temp_c, c.flux_w, c.contact)
    assert len(events) == 1 and events[0]["group"] == "polymer"
    assert len(calls) == 1 and calls[0] == pytest.approx(ident.rule.deadline_s, abs=0.01)


#: The analytic contacts report the touch with no switch delay.
BARE_NOW = SensorModel(layer_capacity_j_m2k=0.0, switch_delay_s=0.0)


def held_face_contact(seed: int, contact_time_s: float = 0.0):  # type: ignore[no-untyped-def]
    """Acrylic (e 570) at 18 C touched by a face held at 31 C behind 1e-3 m^2 K/W, 100 Hz, the
    simulator's 0.02 C thermocouple noise: the flux is h dT erfcx(b sqrt t) (synth.py) and
    depends on e and T0 almost only through e (31 - T0)."""
    return analytic_contact(
        570.0,
        18.0,
        31.0,
        1e-3,
        rate_hz=100.0,
        noise_c=0.02,
        seed=seed,
        contact_time_s=contact_time_s,
    )


@pytest.mark.slow  # many simulated contacts
@pytest.mark.parametrize("seed", [0, 1])
def test_a_declared_object_temperature_resolves_what_the_transient_cannot(seed: int) -> None:
    c = held_face_contact(seed)
    ((_, unknown_t0),) = run(OnlineIdentifier(BARE_NOW), c)
    # T0 unknown: e and T0 trade against each other. The identifier must say so: a broad
    # estimate, no candidate above a coin toss, many look-alikes.
    assert unknown_t0["uncertainty"] > 0.4
    assert unknown_t0["candidates"][0]["probability"] < 0.45
    assert len(unknown_t0["lookalikes"]) >= 2
    assert unknown_t0["object_temp_declared_c"] is None

    ident = OnlineIdentifier(BARE_NOW)
    ident.set_object_temperature(ObjectTemperature(18.0, 0.1))
    ((_, known),) = run(ident, c)
    assert known["effusivity"] == pytest.approx(570.0, rel=0.05)
    assert known["uncertainty"] < 0.06
    assert known["best"] == "acrylic"
    assert (known["object_temp_declared_c"], known["object_temp_declared_sd_c"]) == (18.0, 0.1)

    # Declared 3 K too warm: the transient fixes e (31 - T0), so e comes out 13/10 too high.
    ident.set_object_temperature(ObjectTemperature(21.0, 0.1))
    ((_, wrong),) = run(ident, held_face_contact(seed, contact_time_s=5.0))
    assert wrong["effusivity"] == pytest.approx(570.0 * 13.0 / 10.0, rel=0.05)


def test_a_declaration_applies_from_the_next_contact_on() -> None:
    c = held_face_contact(3)
    ident = OnlineIdentifier(BARE_NOW)
    events = []
    for t, temp, flux, on in zip(c.time_s, c.face_temp_c, c.flux_w, c.contact, strict=True):
        if t > c.contact_time_s + 0.1:  # mid-contact: too late for this one
            ident.set_object_temperature(ObjectTemperature(18.0, 0.1))
        event = ident.feed(float(t), float(temp), float(flux), bool(on))
        if event is not None:
            events.append(event)
    assert len(events) == 1 and events[0]["object_temp_declared_c"] is None
    assert ident.object_temperature == ObjectTemperature(18.0, 0.1)
    ident.set_object_temperature(None)
    assert ident.object_temperature is None


@pytest.mark.parametrize("temp_c, sd_c", [(math.nan, 0.3), (120.0, 0.3), (20.0, 0.0), (20.0, -1)])
def test_a_declared_temperature_is_checked(temp_c: float, sd_c: float) -> None:
    with pytest.raises(ValueError, match=r"object temperature|uncertainty"):
        ObjectTemperature(temp_c, sd_c)


def test_a_touch_right_after_a_model_swap_keeps_its_pre_contact_history() -> None:
    """A new sensor model (a calibration applied) replaces the identifier between contacts;
    the touch that follows within MIN_HISTORY_S of the swap used to be abandoned as "too little
    seen" (the CI failure of test_calibrate_save_and_apply, Dec 22): the free samples carry over."""
    c = analytic_contact(
        570.0, 18.0, 31.0, 2e-3, extra_flux_w_m2=-6000.0, rate_hz=200.0,
        noise_c=0.01, noise_w=0.002, seed=5, contact_time_s=10.0,
    )  # fmt: skip
    old = OnlineIdentifier(BARE)
    free = c.time_s < c.contact_time_s
    k_swap = int(free.sum()) - 2  # two free samples (10 ms) before the touch
    for t, temp, flux in zip(
        c.time_s[:k_swap], c.face_temp_c[:k_swap], c.flux_w[:k_swap], strict=True
    ):
        assert old.feed(float(t), float(temp), float(flux), False) is None

    def rest(ident: OnlineIdentifier) -> list[dict]:  # type: ignore[type-arg]
        out = []
        for t, temp, flux, on in zip(c.time_s[k_swap:], c.face_temp_c[k_swap:], c.flux_w[k_swap:],
                                     c.contact[k_swap:], strict=True):  # fmt: skip
            event = ident.feed(float(t), float(temp), float(flux), bool(on))
            if event is not None:
                out.append(event)
        return out

    bare = OnlineIdentifier(BARE)  # what the swap did before: nothing seen
    assert rest(bare) == [] and bare.contacts_abandoned == 1
    new = OnlineIdentifier(BARE)
    new.adopt_history(old)
    (event,) = rest(new)
    assert new.contacts_abandoned == 0 and event["group"] == "polymer"
