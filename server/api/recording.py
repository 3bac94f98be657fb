"""Free recordings: record every sample of the loop outside any trial (docs/api.md).

    GET  /api/recording          the recorder's state (active, id, written, dropped)
    POST /api/recording/start    {"session_id": ?, "trial_id": ?} -> {"recording_id": n}
    POST /api/recording/stop     -> {"recording_id", "n_samples", "chunks", "state"}
    GET  /api/recordings         every recording, free ones too (?session_id=&trial_id=)
    GET  /api/recordings/{id}/samples   any recording's samples as CSV (lossless floats)

Nothing recorded is hidden (issue 14 item 6): a free recording is exported here, a trial's
recordings all go into its samples export (`/api/trials/{id}/samples`), which names them.

The samples are in `sample_chunks` (docs/interfaces.md); the experiments' export reads them.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query
from fastapi.responses import StreamingResponse
from pydantic import BaseModel

from server.api.deps import Experimenter, RecorderDep, SessionFactoryDep
from server.api.ids import BodyId, PathId
from server.storage import export
from server.storage.recorder import RecorderError

router = APIRouter(tags=["recording"])


class StartIn(BaseModel):
    session_id: BodyId | None = None
    trial_id: BodyId | None = None


@router.get("/api/recording", summary="The recorder's state")
def recording_status(recorder: RecorderDep, _: Experimenter) -> dict[str, Any]:
    return recorder.status()  # type: ignore[no-any-return]


@router.post("/api/recording/start", summary="Start a recording of every sample")
async def start(
    recorder: RecorderDep, _: Experimenter, body: StartIn | None = None
) -> dict[str, Any]:
    body = body or StartIn()
    try:
        rec_id = await recorder.astart(session_id=body.session_id, trial_id=body.trial_id)
    except RecorderError as exc:
        raise HTTPException(409, detail=str(exc)) from exc
    return {"recording_id": rec_id}


@router.post("/api/recording/stop", summary="Stop the active recording")
async def stop(recorder: RecorderDep, _: Experimenter) -> dict[str, Any]:
    result = await recorder.astop()
    if result is None:
        raise HTTPException(409, detail="no recording is active")
    return result  # type: ignore[no-any-return]


@router.get("/api/recordings", summary="Every recording, free ones too")
def list_recordings(
    factory: SessionFactoryDep,
    _: Experimenter,
    session_id: Annotated[int | None, Query(ge=1, le=2**62)] = None,
    trial_id: Annotated[int | None, Query(ge=1, le=2**62)] = None,
) -> list[dict[str, Any]]:
    return export.list_recordings(factory, session_id=session_id, trial_id=trial_id)


@router.get(
    "/api/recordings/{recording_id}/samples",
    summary="A recording's samples as CSV",
    response_model=None,
    responses={200: {"content": {"text/csv": {}}, "description": "the samples, lossless"}},
)
def recording_samples(
    recording_id: PathId, factory: SessionFactoryDep, _: Experimenter
) -> StreamingResponse:
    try:
        parts = export.recording_samples_csv(factory, recording_id)
    except export.ExportError as exc:
        raise HTTPException(404, str(exc)) from exc
    return StreamingResponse(
        parts,
        media_type="text/csv",
        headers={
            "Content-Disposition": f'attachment; filename="recording-{recording_id}-samples.csv"'
        },
    )
