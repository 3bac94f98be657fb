"""Station calibration: touch a few known objects, fit the sensing chain, store it per station.

What is fitted, and why. The estimator's model T_face = T0 + R q + A[q]/e (see `estimator`)
assumes the reported flux is the flux into the object. A real flux sensor's sensitivity is known
only to a few per cent (a gain g: q_true = g q_reported), and the series resistance R between the
thermocouple and the object (the sensor's own layer plus the interface) differs from station to
station. With objects of known effusivity e_i, each contact is linear in (T0_i, R_i) for a given g;
g is the one scalar that makes all of them fit best (bounded scalar search). R's prior for the
estimator is then the mean of the R_i, with their spread (never below 25 % of the mean: one
station's contacts vary with pressure and surface finish).

Storage: one JSON file per station in `<data_dir>/identification/<station>.json`, written
atomically (temp file + rename), so a crash never leaves half a calibration. A database table can
replace it later without changing `StationCalibration`.

Imports: numpy, scipy.optimize, the estimator, `files` (atomic writes).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from server.identification.errors import InvalidArgument
from server.identification.estimator import (
    FitProblem,
    FloatArray,
    IdentificationError,
    Noise,
    SensorModel,
    Window,
    bin_contact,
)
from server.identification.files import write_atomically

_STATION = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


class CalibrationError(InvalidArgument):
    """Calibration data or a stored calibration file is unusable."""


@dataclass(frozen=True, slots=True)
class CalibrationContact:
    """One touch of a known object: the slave's samples and the object's effusivity."""

    time_s: FloatArray
    face_temp_c: FloatArray
    flux_w: FloatArray
    contact_time_s: float
    effusivity: float
    name: str = ""


@dataclass(frozen=True, slots=True)
class StationCalibration:
    """A fitted sensing chain for one station, with what it was fitted from."""

    station: str
    model: SensorModel
    fitted_at: str = ""
    contacts: tuple[str, ...] = ()
    r_per_contact_m2k_w: tuple[float, ...] = ()
    chi2_per_point: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> str:
        body = asdict(self)
        body["model"] = asdict(self.model)
        return json.dumps(body, indent=2, allow_nan=True)

    @classmethod
    def from_json(cls, text: str) -> StationCalibration:
        try:
            body = json.loads(text)
            model = SensorModel(**body.pop("model"))
            body["contacts"] = tuple(body.get("contacts", ()))
            body["r_per_contact_m2k_w"] = tuple(body.get("r_per_contact_m2k_w", ()))
            return cls(model=model, **body)
        except (ValueError, TypeError, KeyError, AttributeError) as exc:
            raise CalibrationError(f"not a station calibration: {exc}") from exc


def _contact_residual(
    c: CalibrationContact, gain: float, model: SensorModel, window: Window, noise: Noise
) -> tuple[float, float, int]:
    """Best (T0, R) for one known contact at flux gain g: (weighted sse, R, points).

    R's prior is made uninformative here: calibration is where R is learnt, not assumed.
    """
    free = replace(model, flux_gain=gain, r_series_m2k_w=1e-3, r_series_sd_m2k_w=1.0)
    data = bin_contact(c.time_s, c.face_temp_c, c.flux_w, c.contact_time_s, window, free)
    prob = FitProblem(data, free, window, noise)
    logw = np.array([-math.log(c.effusivity)])
    n_fit = int(prob.fit.sum())

    def sse(log_r: float) -> float:
        res = prob.profile(np.array([math.exp(log_r)]), logw)[1][0, :n_fit]
        return float(res @ res)

    grid = np.log(np.geomspace(1e-5, 0.02, 40))
    res = prob.profile(np.exp(grid), np.full(grid.size, logw[0]))[1][:, :n_fit]
    k = int(np.argmin(np.sum(res**2, axis=1)))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    from scipy.optimize import minimize_scalar  # here: ~1 s of the server's start-up otherwise

    best = minimize_scalar(sse, bounds=(lo, hi), method="bounded", options={"xatol": 1e-4})
    return float(best.fun), math.exp(float(best.x)), n_fit


def fit_calibration(
    station: str,
    contacts: Sequence[CalibrationContact],
    base: SensorModel | None = None,
    window: Window | None = None,
    gain_bounds: tuple[float, float] = (0.5, 2.0),
) -> StationCalibration:
    """Fit the flux gain and the series-resistance prior from known contacts (>= 2, ideally
    materials far apart in effusivity, e.g. a metal, a stone and a polymer)."""
    check_station(station)
    base = base or SensorModel()
    window = window or Window()
    if len(contacts) < 2:
        raise CalibrationError("need at least two contacts with known objects")
    for c in contacts:
        if not (math.isfinite(c.effusivity) and c.effusivity > 0):
            raise CalibrationError(f"contact {c.name or '?'}: effusivity must be positive")

    noises = [_precontact_noise(c, base) for c in contacts]

    def total(gain: float) -> float:
        return sum(
            _contact_residual(c, gain, base, window, n)[0]
            for c, n in zip(contacts, noises, strict=True)
        )

    try:
        from scipy.optimize import minimize_scalar

        res = minimize_scalar(total, bounds=gain_bounds, method="bounded", options={"xatol": 1e-3})
        gain = float(res.x)
        fits = [
            _contact_residual(c, gain, base, window, n)
            for c, n in zip(contacts, noises, strict=True)
        ]
    except IdentificationError as exc:
        raise CalibrationError(str(exc)) from exc
    r = np.array([f[1] for f in fits])
    n = sum(f[2] for f in fits)
    chi2 = sum(f[0] for f in fits) / max(n, 1)
    r_mean = float(max(np.mean(r), 1e-5))
    r_sd = float(max(np.std(r), 0.25 * r_mean, 1e-4))
    model = replace(
        base,
        flux_gain=gain,
        r_series_m2k_w=r_mean,
        r_series_sd_m2k_w=r_sd,
    )
    return StationCalibration(
        station=station,
        model=model,
        fitted_at=datetime.now(UTC).isoformat(timespec="seconds"),
        contacts=tuple(c.name for c in contacts),
        r_per_contact_m2k_w=tuple(float(x) for x in r),
        chi2_per_point=chi2,
    )


def _precontact_noise(c: CalibrationContact, model: SensorModel) -> Noise:
    t = np.asarray(c.time_s, dtype=float)
    pre = (t <= c.contact_time_s) & (t > c.contact_time_s - 1.0)
    return Noise.from_precontact(
        np.asarray(c.face_temp_c, dtype=float)[pre], np.asarray(c.flux_w, dtype=float)[pre], model
    )


def check_station(station: str) -> str:
    if not _STATION.match(station):
        raise CalibrationError(
            f"station name {station!r}: use 1-64 letters, digits, '_', '-' or '.'"
        )
    return station


def calibration_path(data_dir: Path, station: str) -> Path:
    return Path(data_dir) / "identification" / f"{check_station(station)}.json"


def save_calibration(data_dir: Path, cal: StationCalibration) -> Path:
    """Write atomically; returns the file's path."""
    return write_atomically(calibration_path(data_dir, cal.station), cal.to_json(), ".cal-")


def load_calibration(data_dir: Path, station: str) -> StationCalibration | None:
    """The station's stored calibration, or None when it has none. Raises on a corrupt file."""
    path = calibration_path(data_dir, station)
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    try:
        return StationCalibration.from_json(text)
    except CalibrationError as exc:
        raise CalibrationError(f"{path}: {exc}") from exc
