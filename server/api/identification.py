"""Station calibration of the material identifier, from the console: touch known objects, fit, save.

The fitting is `server.identification.calibration` (docs/identification.md "Calibration per
station"); this router makes it a step an experimenter can run on a live station:

    GET    /api/identification/calibration           stored calibration (or defaults) + pending
    POST   /api/identification/calibration/contacts  {"material": "glass"} or
                                                     {"name": "my tile", "effusivity": 1500}
    DELETE /api/identification/calibration/contacts  discard the pending contacts
    POST   /api/identification/calibration/fit       fit (>= 2 contacts), save, apply live

Capturing takes the slave's most recent *completed* contact (released, or held past
`ContactRecorder.post_s`) exactly as the identifier saw it, with the second before it (the
sensor noise), and labels it with the object's known effusivity (W s^0.5 m^-2 K^-1). The touch
instant is the first contact sample less the sensor model's switch delay, as the online
identifier and bench/identification_eval.py's `calibrate()` take it.

A fit runs off the event loop (it takes ~0.1-1 s). It is saved atomically per station
(`save_calibration`) and then applied to the running identifier: the next contact is identified
with the new `SensorModel`. A fit that fails, or that lands on the flux-gain search bound (a
mislabelled object does that), is refused with a 422 and nothing stored or applied changes.

Errors: 401 without the experimenter's token; 503 when identification is off; 409 for the
step's order (no contact yet, a contact in progress, the same contact twice, too few contacts,
a fit already running); 422 for bad data (unknown material, effusivity not a positive finite
number, a contact shorter than `MIN_CONTACT_S`, a touch the loop was late at, a failed fit).
Pending contacts live in memory only: a restart discards them, the stored calibration stays.
"""

from __future__ import annotations

import asyncio
import math
import threading
from dataclasses import asdict, dataclass, field, replace
from datetime import UTC, datetime
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Request, status
from pydantic import BaseModel, ConfigDict, Field

from drivers.sim.materials import MATERIALS
from server.api.deps import Experimenter, SettingsDep
from server.identification.calibration import (
    CalibrationContact,
    CalibrationError,
    StationCalibration,
    fit_calibration,
    load_calibration,
    save_calibration,
)
from server.identification.subscriber import CapturedContact, TelemetryIdentifier
from server.settings import Settings

router = APIRouter(tags=["identification"])

#: Shortest usable calibration contact, s: the fit window skips the first 30 ms and the
#: online identifier itself decides no earlier than 0.4 s (`DecisionRule.min_after_s`).
MIN_CONTACT_S = 0.5
MIN_CONTACTS = 2
MAX_CONTACTS = 12
#: The flux-gain search interval of `fit_calibration`; a result this close (relative) to
#: either end is the search giving up, not a measurement.
GAIN_BOUNDS = (0.5, 2.0)
GAIN_EDGE = 0.03
#: Residual chi^2 per point above which the fit is saved but flagged. On the simulator (the
#: contacts of tests/server/api/test_identification_calibration.py) a correctly labelled set
#: on a quiet machine gives 1.0-1.2, one with a contact the loop was late around ~6, a
#: mislabelled one ~40.
CHI2_WARN = 3.0
#: A first contact sample later than this many sample periods after the last free one is
#: refused: the touch instant is taken from it. Measured on simulated 500 Hz contacts
#: (aluminum, glass, acrylic; bench/identification_eval.py's `run_contact`) by deleting samples:
#: one late first sample moved the fitted gain by 2-4 %, three by 5-10 %; 8 ms missing later in
#: the contact changed it by < 0.2 %.
TOUCH_GAP_MAX = 1.5


class KnownObjectIn(BaseModel):
    """The object the last contact touched: a catalogue material, or a name and effusivity.

    Only types are checked by pydantic; the values are checked by `label()` in the route, so
    an infinite or NaN effusivity gets a 422 (pydantic's own error would echo the value, which
    JSON cannot carry).
    """

    model_config = ConfigDict(extra="forbid")

    material: str | None = Field(None, description="a name from GET /api/sim/materials")
    name: str | None = Field(None, min_length=1, max_length=64, description="custom object")
    effusivity: float | None = Field(
        None, description="the custom object's effusivity, W s^0.5 m^-2 K^-1 (positive)"
    )

    def label(self) -> tuple[str, float]:
        """(name, effusivity), or a 422 naming the field at fault."""
        if self.material is not None:
            if self.name is not None or self.effusivity is not None:
                raise _field_error(
                    "material", "give either a material, or a name and an effusivity, not both"
                )
            if self.material not in MATERIALS:
                raise _field_error(
                    "material",
                    f"unknown material {self.material!r}; known: {', '.join(MATERIALS)}",
                )
            return self.material, MATERIALS[self.material].effusivity
        if self.name is None or self.effusivity is None:
            missing = (
                "material"
                if self.name is None and self.effusivity is None
                else ("name" if self.name is None else "effusivity")
            )
            raise _field_error(missing, "give a material, or both a name and an effusivity")
        if not (math.isfinite(self.effusivity) and self.effusivity > 0):
            raise _field_error("effusivity", "must be a positive finite number (W s^0.5 m^-2 K^-1)")
        return self.name, self.effusivity


def _field_error(field: str, message: str) -> HTTPException:
    """A 422 in FastAPI's own list form, naming the field (the console outlines its input)."""
    return HTTPException(
        422, detail=[{"loc": ["body", field], "msg": message, "type": "value_error"}]
    )


@dataclass(frozen=True, slots=True)
class PendingContact:
    captured: CapturedContact
    name: str
    effusivity: float
    material: str | None
    contact_time_s: float
    captured_at: str

    def as_dict(self) -> dict[str, Any]:
        c = self.captured
        return {
            "seq": c.seq,
            "name": self.name,
            "material": self.material,
            "effusivity": self.effusivity,
            "duration_s": round(c.duration_s, 4),
            "released": c.released,
            "samples": int(c.contact.sum()),
            "precontact_samples": int((~c.contact).sum()),
            "period_s": _finite(c.period_s, 6),
            "touch_gap_s": _finite(c.touch_gap_s, 6),
            "captured_at": self.captured_at,
        }

    def for_fit(self) -> CalibrationContact:
        c = self.captured
        return CalibrationContact(
            c.time_s, c.face_temp_c, c.flux_w, self.contact_time_s, self.effusivity, self.name
        )


def _finite(x: float, digits: int) -> float | None:
    return round(x, digits) if math.isfinite(x) else None


@dataclass
class CalibrationSession:
    """The contacts captured so far (in memory, one per app), and the fit-in-progress guard.

    `lock` guards both: the sync routes run in the server's thread pool, the fit on the loop.
    """

    contacts: list[PendingContact] = field(default_factory=list)
    fitting: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock)


def get_identifier(request: Request) -> TelemetryIdentifier:
    ident = request.app.state.identifier
    if ident is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "material identification is off")
    return ident  # type: ignore[no-any-return]


def get_session(request: Request) -> CalibrationSession:
    state = request.app.state
    session = state.calibration_session
    if session is None:
        session = state.calibration_session = CalibrationSession()
    return session  # type: ignore[no-any-return]


IdentifierDep = Annotated[TelemetryIdentifier, Depends(get_identifier)]
SessionDep = Annotated[CalibrationSession, Depends(get_session)]


def _calibration_body(cal: StationCalibration) -> dict[str, Any]:
    m = cal.model
    return {
        "station": cal.station,
        "calibrated": True,
        "flux_gain": m.flux_gain,
        "r_series_m2k_w": m.r_series_m2k_w,
        "r_series_sd_m2k_w": m.r_series_sd_m2k_w,
        "chi2_per_point": cal.chi2_per_point,
        "fitted_at": cal.fitted_at,
        "contacts": list(cal.contacts),
        "r_per_contact_m2k_w": list(cal.r_per_contact_m2k_w),
        "model": asdict(m),
        "extra": cal.extra,
    }


def _state(
    settings: Settings, ident: TelemetryIdentifier, session: CalibrationSession
) -> dict[str, Any]:
    live = ident.model
    try:
        cal = load_calibration(settings.data_dir, settings.station)
        error = None
    except CalibrationError as exc:
        cal, error = None, str(exc)
    if cal is not None:
        body = _calibration_body(cal)
    else:
        defaults = type(live)()
        body = {
            "station": settings.station,
            "calibrated": False,
            "flux_gain": defaults.flux_gain,
            "r_series_m2k_w": defaults.r_series_m2k_w,
            "r_series_sd_m2k_w": defaults.r_series_sd_m2k_w,
            "chi2_per_point": None,
            "fitted_at": None,
            "contacts": [],
            "r_per_contact_m2k_w": [],
            "model": asdict(defaults),
            "extra": {},
        }
    last = ident.last_contact()
    body.update(
        error=error,
        applied=cal is not None and live == cal.model,
        model_pending=ident.model_pending,
        live_model=asdict(live),
        pending=[p.as_dict() for p in session.contacts],
        last_contact=None
        if last is None
        else {"seq": last.seq, "duration_s": round(last.duration_s, 4), "released": last.released},
        contact_in_progress=ident.contacts.recording,
        min_contacts=MIN_CONTACTS,
        min_contact_s=MIN_CONTACT_S,
    )
    return body


def _conflict(message: str) -> HTTPException:
    return HTTPException(status.HTTP_409_CONFLICT, detail=message)


def _unprocessable(message: str) -> HTTPException:
    return HTTPException(422, detail=message)


@router.get("/api/identification/calibration", summary="The station's identification calibration")
def get_calibration(
    settings: SettingsDep, ident: IdentifierDep, session: SessionDep, _: Experimenter
) -> dict[str, Any]:
    return _state(settings, ident, session)


@router.post(
    "/api/identification/calibration/contacts",
    status_code=status.HTTP_201_CREATED,
    summary="Label the last completed contact as a touch of a known object",
)
def capture_contact(
    body: KnownObjectIn,
    settings: SettingsDep,
    ident: IdentifierDep,
    session: SessionDep,
    _: Experimenter,
) -> dict[str, Any]:
    name, effusivity = body.label()
    with session.lock:
        pending = _capture(name, effusivity, body.material, ident, session)
        session.contacts.append(pending)
    return {"captured": pending.as_dict(), **_state(settings, ident, session)}


def _capture(
    name: str,
    effusivity: float,
    material: str | None,
    ident: TelemetryIdentifier,
    session: CalibrationSession,
) -> PendingContact:
    """The last completed contact, labelled, or the reason it cannot be (under the lock)."""
    if session.fitting:
        raise _conflict("a fit is running: capture after it ends")
    if ident.contacts.recording:
        raise _conflict(
            "a contact is in progress: hold it at least 1.2 s or release it, then capture"
        )
    last = ident.last_contact()
    if last is None:
        raise _conflict("no completed contact yet: touch the known object, hold it about 1 s")
    for p in session.contacts:
        if p.captured.seq == last.seq:
            raise _conflict(
                f"the last contact (#{last.seq}) is already captured as {p.name!r}: "
                "touch the next object first"
            )
    if last.duration_s < MIN_CONTACT_S:
        raise _unprocessable(
            f"the last contact lasted {last.duration_s:.2f} s: a calibration contact needs at "
            f"least {MIN_CONTACT_S:g} s (hold the object about 1 s)"
        )
    if not math.isfinite(last.touch_gap_s):
        raise _unprocessable(
            "the last contact has no free samples before its touch: release, wait a second, "
            "touch again"
        )
    if last.touch_gap_s > TOUCH_GAP_MAX * last.period_s:
        raise _unprocessable(
            f"the loop was late at the touch (first contact sample {1e3 * last.touch_gap_s:.1f} "
            f"ms after the last free one, period {1e3 * last.period_s:.1f} ms): its instant is "
            "uncertain; touch this object again"
        )
    if len(session.contacts) >= MAX_CONTACTS:
        raise _conflict(f"{MAX_CONTACTS} contacts are pending: fit them or discard them")
    return PendingContact(
        captured=last,
        name=name,
        effusivity=float(effusivity),
        material=material,
        contact_time_s=last.first_contact_t_s - ident.model.switch_delay_s,
        captured_at=datetime.now(UTC).isoformat(timespec="seconds"),
    )


@router.delete(
    "/api/identification/calibration/contacts", summary="Discard the pending calibration contacts"
)
def discard_contacts(
    settings: SettingsDep, ident: IdentifierDep, session: SessionDep, _: Experimenter
) -> dict[str, Any]:
    with session.lock:
        if session.fitting:
            raise _conflict("a fit is running: wait for it to end")
        n = len(session.contacts)
        session.contacts.clear()
    return {"discarded": n, **_state(settings, ident, session)}


def _fit_and_save(
    settings: Settings, contacts: list[PendingContact], ident: TelemetryIdentifier
) -> StationCalibration:
    """In a worker thread: fit, refuse a fit at the search bound, save atomically."""
    cal = fit_calibration(
        settings.station,
        [p.for_fit() for p in contacts],
        base=ident.model,
        gain_bounds=GAIN_BOUNDS,
    )
    gain = cal.model.flux_gain
    lo, hi = GAIN_BOUNDS
    if not (lo * (1 + GAIN_EDGE) < gain < hi * (1 - GAIN_EDGE)):
        raise CalibrationError(
            f"the flux gain ran to its search bound ({gain:.3f}, allowed {lo:g}-{hi:g}): "
            "the contacts do not fit their objects' effusivities; check each object's label"
        )
    cal = replace(
        cal,
        extra={
            "effusivity": [p.effusivity for p in contacts],
            "materials": [p.material for p in contacts],
            "duration_s": [round(p.captured.duration_s, 4) for p in contacts],
        },
    )
    save_calibration(settings.data_dir, cal)
    return cal


@router.post(
    "/api/identification/calibration/fit",
    summary="Fit the pending contacts, save the station's calibration and apply it",
)
async def fit(
    settings: SettingsDep, ident: IdentifierDep, session: SessionDep, _: Experimenter
) -> dict[str, Any]:
    with session.lock:
        if session.fitting:
            raise _conflict("a fit is already running")
        contacts = list(session.contacts)
        if len(contacts) < MIN_CONTACTS:
            raise _conflict(
                f"need at least {MIN_CONTACTS} contacts with known objects to fit "
                f"(have {len(contacts)}): best far apart in effusivity, e.g. a metal, a glass "
                "and a polymer"
            )
        session.fitting = True
    try:
        cal = await asyncio.to_thread(_fit_and_save, settings, contacts, ident)
        ident.set_model(cal.model)
        with session.lock:
            session.contacts.clear()
    except CalibrationError as exc:
        raise _unprocessable(f"calibration failed, nothing saved: {exc}") from exc
    except OSError as exc:
        raise HTTPException(
            status.HTTP_500_INTERNAL_SERVER_ERROR, f"could not save the calibration: {exc}"
        ) from exc
    finally:
        with session.lock:
            session.fitting = False
    warnings = []
    if cal.chi2_per_point is not None and cal.chi2_per_point > CHI2_WARN:
        warnings.append(
            f"residual chi2 per point {cal.chi2_per_point:.1f} (> {CHI2_WARN:g}): the contacts "
            "fit their labels poorly; check the objects and recalibrate if in doubt"
        )
    return {
        "fitted": _calibration_body(cal),
        "warnings": warnings,
        **_state(settings, ident, session),
    }
