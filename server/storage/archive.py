"""Zip exports, written on the fly: the whole session, and a minimal BIDS-style dataset.

`zipfile` writes into a sink whose bytes are handed out as soon as they are written, entry by
entry and sample chunk by sample chunk (zip data descriptors need no seeking), so a zip of a
long session is produced in constant memory like the other exports (`server.storage.export`).

May import: the standard library, sqlalchemy, server.storage.
"""

from __future__ import annotations

import io
import zipfile
from collections.abc import Iterable, Iterator
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from server.storage.export import (
    _check_session,
    _dumps,
    _samples_csv,
    bids_names,
    bids_sidecar,
    bids_tsv,
    session_csv,
    session_json,
    trial_recording_id,
)
from server.storage.models import Trial


class _Sink(io.RawIOBase):
    """A write-only stream whose bytes are taken out as they come (zipfile writes into it)."""

    def __init__(self) -> None:
        self._parts: list[bytes] = []
        self._pos = 0

    def writable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        data = bytes(b)
        self._parts.append(data)
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def take(self) -> bytes:
        out = b"".join(self._parts)
        self._parts.clear()
        return out


def session_zip(factory: sessionmaker[Session], session_id: int) -> Iterator[bytes]:
    """The whole session as a zip, produced entry by entry and chunk by chunk."""
    _check_session(factory, session_id)
    return _session_zip(factory, session_id)


def _session_zip(factory: sessionmaker[Session], session_id: int) -> Iterator[bytes]:
    sub, task = bids_names(factory, session_id)
    sink = _Sink()
    stem = f"session-{session_id}"
    with zipfile.ZipFile(sink, "w", compression=zipfile.ZIP_DEFLATED) as zf:  # type: ignore[arg-type]

        def entry(name: str, parts: Iterable[bytes]) -> Iterator[bytes]:
            with zf.open(f"{stem}/{name}", "w", force_zip64=True) as f:
                for part in parts:
                    f.write(part)
                    out = sink.take()
                    if out:
                        yield out
            yield sink.take()

        yield from entry("trials.csv", session_csv(factory, session_id))
        yield from entry("data_dictionary.json", [_dumps(bids_sidecar(factory, session_id))])
        yield from entry("session.json", session_json(factory, session_id))
        bids = f"bids/sub-{sub}/beh/sub-{sub}_task-{task}_beh"
        yield from entry(f"{bids}.tsv", bids_tsv(factory, session_id))
        yield from entry(f"{bids}.json", [_dumps(bids_sidecar(factory, session_id))])
        with factory() as db:
            trials = [
                (t.id, t.index, trial_recording_id(db, t.id))
                for t in db.scalars(select(Trial).where(Trial.session_id == session_id))
            ]
        for trial_id, index, rec in sorted(trials, key=lambda x: x[1]):
            if rec is not None:
                name = f"samples/trial-{index:04d}-id{trial_id}.csv"
                yield from entry(name, _samples_csv(factory, rec))
    yield sink.take()


def bids_zip(factory: sessionmaker[Session], session_id: int) -> Iterator[bytes]:
    """A minimal BIDS-style dataset: dataset_description.json + the subject's beh.tsv/json."""
    _check_session(factory, session_id)
    return _bids_zip(factory, session_id)


def _bids_zip(factory: sessionmaker[Session], session_id: int) -> Iterator[bytes]:
    sub, task = bids_names(factory, session_id)
    sink = _Sink()
    description = {
        "Name": f"teletherm session {session_id}",
        "BIDSVersion": "1.9.0",
        "DatasetType": "raw",
        "GeneratedBy": [{"Name": "teletherm"}],
    }
    with zipfile.ZipFile(sink, "w", compression=zipfile.ZIP_DEFLATED) as zf:  # type: ignore[arg-type]
        stem = f"sub-{sub}/beh/sub-{sub}_task-{task}_beh"
        zf.writestr("dataset_description.json", _dumps(description))
        with zf.open(f"{stem}.tsv", "w", force_zip64=True) as f:
            for part in bids_tsv(factory, session_id):
                f.write(part)
                yield sink.take()
        zf.writestr(f"{stem}.json", _dumps(bids_sidecar(factory, session_id)))
    yield sink.take()
