"""Exports, streamed in constant memory: tidy CSV, JSON, BIDS-style beh.tsv, samples, a zip.

Every function here returns an iterator of `bytes` that reads the database as it goes (rows with
`yield_per`, sample chunks one at a time), so a long session exports without holding it in
memory; FastAPI streams the iterator as it is produced.

- `session_csv`: one row per trial, tidy (no JSON in cells, REFERENCES §6 jsPsych#80): the
  stimuli of each interval in their own columns, coupling, answer, correctness, reaction time,
  confidence, the trial's transparency metrics. `DATA_DICTIONARY` describes every column; the
  BIDS sidecar is the same dictionary.
- `session_json`: everything — session, subject, protocol definition, blocks, trials with their
  response and events, and the session-level events.
- `bids_tsv` / `bids_sidecar`: `sub-<code>_task-<name>_beh.tsv` + its JSON sidecar (BIDS
  1.9 "Behavioral experiments (with no neural recordings)"): `n/a` for missing values.
- `trial_samples_csv`: one trial's recorded samples, columnar from the chunks, with every float
  written by `repr` (the shortest string that round-trips a float64: lossless, unlike the
  sqlite3 shell's 15 digits, REFERENCES §7).
- zips of the session and of the BIDS files: `server.storage.archive`.

May import: sqlalchemy, numpy, orjson, the standard library, server.storage.models, .samples
and .errors.
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Iterator
from typing import Any

import numpy as np
import orjson
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from server.storage.errors import NotFound
from server.storage.models import (
    Block,
    Event,
    ExperimentSession,
    Protocol,
    Recording,
    Response,
    SampleChunk,
    Subject,
    Trial,
)
from server.storage.samples import SamplesError, chunk_columns, recording_csv

METRIC_COLUMNS = (
    "rms_temperature_error_c",
    "max_temperature_error_c",
    "rms_flux_error_w",
    "max_flux_error_w",
    "lag_s",
    "settling_s",
    "stable",
    "limited_events",
    "limited_s",
)
TRIAL_COLUMNS = (
    "session_id",
    "subject",
    "protocol",
    "protocol_version",
    "trial_id",
    "trial_index",
    "block",
    "index_in_block",
    "practice",
    "condition",
    "staircase",
    "intensity",
    "coupling",
    "n_intervals",
)
INTERVAL_FIELDS = ("label", "material", "effusivity", "temp_c")
RESPONSE_COLUMNS = (
    "correct_answer",
    "answer",
    "value",
    "correct",
    "reaction_time_s",
    "server_reaction_time_s",
    "confidence",
    "response_source",
    "state",
    "outcome",
    "repeat_of_id",
    "started_at",
    "contact_at",
    "ended_at",
)
DATA_DICTIONARY: dict[str, dict[str, Any]] = {
    "session_id": {"Description": "database id of the session"},
    "subject": {"Description": "the subject's pseudonymous code"},
    "protocol": {"Description": "protocol name"},
    "protocol_version": {"Description": "protocol version (immutable once used)"},
    "trial_id": {"Description": "database id of the trial"},
    "trial_index": {"Description": "0-based position of the trial in the session"},
    "block": {"Description": "block name (practice blocks are named 'practice')"},
    "index_in_block": {"Description": "0-based position in the block"},
    "practice": {"Description": "1 for a practice trial (not scored), else 0"},
    "condition": {"Description": "condition label from the protocol definition"},
    "staircase": {"Description": "staircase/QUEST that chose the level, if any"},
    "intensity": {"Description": "level of the varied parameter (see the protocol)"},
    "coupling": {"Description": "coupling scheme in force; 'display' for method-of-limits"},
    "n_intervals": {"Description": "number of stimuli presented in the trial"},
    "stimulus_<i>_label": {"Description": "what interval i presented"},
    "stimulus_<i>_material": {"Description": "catalogue material of interval i, if known"},
    "stimulus_<i>_effusivity": {
        "Description": "effusivity of interval i's object",
        "Units": "W s^0.5 m^-2 K^-1",
    },
    "stimulus_<i>_temp_c": {"Description": "object temperature of interval i", "Units": "degC"},
    "correct_answer": {"Description": "the answer that is correct (empty where none is)"},
    "answer": {"Description": "the answer given"},
    "value": {"Description": "a number answered (method of limits: display temp at stop)"},
    "correct": {"Description": "1 right, 0 wrong, empty when not applicable or unanswered"},
    "reaction_time_s": {
        "Description": "prompt shown -> answer, measured by the subject's page (else server)",
        "Units": "s",
    },
    "server_reaction_time_s": {
        "Description": "prompt published -> answer received, server clock",
        "Units": "s",
    },
    "confidence": {"Description": "confidence rating on the protocol's scale"},
    "response_source": {"Description": "subject or experimenter"},
    "state": {"Description": "final trial state (complete, skipped, aborted, interrupted)"},
    "outcome": {"Description": "answered, stopped, cutoff, timeout, no_contact, skipped..."},
    "repeat_of_id": {"Description": "trial_id this trial repeats"},
    "started_at": {"Description": "trial start, UTC ISO 8601"},
    "contact_at": {"Description": "first contact (stimulus window start), UTC ISO 8601"},
    "ended_at": {"Description": "trial end, UTC ISO 8601"},
    "rms_temperature_error_c": {
        "Description": "RMS display-robot temperature error in contact",
        "Units": "degC",
    },
    "max_temperature_error_c": {
        "Description": "max |temperature error| in contact",
        "Units": "degC",
    },
    "rms_flux_error_w": {"Description": "RMS master-slave flux error in contact", "Units": "W"},
    "max_flux_error_w": {"Description": "max |flux error| in contact", "Units": "W"},
    "lag_s": {"Description": "display lag behind the robot (cross-correlation)", "Units": "s"},
    "settling_s": {"Description": "settling time of the display after contact", "Units": "s"},
    "stable": {"Description": "1 when the coupling stayed stable, else 0"},
    "limited_events": {
        "Description": "stretches in which the supervisor clipped the rendering during the trial"
        " (fade-out near the limits, rate or current limit: the stimulus was not rendered as"
        " asked; the `limited` events say cause, requested and rendered); empty when none"
    },
    "limited_s": {"Description": "total time the rendering was clipped", "Units": "s"},
}


class ExportError(NotFound):
    """The session or trial to export does not exist (or has no samples)."""


# -- helpers ----------------------------------------------------------------------------------
def _cell(value: Any, missing: str = "") -> str:
    if value is None:
        return missing
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, float):
        return repr(value) if value == value else missing
    if hasattr(value, "isoformat"):
        return str(value.isoformat())
    return str(value)


def _intervals(stimulus: dict[str, Any]) -> list[dict[str, Any]]:
    raw = stimulus.get("intervals") or []
    labels = stimulus.get("labels") or []
    effusivities = stimulus.get("effusivities") or []
    out = []
    for i, s in enumerate(raw):
        eff = s.get("effusivity")
        out.append(
            {
                "label": labels[i] if i < len(labels) else s.get("label"),
                "material": s.get("material"),
                "effusivity": eff if eff is not None else (effusivities[i : i + 1] or [None])[0],
                "temp_c": s.get("temp_c"),
            }
        )
    return out


def _session_rows(db: Session, session_id: int) -> tuple[ExperimentSession, Subject, Protocol]:
    row = db.get(ExperimentSession, session_id)
    if row is None:
        raise ExportError(f"no session {session_id}")
    return row, db.get_one(Subject, row.subject_id), db.get_one(Protocol, row.protocol_id)


def _trials(db: Session, session_id: int) -> Iterator[tuple[Trial, Response | None]]:
    query = (
        select(Trial, Response)
        .outerjoin(Response, Response.trial_id == Trial.id)
        .where(Trial.session_id == session_id)
        .order_by(Trial.index)
        .execution_options(yield_per=500)
    )
    yield from db.execute(query)


def _max_intervals(db: Session, session_id: int) -> int:
    n = 0
    query = select(Trial.stimulus).where(Trial.session_id == session_id)
    for (stimulus,) in db.execute(query.execution_options(yield_per=1000)):
        n = max(n, len((stimulus or {}).get("intervals") or []))
    return n


def trial_header(n_intervals: int) -> list[str]:
    interval_cols = [f"stimulus_{i + 1}_{f}" for i in range(n_intervals) for f in INTERVAL_FIELDS]
    return [*TRIAL_COLUMNS, *interval_cols, *RESPONSE_COLUMNS, *METRIC_COLUMNS]


def _trial_record(
    session: ExperimentSession,
    subject: Subject,
    protocol: Protocol,
    trial: Trial,
    response: Response | None,
    n_intervals: int,
) -> list[Any]:
    stimulus = trial.stimulus or {}
    intervals = _intervals(stimulus)
    cells: list[Any] = [
        session.id,
        subject.code,
        protocol.name,
        protocol.version,
        trial.id,
        trial.index,
        stimulus.get("block", ""),
        trial.index_in_block,
        trial.practice,
        trial.condition,
        trial.staircase,
        trial.intensity,
        trial.coupling,
        len(intervals),
    ]
    for i in range(n_intervals):
        iv = intervals[i] if i < len(intervals) else {}
        cells.extend(iv.get(f) for f in INTERVAL_FIELDS)
    r = response
    cells.extend(
        [
            trial.correct_answer,
            r.answer if r else None,
            r.value if r else None,
            r.correct if r else None,
            r.reaction_time_s if r else None,
            r.server_reaction_time_s if r else None,
            r.confidence if r else None,
            r.source if r else None,
            trial.state,
            trial.outcome,
            trial.repeat_of_id,
            trial.started_at,
            trial.contact_at,
            trial.ended_at,
        ]
    )
    metrics = trial.metrics or {}
    cells.extend(metrics.get(k) for k in METRIC_COLUMNS)
    return cells


def _delimited(
    factory: sessionmaker[Session], session_id: int, delimiter: str, missing: str
) -> Iterator[bytes]:
    with factory() as db:
        session, subject, protocol = _session_rows(db, session_id)
        n = _max_intervals(db, session_id)
        buf = io.StringIO()
        writer = csv.writer(buf, delimiter=delimiter, lineterminator="\n")
        writer.writerow(trial_header(n))
        for trial, response in _trials(db, session_id):
            record = _trial_record(session, subject, protocol, trial, response, n)
            writer.writerow([_cell(v, missing) for v in record])
            if buf.tell() > 64_000:
                yield buf.getvalue().encode()
                buf.seek(0)
                buf.truncate()
        yield buf.getvalue().encode()


def session_csv(factory: sessionmaker[Session], session_id: int) -> Iterator[bytes]:
    """One row per trial, comma-separated, empty cells for missing values."""
    _check_session(factory, session_id)
    return _delimited(factory, session_id, ",", "")


def bids_tsv(factory: sessionmaker[Session], session_id: int) -> Iterator[bytes]:
    """The same table as BIDS `_beh.tsv`: tab-separated, `n/a` for missing values."""
    _check_session(factory, session_id)
    return _delimited(factory, session_id, "\t", "n/a")


def bids_sidecar(factory: sessionmaker[Session], session_id: int) -> dict[str, Any]:
    """The `_beh.json` sidecar: task metadata and a description of every column."""
    with factory() as db:
        session, _subject, protocol = _session_rows(db, session_id)
        n = _max_intervals(db, session_id)
    columns: dict[str, Any] = {}
    for name in trial_header(n):
        generic = re.sub(r"^stimulus_\d+_", "stimulus_<i>_", name)
        columns[name] = DATA_DICTIONARY.get(generic, {"Description": name})
    return {
        "TaskName": protocol.name,
        "TaskDescription": protocol.description or protocol.kind,
        "ProtocolVersion": protocol.version,
        "ProtocolKind": protocol.kind,
        "DeviceMode": session.device_mode,
        "Coupling": session.coupling,
        "RoomTemperature": session.room_temp_c,
        **columns,
    }


def bids_names(factory: sessionmaker[Session], session_id: int) -> tuple[str, str]:
    """(subject label, task label) with only BIDS-legal alphanumerics."""
    with factory() as db:
        _session, subject, protocol = _session_rows(db, session_id)

    def label(text: str) -> str:
        return re.sub(r"[^A-Za-z0-9]", "", text) or "x"

    return label(subject.code), label(protocol.name)


def _check_session(factory: sessionmaker[Session], session_id: int) -> None:
    with factory() as db:
        if db.get(ExperimentSession, session_id) is None:
            raise ExportError(f"no session {session_id}")


# -- JSON --------------------------------------------------------------------------------------
def _row_dict(row: Any, skip: tuple[str, ...] = ()) -> dict[str, Any]:
    return {c.key: getattr(row, c.key) for c in row.__mapper__.column_attrs if c.key not in skip}


def _dumps(value: Any) -> bytes:
    return orjson.dumps(value, option=orjson.OPT_SERIALIZE_NUMPY, default=str)


def session_json(factory: sessionmaker[Session], session_id: int) -> Iterator[bytes]:
    """Everything about a session as one JSON document, streamed trial by trial."""
    _check_session(factory, session_id)
    return _session_json(factory, session_id)


def _session_json(factory: sessionmaker[Session], session_id: int) -> Iterator[bytes]:
    with factory() as db:
        session, subject, protocol = _session_rows(db, session_id)
        head = {
            "format": "teletherm-session",
            "format_version": 1,
            "session": _row_dict(session, skip=("join_code",)),
            "subject": _row_dict(subject),
            "protocol": _row_dict(protocol),
            "blocks": [
                _row_dict(b)
                for b in db.scalars(select(Block).where(Block.session_id == session_id))
            ],
        }
        yield _dumps(head)[:-1] + b',"trials":['
        first = True
        for trial, response in _trials(db, session_id):
            item = _row_dict(trial)
            item["response"] = None if response is None else _row_dict(response)
            events = db.scalars(
                select(Event).where(Event.trial_id == trial.id).order_by(Event.mono_ns, Event.id)
            )
            item["events"] = [_row_dict(e) for e in events]
            recs = db.scalars(select(Recording).where(Recording.trial_id == trial.id))
            item["recordings"] = [_row_dict(r) for r in recs]
            yield (b"" if first else b",") + _dumps(item)
            first = False
        yield b'],"events":['
        query = (
            select(Event)
            .where(Event.session_id == session_id, Event.trial_id.is_(None))
            .order_by(Event.mono_ns, Event.id)
            .execution_options(yield_per=500)
        )
        first = True
        for event in db.scalars(query):
            yield (b"" if first else b",") + _dumps(_row_dict(event))
            first = False
        yield b"]}"


# -- samples -----------------------------------------------------------------------------------
def decode_chunk(chunk: SampleChunk) -> tuple[list[str], np.ndarray]:
    """(column names, array of shape (n_samples, n_columns)) from a column-major chunk."""
    try:
        names, columns = chunk_columns(chunk.columns, chunk.n_samples, chunk.data)
    except SamplesError as exc:
        raise ExportError(f"chunk {chunk.id}: {exc}") from exc
    return names, columns.T


def trial_recording_id(db: Session, trial_id: int) -> int | None:
    """The trial's (latest) recording id."""
    return db.scalars(
        select(Recording.id).where(Recording.trial_id == trial_id).order_by(Recording.id.desc())
    ).first()


def iter_chunks(db: Session, recording_id: int) -> Iterator[SampleChunk]:
    query = (
        select(SampleChunk)
        .where(SampleChunk.recording_id == recording_id)
        .order_by(SampleChunk.chunk_index)
        .execution_options(yield_per=8)
    )
    yield from db.scalars(query)


def load_trial_samples(factory: sessionmaker[Session], trial_id: int) -> dict[str, np.ndarray]:
    """A trial's samples as columns (one trial fits in memory; exports use the iterators)."""
    with factory() as db:
        rec = trial_recording_id(db, trial_id)
        if rec is None:
            return {}
        parts: list[np.ndarray] = []
        names: list[str] = []
        for chunk in iter_chunks(db, rec):
            names, block = decode_chunk(chunk)
            parts.append(block)
    if not parts:
        return {}
    data = np.concatenate(parts, axis=0)
    return {name: data[:, i].copy() for i, name in enumerate(names)}


def trial_recording_ids(db: Session, trial_id: int) -> list[int]:
    """Every recording attached to the trial, oldest first (the runner's own, and any the
    experimenter started for it: the recorder holds one at a time, so they never overlap)."""
    query = select(Recording.id).where(Recording.trial_id == trial_id).order_by(Recording.id)
    return list(db.scalars(query))


def trial_samples_recordings(
    factory: sessionmaker[Session], trial_id: int, recording_id: int | None = None
) -> list[int]:
    """The recordings a trial's samples export holds: all of the trial's, in order (nothing
    recorded is hidden), or the one `recording_id` of them; ExportError when there are none."""
    with factory() as db:
        if db.get(Trial, trial_id) is None:
            raise ExportError(f"no trial {trial_id}")
        ids = trial_recording_ids(db, trial_id)
    if recording_id is not None:
        if recording_id not in ids:
            raise ExportError(f"recording {recording_id} is not one of trial {trial_id}'s {ids}")
        ids = [recording_id]
    if not ids:
        raise ExportError(f"trial {trial_id} has no recorded samples")
    return ids


def trial_samples_csv(
    factory: sessionmaker[Session], trial_id: int, recording_id: int | None = None
) -> Iterator[bytes]:
    """The trial's samples as CSV, chunk by chunk, floats lossless (`server.storage.samples`):
    the recordings `trial_samples_recordings` names, one header."""
    return _samples_csv(factory, trial_samples_recordings(factory, trial_id, recording_id))


def recording_samples_csv(factory: sessionmaker[Session], recording_id: int) -> Iterator[bytes]:
    """Any recording's samples (a free one too) as CSV, floats lossless."""
    with factory() as db:
        if db.get(Recording, recording_id) is None:
            raise ExportError(f"no recording {recording_id}")
    return _samples_csv(factory, recording_id)


def list_recordings(
    factory: sessionmaker[Session], session_id: int | None = None, trial_id: int | None = None
) -> list[dict[str, Any]]:
    """Every recording (free ones too), newest first, optionally of a session or a trial."""
    query = select(Recording).order_by(Recording.id.desc())
    if session_id is not None:
        query = query.where(Recording.session_id == session_id)
    if trial_id is not None:
        query = query.where(Recording.trial_id == trial_id)
    with factory() as db:
        return [
            {
                "id": r.id,
                "session_id": r.session_id,
                "trial_id": r.trial_id,
                "state": r.state,
                "rate_hz": r.rate_hz,
                "started_at": r.started_at,
                "ended_at": r.ended_at,
                "n_samples": r.n_samples,
            }
            for r in db.scalars(query)
        ]


def _samples_csv(factory: sessionmaker[Session], recording_ids: int | list[int]) -> Iterator[bytes]:
    ids = [recording_ids] if isinstance(recording_ids, int) else recording_ids
    try:
        yield from recording_csv(factory, ids)
    except SamplesError as exc:
        raise ExportError(str(exc)) from exc
