"""The lifecycle states of an experiment's records: sessions and trials.

These are the vocabulary shared by the two sides of a record. The state machines in
`server.experiments` (trial.py, service.py, runner.py) are the writers: they move a session or a
trial from state to state. `server.storage` persists them as short strings and, at start-up,
closes every run a crash left open (storage/recovery.py): nothing can be running when the server
starts. Both import the states from here, below both of them in the layers contract
(docs/interfaces.md "Layers"), so that the pure trial machine never imports the database and the
store never imports the experiment runner. A recording's states are the recorder's own
(`server.storage.models.RecordingState`).

This module imports only the standard library.
"""

from __future__ import annotations

from enum import StrEnum


class SessionState(StrEnum):
    """A session's lifecycle (server.experiments.service and runner)."""

    CREATED = "created"
    RUNNING = "running"
    PAUSED = "paused"
    COMPLETE = "complete"
    ABORTED = "aborted"
    INTERRUPTED = "interrupted"  # left running by a crash; marked at the next start


class TrialState(StrEnum):
    """The trial state machine's states (server.experiments.trial)."""

    PLANNED = "planned"
    PREPARING = "preparing"  # stimulus being set up (object placed / virtual material chosen)
    WAITING_CONTACT = "waiting_contact"
    STIMULUS = "stimulus"  # contact made; the stimulus window runs
    RESPONSE = "response"  # prompt shown, waiting for the subject
    INTER_TRIAL = "inter_trial"
    COMPLETE = "complete"
    SKIPPED = "skipped"
    ABORTED = "aborted"
    INTERRUPTED = "interrupted"


TERMINAL_TRIAL_STATES = frozenset(
    {TrialState.COMPLETE, TrialState.SKIPPED, TrialState.ABORTED, TrialState.INTERRUPTED}
)
LIVE_SESSION_STATES = frozenset({SessionState.RUNNING, SessionState.PAUSED})
