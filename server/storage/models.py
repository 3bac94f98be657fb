"""The database schema: every table teletherm keeps, as SQLAlchemy 2 typed models.

Alembic (migrations/) is the only way this schema changes in a database; a test compares these
models with the migration head. Conventions:

- Wall-clock times are timezone-aware UTC (`UTCDateTime`: stored naive-UTC, returned aware), so
  SQLite and PostgreSQL agree. Event times also carry the host's monotonic clock in integer
  nanoseconds (`mono_ns`), which orders events within one server run exactly.
- States are short strings. Session and trial states are declared in `server.states` (the state
  machines in `server.experiments` are their only writers; start-up recovery closes open ones);
  a recording's (`RecordingState`, below) are the recorder's (`server.storage.recorder`).
- Free-form data (subject metadata, planned stimuli, gains, metrics) is JSON.
- Samples are stored compactly as chunks (docs/interfaces.md "Stored samples"): each
  `sample_chunks.data` is float64 little-endian, column-major — all of column 0, then column 1...
  — with the column names in `columns` (comma-separated).

This module imports only SQLAlchemy, the standard library and `server.states`.
"""

from __future__ import annotations

import datetime as dt
from enum import StrEnum
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship
from sqlalchemy.types import TypeDecorator

from server.states import SessionState, TrialState

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}
"""Named constraints, so that Alembic can alter them on SQLite (batch mode) and PostgreSQL alike."""


def utcnow() -> dt.datetime:
    """The current wall-clock time, timezone-aware UTC."""
    return dt.datetime.now(dt.UTC)


class UTCDateTime(TypeDecorator[dt.datetime]):
    """A UTC timestamp: aware datetimes in, aware UTC datetimes out, naive UTC in the column."""

    impl = DateTime
    cache_ok = True

    def process_bind_param(self, value: dt.datetime | None, dialect: Dialect) -> dt.datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("UTCDateTime needs a timezone-aware datetime")
        return value.astimezone(dt.UTC).replace(tzinfo=None)

    def process_result_value(self, value: Any, dialect: Dialect) -> dt.datetime | None:
        if value is None:
            return None
        if isinstance(value, str):  # raw SQLite text from a hand-written query
            value = dt.datetime.fromisoformat(value)
        return value.replace(tzinfo=dt.UTC) if value.tzinfo is None else value.astimezone(dt.UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map = {  # noqa: RUF012 (SQLAlchemy's declared class attribute)
        dt.datetime: UTCDateTime(),
        dict[str, Any]: JSON(),
        list[Any]: JSON(),
    }


class RecordingState(StrEnum):
    """A recording's lifecycle; the recorder (server.storage.recorder) is its only writer."""

    RECORDING = "recording"
    COMPLETE = "complete"
    INTERRUPTED = "interrupted"


class Subject(Base):
    """A participant, known only by a pseudonymous code."""

    __tablename__ = "subjects"

    id: Mapped[int] = mapped_column(primary_key=True)
    code: Mapped[str] = mapped_column(String(64), unique=True)
    consent: Mapped[bool] = mapped_column(Boolean, default=False)
    consent_at: Mapped[dt.datetime | None]
    # Free metadata (age band, handedness...): whatever the lab's ethics approval allows.
    info: Mapped[dict[str, Any]] = mapped_column(default=dict)
    notes: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)

    sessions: Mapped[list[ExperimentSession]] = relationship(back_populates="subject")


class Protocol(Base):
    """A named, versioned protocol definition (JSON validated by server.experiments.definitions).

    Immutable once a session uses it (`locked`): editing makes a new version.
    """

    __tablename__ = "protocols"
    __table_args__ = (UniqueConstraint("name", "version", name="uq_protocols_name_version"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(128))
    version: Mapped[int] = mapped_column(Integer)
    kind: Mapped[str] = mapped_column(String(32))
    definition: Mapped[dict[str, Any]]
    description: Mapped[str] = mapped_column(Text, default="")
    locked: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class ExperimentSession(Base):
    """One subject running one protocol version on one station (table `sessions`).

    Named so as not to clash with SQLAlchemy's `Session`.
    """

    __tablename__ = "sessions"

    id: Mapped[int] = mapped_column(primary_key=True)
    subject_id: Mapped[int] = mapped_column(ForeignKey("subjects.id"), index=True)
    protocol_id: Mapped[int] = mapped_column(ForeignKey("protocols.id"), index=True)
    experimenter: Mapped[str] = mapped_column(String(128), default="")
    device_mode: Mapped[str] = mapped_column(String(16), default="sim")  # sim | hybrid | hardware
    coupling: Mapped[str] = mapped_column(String(32), default="flux-temperature")
    gains: Mapped[dict[str, Any]] = mapped_column(default=dict)
    room_temp_c: Mapped[float | None] = mapped_column(Float)
    seed: Mapped[int] = mapped_column(BigInteger, default=0)
    # Which row of the protocol's counterbalancing scheme (e.g. Latin square) this subject gets.
    counterbalance_index: Mapped[int] = mapped_column(Integer, default=0)
    state: Mapped[str] = mapped_column(String(16), default=SessionState.CREATED.value)
    notes: Mapped[str] = mapped_column(Text, default="")
    # The subject page's join code: short, unguessable, valid until the session ends or expires.
    join_code: Mapped[str | None] = mapped_column(String(16), unique=True)
    join_expires_at: Mapped[dt.datetime | None]
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    started_at: Mapped[dt.datetime | None]
    ended_at: Mapped[dt.datetime | None]

    subject: Mapped[Subject] = relationship(back_populates="sessions")
    protocol: Mapped[Protocol] = relationship()
    blocks: Mapped[list[Block]] = relationship(
        back_populates="session", order_by="Block.index", cascade="all, delete-orphan"
    )
    trials: Mapped[list[Trial]] = relationship(
        back_populates="session", order_by="Trial.index", cascade="all, delete-orphan"
    )


class Block(Base):
    """A run of trials sharing a condition (e.g. one coupling); practice blocks are flagged."""

    __tablename__ = "blocks"
    __table_args__ = (UniqueConstraint("session_id", "index", name="uq_blocks_session_index"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    index: Mapped[int] = mapped_column(Integer)
    name: Mapped[str] = mapped_column(String(128), default="")
    practice: Mapped[bool] = mapped_column(Boolean, default=False)
    condition: Mapped[dict[str, Any]] = mapped_column(default=dict)
    started_at: Mapped[dt.datetime | None]
    ended_at: Mapped[dt.datetime | None]

    session: Mapped[ExperimentSession] = relationship(back_populates="blocks")


class Trial(Base):
    """One presentation and its answer: the planned stimulus, the state, the outcome.

    `stimulus` is the planned stimulus as JSON (server.experiments.stimuli), `intensity` the
    staircase/constant-stimuli level when there is one, `coupling` the coupling scheme in force.
    """

    __tablename__ = "trials"
    __table_args__ = (UniqueConstraint("session_id", "index", name="uq_trials_session_index"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    block_id: Mapped[int | None] = mapped_column(ForeignKey("blocks.id", ondelete="SET NULL"))
    index: Mapped[int] = mapped_column(Integer)  # 0-based position in the session
    index_in_block: Mapped[int] = mapped_column(Integer, default=0)
    practice: Mapped[bool] = mapped_column(Boolean, default=False)
    condition: Mapped[str] = mapped_column(String(128), default="")
    staircase: Mapped[str | None] = mapped_column(String(64))
    intensity: Mapped[float | None] = mapped_column(Float)
    stimulus: Mapped[dict[str, Any]] = mapped_column(default=dict)
    correct_answer: Mapped[str | None] = mapped_column(String(128))
    coupling: Mapped[str] = mapped_column(String(32), default="")
    stimulus_window_s: Mapped[float | None] = mapped_column(Float)
    iti_s: Mapped[float | None] = mapped_column(Float)
    state: Mapped[str] = mapped_column(String(16), default=TrialState.PLANNED.value)
    outcome: Mapped[str | None] = mapped_column(String(32))  # correct|incorrect|answered|skipped...
    repeat_of_id: Mapped[int | None] = mapped_column(ForeignKey("trials.id", ondelete="SET NULL"))
    metrics: Mapped[dict[str, Any]] = mapped_column(default=dict)  # transparency metrics
    started_at: Mapped[dt.datetime | None]
    contact_at: Mapped[dt.datetime | None]
    ended_at: Mapped[dt.datetime | None]

    session: Mapped[ExperimentSession] = relationship(back_populates="trials")
    response: Mapped[Response | None] = relationship(
        back_populates="trial", uselist=False, cascade="all, delete-orphan"
    )


class Response(Base):
    """The subject's answer to one trial (at most one per trial; it is never overwritten)."""

    __tablename__ = "responses"

    id: Mapped[int] = mapped_column(primary_key=True)
    trial_id: Mapped[int] = mapped_column(ForeignKey("trials.id", ondelete="CASCADE"), unique=True)
    answer: Mapped[str] = mapped_column(String(128))
    # A number answered (method of limits: the display temperature when the ramp was stopped).
    value: Mapped[float | None] = mapped_column(Float)
    correct: Mapped[bool | None] = mapped_column(Boolean)
    # Measured by the subject's page (prompt shown -> answer), else by the server.
    reaction_time_s: Mapped[float | None] = mapped_column(Float)
    # Prompt published -> answer received, on the server's monotonic clock (includes network).
    server_reaction_time_s: Mapped[float | None] = mapped_column(Float)
    confidence: Mapped[float | None] = mapped_column(Float)
    source: Mapped[str] = mapped_column(String(16), default="subject")  # subject | experimenter
    mono_ns: Mapped[int] = mapped_column(BigInteger, default=0)
    received_at: Mapped[dt.datetime] = mapped_column(default=utcnow)

    trial: Mapped[Trial] = relationship(back_populates="response")


class Event(Base):
    """The event log: trial transitions, experimenter actions, safety trips, mode changes.

    `kind` is one of: `transition` (trial state change; `data` has from/to), `action`
    (experimenter: start, pause, repeat, skip, abort...), `safety` (trips and resets), `mode`
    (coupling, gains, device changes), `contact`, `info`.
    """

    __tablename__ = "events"
    __table_args__ = (Index("ix_events_session_mono", "session_id", "mono_ns"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int | None] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    trial_id: Mapped[int | None] = mapped_column(
        ForeignKey("trials.id", ondelete="CASCADE"), index=True
    )
    kind: Mapped[str] = mapped_column(String(16))
    name: Mapped[str] = mapped_column(String(64))
    mono_ns: Mapped[int] = mapped_column(BigInteger)
    wall_time: Mapped[dt.datetime] = mapped_column(default=utcnow)
    source: Mapped[str] = mapped_column(String(32), default="server")
    message: Mapped[str] = mapped_column(Text, default="")
    data: Mapped[dict[str, Any]] = mapped_column(default=dict)


class Recording(Base):
    """A run of samples at the loop rate, for a trial, a session, or neither (free recording)."""

    __tablename__ = "recordings"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int | None] = mapped_column(
        ForeignKey("sessions.id", ondelete="SET NULL"), index=True
    )
    trial_id: Mapped[int | None] = mapped_column(
        ForeignKey("trials.id", ondelete="SET NULL"), index=True
    )
    state: Mapped[str] = mapped_column(String(16), default=RecordingState.RECORDING.value)
    rate_hz: Mapped[float] = mapped_column(Float)
    started_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    ended_at: Mapped[dt.datetime | None]
    n_samples: Mapped[int] = mapped_column(BigInteger, default=0)

    chunks: Mapped[list[SampleChunk]] = relationship(
        back_populates="recording",
        order_by="SampleChunk.chunk_index",
        cascade="all, delete-orphan",
    )


class SampleChunk(Base):
    """A block of consecutive samples: float64 little-endian, column-major (see module doc)."""

    __tablename__ = "sample_chunks"
    __table_args__ = (
        UniqueConstraint("recording_id", "chunk_index", name="uq_sample_chunks_recording_chunk"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    recording_id: Mapped[int] = mapped_column(ForeignKey("recordings.id", ondelete="CASCADE"))
    chunk_index: Mapped[int] = mapped_column(Integer)
    t_start_s: Mapped[float] = mapped_column(Float)
    t_end_s: Mapped[float] = mapped_column(Float)
    n_samples: Mapped[int] = mapped_column(Integer)
    columns: Mapped[str] = mapped_column(Text)
    data: Mapped[bytes] = mapped_column(LargeBinary)

    recording: Mapped[Recording] = relationship(back_populates="chunks")


class StationSetting(Base):
    """Station-wide settings kept across restarts (last coupling, gains, calibration...)."""

    __tablename__ = "station_settings"

    key: Mapped[str] = mapped_column(String(128), primary_key=True)
    value: Mapped[Any] = mapped_column(JSON)
    updated_at: Mapped[dt.datetime] = mapped_column(default=utcnow, onupdate=utcnow)
