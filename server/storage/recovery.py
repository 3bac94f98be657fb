"""Start-up recovery: runs a crash left open are marked interrupted, never left "running".

Peers' lesson (REFERENCES §6; bluesky#1012, PsychoPy#890): every state machine must reach a
terminal state. When the server starts, nothing can be running yet, so any session still
running/paused, any trial not in a terminal state, and any recording still recording were
interrupted by the previous process ending. Their data stays; only the state changes, and an
event records it.
"""

from __future__ import annotations

import time
from typing import Any

from sqlalchemy import CursorResult, select, update
from sqlalchemy.orm import Session, sessionmaker

from server.states import LIVE_SESSION_STATES, TERMINAL_TRIAL_STATES, SessionState, TrialState
from server.storage.models import Event, ExperimentSession, Recording, RecordingState, Trial, utcnow


def mark_interrupted(factory: sessionmaker[Session]) -> dict[str, int]:
    """Mark open sessions, trials and recordings interrupted; return how many of each."""
    now = utcnow()
    mono_ns = time.monotonic_ns()
    with factory() as db, db.begin():
        live = [s.value for s in LIVE_SESSION_STATES]
        terminal = [s.value for s in TERMINAL_TRIAL_STATES]
        open_trials = db.scalars(
            select(Trial).where(Trial.state.not_in(terminal), Trial.state != TrialState.PLANNED)
        ).all()
        for trial in open_trials:
            db.add(
                Event(
                    session_id=trial.session_id,
                    trial_id=trial.id,
                    kind="transition",
                    name=TrialState.INTERRUPTED.value,
                    mono_ns=mono_ns,
                    wall_time=now,
                    source="recovery",
                    message="server restarted while the trial was running",
                    data={"from": trial.state, "to": TrialState.INTERRUPTED.value},
                )
            )
            trial.state = TrialState.INTERRUPTED.value
            trial.outcome = trial.outcome or "interrupted"
            trial.ended_at = trial.ended_at or now
        sessions = db.scalars(
            select(ExperimentSession).where(ExperimentSession.state.in_(live))
        ).all()
        for row in sessions:
            db.add(
                Event(
                    session_id=row.id,
                    kind="info",
                    name="interrupted",
                    mono_ns=mono_ns,
                    wall_time=now,
                    source="recovery",
                    message=f"server restarted while the session was {row.state}",
                )
            )
            row.state = SessionState.INTERRUPTED.value
            row.ended_at = row.ended_at or now
            row.join_code = None
        result: CursorResult[Any] = db.execute(  # type: ignore[assignment]
            update(Recording)
            .where(Recording.state == RecordingState.RECORDING.value)
            .values(state=RecordingState.INTERRUPTED.value, ended_at=now)
        )
        n_recordings = result.rowcount
    return {"sessions": len(sessions), "trials": len(open_trials), "recordings": n_recordings}
