"""The sample-batch subscriber: real worker thread, analytic contact in loop-sized batches."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from server.identification.estimator import SensorModel
from server.identification.online import OnlineIdentifier
from server.identification.subscriber import COLUMNS, TelemetryIdentifier, station_model
from tests.server.identification.synth import analytic_contact

LOOP_COLUMNS = ("t_s", "T_display_c", "T_robot_c", "phi_master_w", "phi_slave_w", "contact")


def batches(rows: np.ndarray, size: int) -> list[np.ndarray]:
    return [rows[i : i + size] for i in range(0, rows.shape[0], size)]


def contact_rows() -> np.ndarray:
    c = analytic_contact(
        570.0, 18.0, 31.0, 2e-3, extra_flux_w_m2=-6000.0, noise_c=0.01, seed=4, rate_hz=500.0
    )
    n = c.time_s.size
    return np.column_stack(
        (c.time_s, np.full(n, 32.0), c.face_temp_c, np.zeros(n), c.flux_w, c.contact.astype(float))
    )


def wait_for(cond, timeout_s: float = 20.0) -> None:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < end:
        time.sleep(0.01)


def test_events_come_out_of_the_worker_thread() -> None:
    got: list[tuple[str, dict]] = []  # type: ignore[type-arg]
    ident = TelemetryIdentifier(
        LOOP_COLUMNS,
        lambda ev: got.append((threading.current_thread().name, ev)),
        OnlineIdentifier(SensorModel(layer_capacity_j_m2k=0.0)),
    ).start()
    try:
        for b in batches(contact_rows(), 10):
            ident.offer(b)
        wait_for(lambda: len(got) == 1)
    finally:
        ident.close()
    assert len(got) == 1
    thread, event = got[0]
    assert thread == "identification"
    assert event["type"] == "identification" and event["event"] == "identification"
    assert event["group"] == "polymer"
    assert ident.events_published == 1 and ident.errors == 0


def test_a_full_queue_drops_and_abandons_the_contact() -> None:
    got: list[dict] = []  # type: ignore[type-arg]
    ident = TelemetryIdentifier(LOOP_COLUMNS, got.append, max_batches=2)  # not started
    for b in batches(contact_rows(), 10)[:5]:
        ident.offer(b)
    assert ident.dropped_batches == 3
    ident.close()


def test_missing_columns_are_refused() -> None:
    with pytest.raises(ValueError, match="phi_slave_w"):
        TelemetryIdentifier(("t_s", "T_robot_c", "contact"), print)
    assert set(COLUMNS) <= set(LOOP_COLUMNS)


def test_a_failing_publisher_does_not_kill_the_worker() -> None:
    def boom(event: dict) -> None:  # type: ignore[type-arg]
        raise OSError("socket gone")

    ident = TelemetryIdentifier(
        LOOP_COLUMNS, boom, OnlineIdentifier(SensorModel(layer_capacity_j_m2k=0.0))
    ).start()
    try:
        for b in batches(contact_rows(), 25):
            ident.offer(b)
        wait_for(lambda: ident.errors == 1)
        assert ident._thread.is_alive()
    finally:
        ident.close()
    assert ident.errors == 1


def test_station_model_falls_back_to_defaults(tmp_path) -> None:  # type: ignore[no-untyped-def]
    assert station_model(None) == SensorModel()
    assert station_model(tmp_path, "nowhere") == SensorModel()
    bad = tmp_path / "identification" / "default.json"
    bad.parent.mkdir()
    bad.write_text("{")
    assert station_model(tmp_path) == SensorModel()
