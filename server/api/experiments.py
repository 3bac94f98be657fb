"""Experimenter routes: subjects, protocols, sessions, trial control, reports and exports.

Every route here needs the experimenter (`Experimenter` dependency: bearer token or login
cookie). Thin: validation in `experiment_schemas`, work in `server.experiments` and
`server.storage`; errors from those packages become HTTP codes here and only here (404 missing,
409 conflict — wrong state, a used protocol, a duplicate code —, 422 bad values).

The router's lifespan builds the station's `ExperimentService` once the app's lifespan has the
database, the runtime and the recorder, subscribes it to the loop's events, and closes it (live
sessions end as interrupted, the station safe) before the runtime stops.
"""

from __future__ import annotations

import asyncio
import secrets
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, FastAPI, HTTPException, Query, status
from fastapi.responses import JSONResponse, StreamingResponse
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker
from starlette.requests import HTTPConnection

from server.api.auth import Experimenter
from server.api.experiment_schemas import (
    AbortIn,
    EventOut,
    ExperimenterAnswer,
    ProtocolCreate,
    ProtocolOut,
    SessionCreate,
    SessionDetail,
    SessionOut,
    SessionUpdate,
    SubjectCreate,
    SubjectOut,
    SubjectUpdate,
    TrialOut,
)
from server.api.ids import PathId, QueryId
from server.experiments.definitions import _ADAPTER, DefinitionError, load_definition
from server.experiments.report import session_report, trial_transparency
from server.experiments.service import JOIN_TTL, ExperimentService, new_join_code
from server.experiments.station import RuntimeStation
from server.states import SessionState
from server.storage import archive, export
from server.storage.models import (
    Event,
    ExperimentSession,
    Protocol,
    Response,
    Subject,
    Trial,
    utcnow,
)


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    service: ExperimentService | None = app.state.experiments
    created = False
    factory = app.state.session_factory
    if service is None and factory is not None:
        runtime = app.state.runtime
        recorder = app.state.recorder
        settings = app.state.settings
        identifier = app.state.identifier
        service = ExperimentService(
            factory,
            lambda: RuntimeStation(runtime, recorder, identifier=identifier),
            metrics_fn=trial_transparency,
            default_coupling=settings.coupling,
        )
        if runtime is not None:
            runtime.event_listeners.append(service.on_runtime_event)
        app.state.experiments = service
        created = True
    try:
        yield
    finally:
        if created and service is not None:
            await service.close()
            app.state.experiments = None


router = APIRouter(prefix="/api", tags=["experiments"], lifespan=lifespan)


# -- dependencies -----------------------------------------------------------------------------
def get_factory(conn: HTTPConnection) -> sessionmaker[Session]:
    factory = conn.app.state.session_factory
    if factory is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the database is not available")
    return factory  # type: ignore[no-any-return]


def get_service(conn: HTTPConnection) -> ExperimentService:
    service = conn.app.state.experiments
    if service is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "experiments are not available")
    return service  # type: ignore[no-any-return]


Factory = Annotated[sessionmaker[Session], Depends(get_factory)]
Service = Annotated[ExperimentService, Depends(get_service)]


def _get(db: Session, model: Any, ident: int, what: str) -> Any:
    row = db.get(model, ident)
    if row is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no {what} {ident}")
    return row


def _referenced(db: Session, model: Any, ident: int, field: str) -> Any:
    """The row a body field refers to; a 422 naming that field when there is none (the body is
    at fault, not the URL: issue 14 item 10 found the database's FOREIGN KEY error instead)."""
    row = db.get(model, ident)
    if row is None:
        what = field.removesuffix("_id")
        raise HTTPException(
            422,
            detail=[{"loc": ["body", field], "msg": f"no {what} {ident}", "type": "value_error"}],
        )
    return row


# -- subjects ---------------------------------------------------------------------------------
@router.post("/subjects", status_code=201, response_model=SubjectOut)
def create_subject(body: SubjectCreate, _: Experimenter, factory: Factory) -> Subject:
    try:
        with factory() as db, db.begin():
            row = Subject(
                code=body.code,
                consent=body.consent,
                consent_at=utcnow() if body.consent else None,
                info=body.info,
                notes=body.notes,
            )
            db.add(row)
        return row
    except IntegrityError as exc:
        raise HTTPException(409, f"subject code {body.code!r} exists") from exc


@router.get("/subjects", response_model=list[SubjectOut])
def list_subjects(_: Experimenter, factory: Factory) -> list[Subject]:
    with factory() as db:
        return list(db.scalars(select(Subject).order_by(Subject.id)))


@router.get("/subjects/{subject_id}", response_model=SubjectOut)
def get_subject(subject_id: PathId, _: Experimenter, factory: Factory) -> Subject:
    with factory() as db:
        return _get(db, Subject, subject_id, "subject")  # type: ignore[no-any-return]


@router.patch("/subjects/{subject_id}", response_model=SubjectOut)
def update_subject(
    subject_id: PathId, body: SubjectUpdate, _: Experimenter, factory: Factory
) -> Subject:
    with factory() as db, db.begin():
        row = _get(db, Subject, subject_id, "subject")
        if body.consent is not None:
            if body.consent and not row.consent:
                row.consent_at = utcnow()
            row.consent = body.consent
        if body.info is not None:
            row.info = body.info
        if body.notes is not None:
            row.notes = body.notes
    return row  # type: ignore[no-any-return]


@router.delete("/subjects/{subject_id}", status_code=204)
def delete_subject(subject_id: PathId, _: Experimenter, factory: Factory) -> None:
    with factory() as db, db.begin():
        row = _get(db, Subject, subject_id, "subject")
        n = db.scalar(select(func.count()).where(ExperimentSession.subject_id == subject_id))
        if n:
            raise HTTPException(409, f"subject {subject_id} has {n} session(s); data is kept")
        db.delete(row)


# -- protocols --------------------------------------------------------------------------------
def _invalid(loc: list[str], msg: str, kind: str = "value_error") -> HTTPException:
    """A 422 in FastAPI's own list form (what `/openapi.json` declares and the console reads)."""
    return HTTPException(422, [{"loc": ["body", *loc], "msg": msg, "type": kind}])


def _parse_definition(body: ProtocolCreate) -> Any:
    field = "definition" if body.definition is not None else "definition_text"
    source: Any = body.definition if body.definition is not None else body.definition_text
    if source is None:
        msg = "give `definition` (object) or `definition_text` (JSON/YAML)"
        raise _invalid(["definition"], msg, "missing")
    try:
        return load_definition(source)
    except DefinitionError as exc:
        if not exc.errors:  # unparseable text, no mapping, unknown kind: the field as a whole
            raise _invalid([field], str(exc)) from exc
        detail = [{**e, "loc": ["body", field, *e["loc"]]} for e in exc.errors]
        raise HTTPException(422, detail) from exc


@router.get("/protocols/schema")
def protocol_schema(_: Experimenter) -> dict[str, Any]:
    """JSON Schema of protocol definitions (every kind), for editors."""
    return _ADAPTER.json_schema()


@router.post("/protocols", status_code=201, response_model=ProtocolOut)
def create_protocol(body: ProtocolCreate, _: Experimenter, factory: Factory) -> Protocol:
    definition = _parse_definition(body)
    with factory() as db, db.begin():
        latest = db.scalar(
            select(func.max(Protocol.version)).where(Protocol.name == definition.name)
        )
        row = Protocol(
            name=definition.name,
            version=(latest or 0) + 1,
            kind=definition.kind,
            definition=definition.model_dump(mode="json"),
            description=body.description
            if body.description is not None
            else definition.description,
        )
        db.add(row)
    return row


@router.get("/protocols", response_model=list[ProtocolOut])
def list_protocols(_: Experimenter, factory: Factory, name: str | None = None) -> list[Protocol]:
    with factory() as db:
        query = select(Protocol).order_by(Protocol.name, Protocol.version)
        if name is not None:
            query = query.where(Protocol.name == name)
        return list(db.scalars(query))


@router.get("/protocols/{protocol_id}", response_model=ProtocolOut)
def get_protocol(protocol_id: PathId, _: Experimenter, factory: Factory) -> Protocol:
    with factory() as db:
        return _get(db, Protocol, protocol_id, "protocol")  # type: ignore[no-any-return]


@router.put("/protocols/{protocol_id}", response_model=ProtocolOut)
def replace_protocol(
    protocol_id: PathId, body: ProtocolCreate, _: Experimenter, factory: Factory
) -> Protocol:
    """Edit a version no session has used yet (a used one is immutable: POST a new version)."""
    definition = _parse_definition(body)
    with factory() as db, db.begin():
        row = _get(db, Protocol, protocol_id, "protocol")
        used = db.scalar(select(func.count()).where(ExperimentSession.protocol_id == protocol_id))
        if row.locked or used:
            raise HTTPException(409, "this version is in use and immutable; POST a new version")
        if definition.name != row.name:
            msg = "the name is the protocol's identity; POST to rename"
            raise _invalid(["definition", "name"], msg)
        row.kind = definition.kind
        row.definition = definition.model_dump(mode="json")
        if body.description is not None:
            row.description = body.description
    return row  # type: ignore[no-any-return]


@router.delete("/protocols/{protocol_id}", status_code=204)
def delete_protocol(protocol_id: PathId, _: Experimenter, factory: Factory) -> None:
    with factory() as db, db.begin():
        row = _get(db, Protocol, protocol_id, "protocol")
        used = db.scalar(select(func.count()).where(ExperimentSession.protocol_id == protocol_id))
        if row.locked or used:
            raise HTTPException(409, "this version is in use; it is kept with its sessions")
        db.delete(row)


# -- sessions ---------------------------------------------------------------------------------
@router.post("/sessions", status_code=201, response_model=SessionOut)
def create_session(
    body: SessionCreate, _: Experimenter, factory: Factory, conn: HTTPConnection
) -> ExperimentSession:
    runtime = conn.app.state.runtime
    spec = None if runtime is None else runtime.spec
    station = "hardware" if spec is not None and not spec.simulated else "sim"
    if runtime is not None:  # the station's own word: "sim", "hybrid" or "hardware"
        station = str(runtime.status().get("mode") or station)
    mode = body.device_mode or station
    now = utcnow()
    with factory() as db, db.begin():
        _referenced(db, Subject, body.subject_id, "subject_id")
        proto = _referenced(db, Protocol, body.protocol_id, "protocol_id")
        try:
            load_definition(proto.definition)
        except DefinitionError as exc:
            raise HTTPException(409, f"protocol {proto.id} no longer validates: {exc}") from exc
        row = ExperimentSession(
            subject_id=body.subject_id,
            protocol_id=body.protocol_id,
            experimenter=body.experimenter,
            device_mode=mode,
            coupling=body.coupling,
            gains=body.gains,
            room_temp_c=body.room_temp_c,
            notes=body.notes,
            seed=body.seed if body.seed is not None else secrets.randbits(62),
            counterbalance_index=body.counterbalance_index,
            state=SessionState.CREATED.value,
            join_code=new_join_code(),
            join_expires_at=now + JOIN_TTL,
            created_at=now,
        )
        db.add(row)
    return row


@router.get("/sessions", response_model=list[SessionOut])
def list_sessions(
    _: Experimenter, factory: Factory, subject_id: QueryId = None
) -> list[ExperimentSession]:
    with factory() as db:
        query = select(ExperimentSession).order_by(ExperimentSession.id)
        if subject_id is not None:
            query = query.where(ExperimentSession.subject_id == subject_id)
        return list(db.scalars(query))


@router.get("/sessions/{session_id}", response_model=SessionDetail)
def get_session(
    session_id: PathId, _: Experimenter, factory: Factory, service: Service
) -> SessionDetail:
    with factory() as db:
        row = _get(db, ExperimentSession, session_id, "session")
    detail = SessionDetail.model_validate(row)
    runner = service.runners.get(session_id)
    detail.live = None if runner is None else runner.snapshot()
    return detail


@router.patch("/sessions/{session_id}", response_model=SessionOut)
def update_session(
    session_id: PathId, body: SessionUpdate, _: Experimenter, factory: Factory
) -> ExperimentSession:
    with factory() as db, db.begin():
        row = _get(db, ExperimentSession, session_id, "session")
        if body.notes is not None:
            row.notes = body.notes
        if "room_temp_c" in body.model_fields_set:
            row.room_temp_c = body.room_temp_c
    return row  # type: ignore[no-any-return]


@router.post("/sessions/{session_id}/join-code", response_model=SessionOut)
def renew_join_code(session_id: PathId, _: Experimenter, factory: Factory) -> ExperimentSession:
    """A fresh join code (the old one stops working), valid for another 12 h."""
    with factory() as db, db.begin():
        row = _get(db, ExperimentSession, session_id, "session")
        if row.state not in (
            SessionState.CREATED.value,
            SessionState.RUNNING.value,
            SessionState.PAUSED.value,
        ):
            raise HTTPException(409, f"session is {row.state}")
        row.join_code = new_join_code()
        row.join_expires_at = utcnow() + JOIN_TTL
    return row  # type: ignore[no-any-return]


@router.get("/sessions/{session_id}/trials", response_model=list[TrialOut])
def list_trials(session_id: PathId, _: Experimenter, factory: Factory) -> list[TrialOut]:
    with factory() as db:
        _get(db, ExperimentSession, session_id, "session")
        query = (
            select(Trial, Response)
            .outerjoin(Response, Response.trial_id == Trial.id)
            .where(Trial.session_id == session_id)
            .order_by(Trial.index)
        )
        out = []
        for trial, response in db.execute(query):
            item = TrialOut.model_validate(trial, from_attributes=True)
            item.response = None if response is None else _response_out(response)
            out.append(item)
        return out


def _response_out(response: Response) -> Any:
    from server.api.experiment_schemas import ResponseOut

    return ResponseOut.model_validate(response)


@router.get("/sessions/{session_id}/events", response_model=list[EventOut])
def list_events(
    session_id: PathId, _: Experimenter, factory: Factory, kind: str | None = None
) -> list[Event]:
    with factory() as db:
        _get(db, ExperimentSession, session_id, "session")
        query = select(Event).where(Event.session_id == session_id)
        if kind is not None:
            query = query.where(Event.kind == kind)
        return list(db.scalars(query.order_by(Event.mono_ns, Event.id)))


@router.get("/sessions/{session_id}/report")
async def get_report(
    session_id: PathId, _: Experimenter, factory: Factory, service: Service
) -> dict[str, Any]:
    """The analysis; a running staircase's/QUEST's thresholds are the live ones (taken here,
    on the event loop the runner mutates them on, then the report is built off it)."""
    runner = service.runners.get(session_id)
    live = None
    if runner is not None and runner.state in (SessionState.RUNNING, SessionState.PAUSED):
        live = runner.protocol.summary()
    try:
        return await asyncio.to_thread(session_report, factory, session_id, live)
    except LookupError as exc:
        raise HTTPException(404, str(exc)) from exc


# -- trial control ------------------------------------------------------------------------------
@router.post("/sessions/{session_id}/start")
async def start_session(session_id: PathId, _: Experimenter, service: Service) -> dict[str, Any]:
    runner = await service.start(session_id)
    return runner.snapshot()


@router.post("/sessions/{session_id}/abort")
async def abort_session(
    session_id: PathId, _: Experimenter, service: Service, body: AbortIn | None = None
) -> dict[str, Any]:
    runner = service.runner(session_id)
    await runner.abort((body or AbortIn()).reason)
    return runner.snapshot()


@router.post("/sessions/{session_id}/answer")
async def answer_for_subject(
    session_id: PathId, body: ExperimenterAnswer, _: Experimenter, service: Service
) -> dict[str, Any]:
    """The experimenter enters the subject's (spoken) answer."""
    runner = service.runner(session_id)
    return await runner.answer(
        body.answer, value=body.value, confidence=body.confidence, source="experimenter"
    )


def _action_route(action: str, doc: str) -> None:
    async def route(session_id: PathId, _: Experimenter, service: Service) -> dict[str, Any]:
        runner = service.runner(session_id)
        await getattr(runner, action)()
        return runner.snapshot()

    route.__name__ = f"{action}_session"
    route.__doc__ = doc
    router.post(f"/sessions/{{session_id}}/{action}", name=f"{action}_session")(route)


_action_route("pause", "Pause: the current trial finishes, the next one waits for resume.")
_action_route("resume", "Resume a paused session.")
_action_route("confirm", "The experimenter placed the physical object the console asked for.")
_action_route("skip", "Skip the current trial (a staircase re-issues its level).")
_action_route("repeat", "Abandon the current trial (before its answer) and present it again.")


@router.get("/sessions/{session_id}/live")
def live(session_id: PathId, _: Experimenter, service: Service) -> dict[str, Any]:
    return service.runner(session_id).snapshot()


# -- exports ----------------------------------------------------------------------------------
ExportFormat = Literal["csv", "json", "bids", "bids-tsv", "bids-json", "zip"]


def _stream(parts: Iterator[bytes], media: str, filename: str) -> StreamingResponse:
    return StreamingResponse(
        parts,
        media_type=media,
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


@router.get("/sessions/{session_id}/export", response_model=None)
def export_session(
    session_id: PathId,
    _: Experimenter,
    factory: Factory,
    format: Annotated[ExportFormat, Query()] = "csv",
) -> StreamingResponse | JSONResponse:
    """csv: a row per trial; json: everything; bids: a zip of beh.tsv + sidecar; zip: it all."""
    try:
        if format == "csv":
            return _stream(
                export.session_csv(factory, session_id), "text/csv", f"session-{session_id}.csv"
            )
        if format == "json":
            return _stream(
                export.session_json(factory, session_id),
                "application/json",
                f"session-{session_id}.json",
            )
        sub, task = export.bids_names(factory, session_id)
        stem = f"sub-{sub}_task-{task}_beh"
        if format == "bids-tsv":
            return _stream(
                export.bids_tsv(factory, session_id), "text/tab-separated-values", f"{stem}.tsv"
            )
        if format == "bids-json":
            return JSONResponse(
                export.bids_sidecar(factory, session_id),
                headers={"Content-Disposition": f'attachment; filename="{stem}.json"'},
            )
        if format == "bids":
            return _stream(archive.bids_zip(factory, session_id), "application/zip", f"{stem}.zip")
        return _stream(
            archive.session_zip(factory, session_id), "application/zip", f"session-{session_id}.zip"
        )
    except export.ExportError as exc:
        raise HTTPException(404, str(exc)) from exc


@router.get("/trials/{trial_id}", response_model=TrialOut)
def get_trial(trial_id: PathId, _: Experimenter, factory: Factory) -> TrialOut:
    with factory() as db:
        trial = _get(db, Trial, trial_id, "trial")
        item = TrialOut.model_validate(trial)
        response = db.scalars(select(Response).where(Response.trial_id == trial_id)).first()
        item.response = None if response is None else _response_out(response)
        return item


@router.get(
    "/trials/{trial_id}/samples",
    response_model=None,
    responses={200: {"content": {"text/csv": {}}, "description": "the samples, lossless"}},
)
def trial_samples(
    trial_id: PathId,
    _: Experimenter,
    factory: Factory,
    format: Annotated[Literal["csv"], Query()] = "csv",
    recording: Annotated[int | None, Query(ge=1, le=2**62)] = None,
) -> StreamingResponse:
    """The trial's recorded samples at the loop rate, lossless floats: every recording of the
    trial in order (or the one `recording`); `X-Teletherm-Recordings` names them."""
    try:
        ids = export.trial_samples_recordings(factory, trial_id, recording)
        parts = export.trial_samples_csv(factory, trial_id, recording)
    except export.ExportError as exc:
        raise HTTPException(404, str(exc)) from exc
    response = _stream(parts, "text/csv", f"trial-{trial_id}-samples.csv")
    response.headers["X-Teletherm-Recordings"] = ",".join(str(i) for i in ids)
    return response
