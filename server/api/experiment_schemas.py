"""Request and response bodies of the experiment and subject routes (separate from the models).

Response models are built from the ORM rows (`from_attributes`); request models forbid unknown
fields so a typo is a 422 naming it, not a silently ignored value.
"""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from server.api.ids import BodyId


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


class _Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


# -- subjects ---------------------------------------------------------------------------------
class SubjectCreate(_In):
    code: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")
    consent: bool = False
    info: dict[str, Any] = Field(default_factory=dict)
    notes: str = ""


class SubjectUpdate(_In):
    consent: bool | None = None
    info: dict[str, Any] | None = None
    notes: str | None = None


class SubjectOut(_Out):
    id: int
    code: str
    consent: bool
    consent_at: dt.datetime | None
    info: dict[str, Any]
    notes: str
    created_at: dt.datetime


# -- protocols --------------------------------------------------------------------------------
class ProtocolCreate(_In):
    """A new protocol, or a new version of the protocol with this name.

    Give the definition as an object (`definition`) or as JSON/YAML text (`definition_text`).
    Its `name` field is the protocol's name.
    """

    definition: dict[str, Any] | None = None
    definition_text: str | None = None
    description: str | None = None


class ProtocolOut(_Out):
    id: int
    name: str
    version: int
    kind: str
    description: str
    locked: bool
    created_at: dt.datetime
    definition: dict[str, Any]


# -- sessions ---------------------------------------------------------------------------------
class SessionCreate(_In):
    subject_id: BodyId
    protocol_id: BodyId
    experimenter: str = Field(default="", max_length=128)
    device_mode: Literal["sim", "hybrid", "hardware"] | None = None  # default: the station's
    coupling: str = "flux-temperature"
    gains: dict[str, Any] = Field(default_factory=dict)
    room_temp_c: float | None = Field(default=None, ge=-10, le=50)
    notes: str = ""
    seed: int | None = Field(default=None, ge=0, le=2**62)  # None: a random seed, stored
    counterbalance_index: int = Field(default=0, ge=0, le=10_000)


class SessionUpdate(_In):
    notes: str | None = None
    room_temp_c: float | None = Field(default=None, ge=-10, le=50)


class SessionOut(_Out):
    id: int
    subject_id: int
    protocol_id: int
    experimenter: str
    device_mode: str
    coupling: str
    gains: dict[str, Any]
    room_temp_c: float | None
    seed: int
    counterbalance_index: int
    state: str
    notes: str
    join_code: str | None
    join_expires_at: dt.datetime | None
    created_at: dt.datetime
    started_at: dt.datetime | None
    ended_at: dt.datetime | None


class SessionDetail(SessionOut):
    live: dict[str, Any] | None = None


class ResponseOut(_Out):
    answer: str
    value: float | None
    correct: bool | None
    reaction_time_s: float | None
    server_reaction_time_s: float | None
    confidence: float | None
    source: str
    received_at: dt.datetime


class TrialOut(_Out):
    id: int
    session_id: int
    index: int
    index_in_block: int
    practice: bool
    condition: str
    staircase: str | None
    intensity: float | None
    stimulus: dict[str, Any]
    correct_answer: str | None
    coupling: str
    stimulus_window_s: float | None
    iti_s: float | None
    state: str
    outcome: str | None
    repeat_of_id: int | None
    metrics: dict[str, Any]
    started_at: dt.datetime | None
    contact_at: dt.datetime | None
    ended_at: dt.datetime | None
    response: ResponseOut | None = None


class EventOut(_Out):
    id: int
    session_id: int | None
    trial_id: int | None
    kind: str
    name: str
    mono_ns: int
    wall_time: dt.datetime
    source: str
    message: str
    data: dict[str, Any]


class AbortIn(_In):
    reason: str = Field(default="aborted by the experimenter", max_length=500)


class ExperimenterAnswer(_In):
    answer: str = Field(min_length=1, max_length=128)
    value: float | None = None
    confidence: float | None = None


# -- the subject's side -----------------------------------------------------------------------
class SubjectAnswer(_In):
    prompt_id: str = Field(min_length=1, max_length=64)
    answer: str = Field(min_length=1, max_length=128)
    reaction_time_s: float | None = Field(default=None, ge=0, lt=3600)
    confidence: float | None = None


class SubjectMessage(BaseModel):
    """What the subject page may see. Nothing about the stimulus, ever."""

    type: Literal["prompt", "wait", "done"]
    version: int
    prompt_id: str | None = None
    question: str | None = None
    choices: list[dict[str, str]] | None = None
    confidence: dict[str, Any] | None = None
    trial_number: int | None = None
    message: str | None = None
