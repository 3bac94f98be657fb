"""What the experimenter tells the identifier of the objects: their temperature, the lab's library.

    GET    /api/identification/object-temperature   {"declared", "temp_c", "sd_c"}
    PUT    /api/identification/object-temperature   {"temp_c": C, "sd_c": K = 0.3}
    DELETE /api/identification/object-temperature   forget it
    GET    /api/identification/library              {"source": "handbook"|"lab", "candidates"}
    POST   /api/identification/library              {"name", "group", "effusivity"?, "rel_sd"?}
    DELETE /api/identification/library/{name}

The object temperature. The contact transient fixes e (T_face - T0) far better than e and T0
apart (bench/identification_limits.py); a declared T0 (a conditioned object, a logged room
temperature) becomes the prior of T0 (`OnlineIdentifier.set_object_temperature`) from the next
contact on, and the effusivity is then pinned to a few per cent. Bounds are `ObjectTemperature`'s:
-20..80 C, sd 0.01..20 K. A running session's trials declare their own stimuli's temperatures
(server/experiments/runner.py) and clear the declaration at each withdraw: the last declaration
wins, whoever made it.

The lab's library (`server.identification.library`: `<data_dir>/identification/library.json`)
replaces the handbook catalogue (8 % spread per named material) by the lab's own measured objects
(`CALIBRATED_REL_SD`, 2 %). An object added without an effusivity takes the last identification
event's estimate, and only one made under a declared object temperature with sd(e)/e <=
`MAX_ADD_REL_SD`; its rel_sd defaults to max(CALIBRATED_REL_SD, that event's sd(e)/e). Every
change is written atomically, then swapped into the running identifier between contacts
(`TelemetryIdentifier.set_classifier`); deleting the last object removes the file (back to the
handbook). A library file that cannot be used is never overwritten: edits are refused (409) until
the lab fixes or removes it.

Errors: 401 without the experimenter's token; 503 identification off; 422 naming the field; 409
for a duplicate name, a corrupt file, or no usable last estimate (the sentence says what to do);
404 deleting an object the lab library does not hold.
"""

from __future__ import annotations

import math
import threading
from typing import Any

from fastapi import APIRouter, HTTPException, status
from pydantic import BaseModel, ConfigDict, Field

from server.api.deps import Experimenter, SettingsDep
from server.api.identification import IdentifierDep
from server.identification.classifier import CALIBRATED_REL_SD, OBJECT_GROUPS, UNKNOWN, Candidate
from server.identification.library import (
    MAX_NAME_CHARS,
    LibraryError,
    candidate_dict,
    classifier_for,
    library_path,
    load_library,
    save_library,
)
from server.identification.online import ObjectTemperature
from server.identification.subscriber import TelemetryIdentifier
from server.settings import Settings

router = APIRouter(tags=["identification"])

OBJECT_TEMP = "/api/identification/object-temperature"
LIBRARY = "/api/identification/library"
#: Largest sd(e)/e of an estimate that may become a lab object (a lab object's spread is its
#: measurement's: with T0 unknown the estimate is ~13 % in open loop, bench/identification_limits).
MAX_ADD_REL_SD = 0.05
#: `ObjectTemperature`'s bounds (server/identification/online.py), for the 422 messages.
TEMP_RANGE_C = (-20.0, 80.0)
SD_RANGE_K = (0.01, 20.0)

#: One library edit at a time (the routes run in the server's thread pool).
_LIBRARY_LOCK = threading.Lock()


def _field_error(field: str, message: str) -> HTTPException:
    """A 422 in FastAPI's own list form, naming the field (the console outlines its input)."""
    return HTTPException(
        422, detail=[{"loc": ["body", field], "msg": message, "type": "value_error"}]
    )


def _conflict(message: str) -> HTTPException:
    return HTTPException(status.HTTP_409_CONFLICT, detail=message)


# ---- the object temperature --------------------------------------------------------------


class ObjectTemperatureIn(BaseModel):
    """Types only; the values are checked in the route (a NaN must get a 422, and pydantic's
    own error would echo it, which JSON cannot carry)."""

    model_config = ConfigDict(extra="forbid")

    temp_c: float = Field(description="the objects' temperature, C (-20..80)")
    sd_c: float = Field(0.3, description="its uncertainty (one sd), K (0.01..20)")

    def checked(self) -> ObjectTemperature:
        lo, hi = TEMP_RANGE_C
        if not (math.isfinite(self.temp_c) and lo <= self.temp_c <= hi):
            raise _field_error("temp_c", f"must be a temperature in {lo:g}..{hi:g} C")
        lo, hi = SD_RANGE_K
        if not (math.isfinite(self.sd_c) and lo <= self.sd_c <= hi):
            raise _field_error("sd_c", f"must be an uncertainty in {lo:g}..{hi:g} K")
        return ObjectTemperature(self.temp_c, self.sd_c)


def _declaration(ident: TelemetryIdentifier) -> dict[str, Any]:
    d = ident.object_temperature
    return {
        "declared": d is not None,
        "temp_c": None if d is None else d.temp_c,
        "sd_c": None if d is None else d.sd_c,
    }


@router.get(OBJECT_TEMP, summary="The declared temperature of the objects touched next")
def get_object_temperature(ident: IdentifierDep, _: Experimenter) -> dict[str, Any]:
    return _declaration(ident)


@router.put(OBJECT_TEMP, summary="Declare the objects' temperature (the identifier's T0 prior)")
def put_object_temperature(
    body: ObjectTemperatureIn, ident: IdentifierDep, _: Experimenter
) -> dict[str, Any]:
    declared = body.checked()
    ident.declare_object_temperature(declared.temp_c, declared.sd_c)
    return _declaration(ident)


@router.delete(OBJECT_TEMP, summary="Forget the declared object temperature")
def delete_object_temperature(ident: IdentifierDep, _: Experimenter) -> dict[str, Any]:
    ident.declare_object_temperature(None)
    return _declaration(ident)


# ---- the lab's library ---------------------------------------------------------------------


class LibraryObjectIn(BaseModel):
    """A lab object; without `effusivity`, the last identification event's estimate."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(description=f"1-{MAX_NAME_CHARS} characters, unique in the library")
    group: str = Field(description=f"one of {', '.join(OBJECT_GROUPS)}")
    effusivity: float | None = Field(None, description="W s^0.5 m^-2 K^-1 (positive)")
    rel_sd: float | None = Field(None, description="relative sd of its effusivity, 0 < x < 1")

    def checked_name(self) -> str:
        name = self.name.strip()
        if not 1 <= len(name) <= MAX_NAME_CHARS:
            raise _field_error("name", f"must be 1-{MAX_NAME_CHARS} characters")
        if name == UNKNOWN:
            raise _field_error("name", f"{UNKNOWN!r} is the classifier's own answer")
        if self.group not in OBJECT_GROUPS:
            raise _field_error("group", f"must be one of {', '.join(OBJECT_GROUPS)}")
        if self.effusivity is not None and not (
            math.isfinite(self.effusivity) and self.effusivity > 0
        ):
            raise _field_error("effusivity", "must be a positive finite number (W s^0.5 m^-2 K^-1)")
        if self.rel_sd is not None and not (math.isfinite(self.rel_sd) and 0 < self.rel_sd < 1):
            raise _field_error("rel_sd", "must be a relative spread between 0 and 1 (0.02 = 2 %)")
        return name


def _file_state(settings: Settings) -> tuple[tuple[Candidate, ...], str | None]:
    """(the lab's objects on disk, or () without a file; the reason the file is unusable)."""
    try:
        return load_library(settings.data_dir) or (), None
    except LibraryError as exc:
        return (), str(exc)


def _library_body(settings: Settings, ident: TelemetryIdentifier) -> dict[str, Any]:
    _, error = _file_state(settings)
    path = library_path(settings.data_dir)
    return {
        "source": ident.library_source,
        "candidates": [candidate_dict(c) for c in ident.classifier.library],
        "path": str(path) if path.exists() else None,
        "error": error,
    }


def _editable(settings: Settings) -> tuple[Candidate, ...]:
    """The lab's objects, or a 409 when the file on disk cannot be used (never overwritten)."""
    lab, error = _file_state(settings)
    if error is not None:
        raise _conflict(
            f"the lab library file is unusable, so it is left as it is: {error}; "
            "fix or remove it, then try again"
        )
    return lab


def _estimate_from_last_event(ident: TelemetryIdentifier) -> tuple[float, float, dict[str, Any]]:
    """(effusivity, sd(e)/e, the event) of the last identification, or a 409 saying why not."""
    ev = ident.last_event
    if ev is None:
        raise _conflict(
            "no identification yet: declare the object's temperature, touch the object and hold "
            "it about 1 s, then add it"
        )
    e, unc = ev.get("effusivity"), ev.get("uncertainty")
    if e is None or unc is None:
        raise _conflict("the last contact gave no effusivity estimate: touch the object again")
    if ev.get("object_temp_declared_c") is None:
        raise _conflict(
            "declare the object's temperature and touch it again: without it the estimate is "
            f"±{100 * float(unc):.0f} %"
        )
    if float(unc) > MAX_ADD_REL_SD:
        raise _conflict(
            f"the last estimate is ±{100 * float(unc):.0f} % (a lab object needs at most "
            f"{100 * MAX_ADD_REL_SD:.0f} %): touch the object again and hold it about 1 s"
        )
    return float(e), float(unc), ev


def _apply(ident: TelemetryIdentifier, lab: tuple[Candidate, ...]) -> None:
    ident.set_classifier(classifier_for(lab), "lab" if lab else "handbook")


def _save(settings: Settings, lab: tuple[Candidate, ...]) -> None:
    try:
        save_library(settings.data_dir, lab)
    except OSError as exc:
        raise HTTPException(
            status.HTTP_500_INTERNAL_SERVER_ERROR, f"could not save the lab library: {exc}"
        ) from exc


@router.get(LIBRARY, summary="The candidates the identifier classifies against")
def get_library(settings: SettingsDep, ident: IdentifierDep, _: Experimenter) -> dict[str, Any]:
    return _library_body(settings, ident)


@router.post(
    LIBRARY, status_code=status.HTTP_201_CREATED, summary="Add an object to the lab's library"
)
def add_object(
    body: LibraryObjectIn, settings: SettingsDep, ident: IdentifierDep, _: Experimenter
) -> dict[str, Any]:
    name = body.checked_name()
    with _LIBRARY_LOCK:
        lab = _editable(settings)
        if any(c.name == name for c in lab):
            raise _conflict(f"the lab library already has an object named {name!r}")
        source: dict[str, Any] | None = None
        if body.effusivity is not None:
            effusivity, measured_sd = body.effusivity, CALIBRATED_REL_SD
        else:
            effusivity, measured_sd, ev = _estimate_from_last_event(ident)
            source = {
                k: ev.get(k)
                for k in (
                    "best",
                    "effusivity",
                    "uncertainty",
                    "object_temp_declared_c",
                    "object_temp_declared_sd_c",
                    "contact_t_s",
                )
            }
        rel_sd = body.rel_sd if body.rel_sd is not None else max(CALIBRATED_REL_SD, measured_sd)
        added = Candidate(name, body.group, float(effusivity), float(rel_sd))
        lab = (*lab, added)
        _save(settings, lab)
        _apply(ident, lab)
    return {"added": candidate_dict(added), "from_event": source, **_library_body(settings, ident)}


@router.delete(LIBRARY + "/{name:path}", summary="Remove an object from the lab's library")
def delete_object(
    name: str, settings: SettingsDep, ident: IdentifierDep, _: Experimenter
) -> dict[str, Any]:
    with _LIBRARY_LOCK:
        lab = _editable(settings)
        if not any(c.name == name for c in lab):
            where = "the lab library" if lab else "the lab library (the handbook is in use)"
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no object {name!r} in {where}")
        lab = tuple(c for c in lab if c.name != name)
        _save(settings, lab)
        _apply(ident, lab)
    return {"deleted": name, **_library_body(settings, ident)}
