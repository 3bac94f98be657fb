"""The identification event stored with the live trial and present in the session's export.

Real SQLite file, the real `SessionRunner` and `ExperimentService.on_runtime_event` (the runtime's
event-listener hook), a station double at the control-process boundary (as the runner's own
tests do), and the real JSON export.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

from sqlalchemy import select

from server.experiments.service import ExperimentService
from server.storage.export import session_json
from server.storage.models import Event
from tests.server.experiments.test_runner import PHYS, Clock, StubStation, setup

EVENT: dict[str, Any] = {
    "type": "identification",
    "event": "identification",
    "best": "glass",
    "group": "stone_glass",
    "candidates": [
        {"name": "glass", "group": "stone_glass", "probability": 0.9, "effusivity": 1620.0}
    ],
    "effusivity": 1580.0,
    "uncertainty": float("nan"),  # not JSON: must be stored as null, not break the write
    "after_s": 0.95,
}


def test_identification_is_stored_with_the_trial_and_exported(tmp_path: Path) -> None:
    async def scenario() -> tuple[Any, int, int | None]:
        clock, station = Clock(), StubStation()
        factory, runner = setup(tmp_path, PHYS, station, clock)
        service = ExperimentService(factory, lambda: station, clock_ns=clock)
        service.runners[runner.session_id] = runner  # as service.start() registers it
        await runner.start()
        await runner.confirm()
        await runner.on_contact(True)
        service.on_runtime_event({"event": "contact", "contact": True})
        service.on_runtime_event(EVENT)
        trial_id = runner.trial_id
        await runner.close()
        return factory, runner.session_id, trial_id

    factory, session_id, trial_id = asyncio.run(scenario())
    assert trial_id is not None
    with factory() as db:
        rows = db.scalars(select(Event).where(Event.name == "identification")).all()
    assert len(rows) == 1
    row = rows[0]
    assert (row.kind, row.source, row.trial_id) == ("info", "identifier", trial_id)
    assert row.data["best"] == "glass" and row.data["uncertainty"] is None
    doc = json.loads(b"".join(session_json(factory, session_id)))
    trial = next(t for t in doc["trials"] if t["id"] == trial_id)
    exported = [e for e in trial["events"] if e["name"] == "identification"]
    assert len(exported) == 1 and exported[0]["data"]["candidates"][0]["name"] == "glass"


def test_without_a_live_session_nothing_is_stored(tmp_path: Path) -> None:
    factory, _runner = setup(tmp_path, PHYS, StubStation(), Clock())
    service = ExperimentService(factory, StubStation)
    service.on_runtime_event(EVENT)  # no runner registered: ignored, no error
    with factory() as db:
        assert db.scalars(select(Event).where(Event.name == "identification")).all() == []
