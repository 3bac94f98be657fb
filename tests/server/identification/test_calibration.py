"""Station calibration on analytic contacts with a known sensor gain error and resistance."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from server.identification.calibration import (
    CalibrationContact,
    CalibrationError,
    StationCalibration,
    fit_calibration,
    load_calibration,
    save_calibration,
)
from server.identification.estimator import SensorModel
from tests.server.identification.synth import analytic_contact

BARE = SensorModel(layer_capacity_j_m2k=0.0)


def known_contact(
    e: float, name: str, gain_error: float, r: float, seed: int
) -> CalibrationContact:
    c = analytic_contact(
        e, 20.0, 32.0, r, extra_flux_w_m2=-5000.0, noise_c=0.01, seed=seed, rate_hz=500.0
    )
    # The sensor under-reads by `gain_error`: the calibration must find the factor back.
    return CalibrationContact(c.time_s, c.face_temp_c, c.flux_w / gain_error, 0.0, e, name)


def test_fit_recovers_gain_and_resistance() -> None:
    contacts = [
        known_contact(24000.0, "aluminum", 1.1, 1e-3, 1),
        known_contact(1600.0, "glass", 1.1, 1e-3, 2),
        known_contact(570.0, "acrylic", 1.1, 1e-3, 3),
    ]
    cal = fit_calibration("bench-1", contacts, base=BARE)
    assert cal.model.flux_gain == pytest.approx(1.1, rel=0.03)
    assert cal.model.r_series_m2k_w == pytest.approx(1e-3, rel=0.1)
    assert cal.model.r_series_sd_m2k_w >= 0.25 * cal.model.r_series_m2k_w
    assert cal.contacts == ("aluminum", "glass", "acrylic")
    assert cal.chi2_per_point < 3.0


def test_calibration_round_trips_through_its_file(tmp_path: Path) -> None:
    cal = StationCalibration("lab-A", SensorModel(flux_gain=1.07, r_series_m2k_w=6e-4))
    path = save_calibration(tmp_path, cal)
    assert path == tmp_path / "identification" / "lab-A.json"
    assert load_calibration(tmp_path, "lab-A") == cal
    assert load_calibration(tmp_path, "other") is None
    assert not list(path.parent.glob(".cal-*"))  # no temp file left behind


def test_bad_calibration_input_is_refused(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="at least two"):
        fit_calibration("s", [known_contact(570.0, "a", 1.0, 1e-3, 1)], base=BARE)
    with pytest.raises(CalibrationError, match="station name"):
        save_calibration(tmp_path, StationCalibration("../evil", SensorModel()))
    path = tmp_path / "identification" / "broken.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({"station": "broken", "model": {"area_m2": -1}}))
    with pytest.raises(CalibrationError, match=r"broken\.json"):
        load_calibration(tmp_path, "broken")
    path.write_text("{not json")
    with pytest.raises(CalibrationError):
        load_calibration(tmp_path, "broken")
    assert path.read_text() == "{not json"  # a bad file is reported, never overwritten


def test_known_contacts_must_have_a_positive_effusivity() -> None:
    c = known_contact(570.0, "a", 1.0, 1e-3, 1)
    bad = CalibrationContact(c.time_s, c.face_temp_c, c.flux_w, 0.0, -5.0, "bad")
    with pytest.raises(CalibrationError, match="effusivity"):
        fit_calibration("s", [c, bad], base=BARE)
