"""Free recordings: record every sample of the loop outside any trial (docs/api.md).

    GET  /api/recording          the recorder's state (active, id, written, dropped)
    POST /api/recording/start    {"session_id": ?, "trial_id": ?} -> {"recording_id": n}
    POST /api/recording/stop     -> {"recording_id", "n_samples", "chunks", "state"}

The samples are in `sample_chunks` (docs/interfaces.md); the experiments' export reads them.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException
from pydantic import BaseModel

from server.api.deps import Experimenter, RecorderDep
from server.api.ids import BodyId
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
