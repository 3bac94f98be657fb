"""The identifier's worker under load: holes in the samples, late declarations, the deadline.

Real worker thread, real `OnlineIdentifier`, analytic contacts in loop-sized batches; the load is
made by holding the worker back (it is started late, so its bounded queue really overflows and
batches are really dropped) and by the wall clock passing, not by replacing any part.
"""

from __future__ import annotations

import time

import numpy as np

from server.identification.estimator import SensorModel
from server.identification.online import DecisionRule, OnlineIdentifier
from server.identification.subscriber import TelemetryIdentifier
from tests.server.identification.synth import analytic_contact

LOOP_COLUMNS = ("t_s", "T_display_c", "T_robot_c", "phi_slave_w", "contact", "tick")
RATE_HZ = 500.0
BATCH = 10  # 20 ms at 500 Hz
BARE = SensorModel(layer_capacity_j_m2k=0.0)


def contact_rows(t0_s: float = 0.0, tick0: int = 0, object_c: float = 18.0) -> np.ndarray:
    """1 s free, 1.2 s touching acrylic-like (e 570), then 0.5 s free again: one contact."""
    c = analytic_contact(
        570.0,
        object_c,
        31.0,
        2e-3,
        extra_flux_w_m2=-6000.0,
        noise_c=0.01,
        seed=4,
        rate_hz=RATE_HZ,
        contact_time_s=t0_s,
    )
    n_free = round(0.5 * RATE_HZ)
    t = np.concatenate((c.time_s, c.time_s[-1] + np.arange(1, n_free + 1) / RATE_HZ))
    face = np.concatenate((c.face_temp_c, np.full(n_free, c.face_temp_c[0])))
    flux = np.concatenate((c.flux_w, np.zeros(n_free)))
    contact = np.concatenate((c.contact, np.zeros(n_free, dtype=bool)))
    n = t.size
    return np.column_stack(
        (t, np.full(n, 32.0), face, flux, contact.astype(float), tick0 + np.arange(n))
    )


def batches(rows: np.ndarray) -> list[np.ndarray]:
    return [rows[i : i + BATCH] for i in range(0, rows.shape[0], BATCH)]


def first_touch_batch(parts: list[np.ndarray]) -> int:
    return next(i for i, b in enumerate(parts) if np.any(b[:, 4] > 0.5))


def wait_for(cond, timeout_s: float = 60.0) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < end:
        time.sleep(0.01)
    return bool(cond())


def test_a_contact_whose_touch_was_dropped_gets_no_answer() -> None:
    """The queue holds the free second; the touch and the first 0.3 s of contact overflow it and
    are dropped; the rest of the contact comes once the worker runs. No answer for it (on main
    the worker took its middle for a new touch and named a material), and the next, whole
    contact is identified."""
    got: list[dict] = []  # type: ignore[type-arg]
    first = batches(contact_rows())
    k = first_touch_batch(first)
    ident = TelemetryIdentifier(
        LOOP_COLUMNS, got.append, OnlineIdentifier(BARE), max_batches=k
    )  # not started: the queue fills up
    resume = k + round(0.3 * RATE_HZ / BATCH)
    for b in first[:resume]:
        ident.offer(b)
    assert ident.dropped_batches == resume - k
    ident.start()
    try:
        assert wait_for(lambda: ident.status()["backlog_batches"] == 0)
        n = contact_rows().shape[0]
        second = contact_rows(t0_s=float(contact_rows()[-1, 0]) + 1.0 + 1 / RATE_HZ, tick0=n)
        for b in first[resume:] + batches(second):  # paced: no more drops from here on
            assert wait_for(lambda: ident.status()["backlog_batches"] < k // 2)
            ident.offer(b)
        assert wait_for(lambda: len(got) >= 1 and ident.status()["backlog_batches"] == 0)
        time.sleep(0.2)  # a late, wrong second event would show here
    finally:
        ident.close()
    assert len(got) == 1, [(e["best"], e["contact_t_s"]) for e in got]
    assert got[0]["contact_t_s"] > second[0, 0] and got[0]["group"] == "polymer"
    status = ident.status()
    assert status["contacts_abandoned"] == 1 and status["holes"] == 1
    assert status["dropped_batches"] == resume - k


def test_samples_lost_upstream_are_a_hole_too() -> None:
    """Ticks jump in the middle of a contact (the control process dropped batches to the
    server): the contact is abandoned, not answered from what is left of it."""
    got: list[dict] = []  # type: ignore[type-arg]
    rows = contact_rows()
    touch = int(np.argmax(rows[:, 4] > 0.5))
    lost = slice(touch + 50, touch + 80)  # 60 ms missing, 0.1 s after the touch
    kept = np.concatenate((rows[: lost.start], rows[lost.stop :]))
    ident = TelemetryIdentifier(LOOP_COLUMNS, got.append, OnlineIdentifier(BARE)).start()
    try:
        for b in batches(kept):
            ident.offer(b)
        assert wait_for(lambda: ident.status()["backlog_batches"] == 0)
        time.sleep(0.2)
    finally:
        ident.close()
    assert got == []
    assert ident.status()["holes"] == 1 and ident.status()["contacts_abandoned"] == 1


def test_a_few_samples_lost_upstream_only_thin_the_data() -> None:
    """The control process drops 2-sample batches when the server's event loop is starved:
    such losses (4 ms here, three times in the contact) are no hole; the contact is answered."""
    got: list[dict] = []  # type: ignore[type-arg]
    rows = contact_rows()
    touch = int(np.argmax(rows[:, 4] > 0.5))
    drop = np.zeros(rows.shape[0], dtype=bool)
    for at in (touch + 60, touch + 150, touch + 300):
        drop[at : at + 2] = True
    ident = TelemetryIdentifier(LOOP_COLUMNS, got.append, OnlineIdentifier(BARE)).start()
    try:
        for b in batches(rows[~drop]):
            ident.offer(b)
        assert wait_for(lambda: len(got) == 1)
    finally:
        ident.close()
    assert got[0]["group"] == "polymer"
    assert ident.status()["holes"] == 0 and ident.status()["contacts_abandoned"] == 0


def test_a_declaration_after_the_release_does_not_reach_back_to_the_contact() -> None:
    """Declare 18 C, touch, release, declare 35 C, all before the worker reaches the contact:
    the event reports 18 (on main the lagging worker applied 35 to it)."""
    got: list[dict] = []  # type: ignore[type-arg]
    ident = TelemetryIdentifier(LOOP_COLUMNS, got.append, OnlineIdentifier(BARE))
    ident.declare_object_temperature(18.0)
    for b in batches(contact_rows()):
        ident.offer(b)
    ident.declare_object_temperature(35.0)
    assert ident.object_temperature is not None and ident.object_temperature.temp_c == 35.0
    ident.start()
    try:
        assert wait_for(lambda: len(got) == 1)
        later = contact_rows(t0_s=10.0, tick0=100_000)
        for b in batches(later):
            ident.offer(b)
        assert wait_for(lambda: len(got) == 2)
    finally:
        ident.close()
    assert got[0]["object_temp_declared_c"] == 18.0
    assert got[0]["object_temp_c"] is not None and abs(got[0]["object_temp_c"] - 18.0) < 1.0
    assert got[1]["object_temp_declared_c"] == 35.0  # the next contact takes the new one


def test_the_answer_comes_at_the_wall_clock_deadline_with_the_samples_there_are() -> None:
    """The loop stalls 0.5 s into the contact (no more samples reach the server): the worker
    decides at the deadline with what it has, instead of waiting for samples that do not come."""
    got: list[tuple[float, dict]] = []  # type: ignore[type-arg]
    rule = DecisionRule(group_probability=1.01)  # never confident early: only a deadline decides
    rows = contact_rows()
    touch = int(np.argmax(rows[:, 4] > 0.5))
    ident = TelemetryIdentifier(
        LOOP_COLUMNS,
        lambda ev: got.append((time.monotonic(), ev)),
        OnlineIdentifier(BARE, rule=rule),
        deadline_wall_s=0.6,
    ).start()
    try:
        sent_at = None
        for b in batches(rows[: touch + round(0.5 * RATE_HZ)]):
            ident.offer(b)
            if sent_at is None and np.any(b[:, 4] > 0.5):
                sent_at = time.monotonic()
        assert sent_at is not None
        assert wait_for(lambda: len(got) == 1, timeout_s=30.0)
    finally:
        ident.close()
    at, event = got[0]
    assert event["after_s"] < 0.55  # decided on the 0.5 s it had
    assert at - sent_at >= 0.6 - 0.35  # at the deadline less the decision's (estimated) cost
    assert ident.status()["decided_at_deadline"] == 1
    assert ident.status()["latency_s"]["n"] == 1
