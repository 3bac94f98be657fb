"""Recorded samples: read the stored chunks and write them as CSV, column by column.

A chunk (docs/interfaces.md) is one float64 little-endian, column-major blob: column 0's
`n_samples` values, then column 1's, ... So the CSV writer never builds rows of Python floats:
it views the blob as a (columns x samples) array and formats each run of consecutive float
columns in one C call (orjson's ryu: the shortest digits that round-trip a float64, lossless,
unlike the sqlite3 shell's 15 significant digits, REFERENCES.md section 7), each integer column
(`INTEGER_COLUMNS`: the tick index, the contact and drive flags) as integers (`21326`, `0`) when
every value of the chunk's column is integral, and only then joins the pieces line by line. A
value that is not integral (NaN) in an integer column, or a NaN/infinity in a float column, is
written by `repr` (`nan`, `inf`): nothing is ever lost.

Measured by bench/export_csv.py against `sqlite3 -csv` on the same file (README).

May import: sqlalchemy, numpy, orjson, the standard library, server.storage.models and
server.control.loop (the column names).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np
import orjson
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from server.control.loop import INTEGER_COLUMNS
from server.storage.models import SampleChunk

#: Integers up to 2**53 are exactly representable in a float64 (and so were stored exactly).
_EXACT_INT = float(2**53)


class SamplesError(LookupError):
    """A recording's chunks cannot be read as one table (corrupt size, columns that change)."""


def chunk_columns(columns: str, n_samples: int, data: bytes) -> tuple[list[str], np.ndarray]:
    """(column names, array of shape (n_columns, n_samples)): a view of the column-major blob."""
    names = columns.split(",")
    flat = np.frombuffer(data, dtype="<f8")
    if flat.size != n_samples * len(names):
        raise SamplesError(f"{flat.size} values for {n_samples} samples x {len(names)} columns")
    return names, flat.reshape(len(names), n_samples)


def _integral(column: np.ndarray) -> bool:
    with np.errstate(invalid="ignore"):
        return bool(np.all(np.abs(column) <= _EXACT_INT) and np.all(column == np.trunc(column)))


def _int_or_repr(value: float) -> str:
    return str(int(value)) if value.is_integer() else repr(value)


def _integer_cells(column: np.ndarray) -> list[bytes]:
    """An integer column's cells: `21326`, `0`; a value that is not integral as its float."""
    if _integral(column):
        text = orjson.dumps(column.astype(np.int64), option=orjson.OPT_SERIALIZE_NUMPY)
        return text[1:-1].split(b",")
    return [_int_or_repr(v).encode() for v in column.tolist()]


def _float_rows(columns: np.ndarray) -> list[bytes]:
    """Row segments `a,b,c` of consecutive float columns (shape (k, n)), shortest round-trip.

    orjson formats a C-contiguous float64 array in one call with ryu (shortest digits that
    round-trip; `1e-7` where `repr` says `1e-07`, the same digits); it would write NaN and
    infinities as `null`, so a block holding one is formatted with `repr` instead (`nan`, `inf`).
    """
    rows = np.ascontiguousarray(columns.T)
    if np.isfinite(rows).all():
        return orjson.dumps(rows, option=orjson.OPT_SERIALIZE_NUMPY)[2:-2].split(b"],[")
    return [",".join(map(float.__repr__, row)).encode() for row in rows.tolist()]


def format_columns(names: Sequence[str], columns: np.ndarray) -> bytes:
    """CSV lines (no header) for `columns` of shape (n_columns, n_samples).

    Consecutive float columns are formatted together (`_float_rows`), each integer column on
    its own (`_integer_cells`); only then are the pieces joined line by line.
    """
    if columns.shape[1] == 0:
        return b""
    pieces: list[list[bytes]] = []
    j = 0
    while j < len(names):
        if names[j] in INTEGER_COLUMNS:
            pieces.append(_integer_cells(columns[j]))
            j += 1
            continue
        k = j
        while k < len(names) and names[k] not in INTEGER_COLUMNS:
            k += 1
        pieces.append(_float_rows(columns[j:k]))
        j = k
    lines = pieces[0] if len(pieces) == 1 else map(b",".join, zip(*pieces, strict=True))
    return b"\n".join(lines) + b"\n"


def iter_chunk_rows(db: Session, recording_id: int) -> Iterator[tuple[str, int, bytes]]:
    """(columns, n_samples, data) of each chunk in order, without building ORM objects."""
    query = (
        select(SampleChunk.columns, SampleChunk.n_samples, SampleChunk.data)
        .where(SampleChunk.recording_id == recording_id)
        .order_by(SampleChunk.chunk_index)
        .execution_options(yield_per=8)
    )
    yield from ((columns, n, data) for columns, n, data in db.execute(query))


def recording_csv(factory: sessionmaker[Session], recording_ids: Sequence[int]) -> Iterator[bytes]:
    """The recordings' samples as one CSV (header once), chunk by chunk, in the given order."""
    with factory() as db:
        header: list[str] | None = None
        for recording_id in recording_ids:
            for index, (columns, n_samples, data) in enumerate(iter_chunk_rows(db, recording_id)):
                try:
                    names, block = chunk_columns(columns, n_samples, data)
                except SamplesError as exc:
                    raise SamplesError(f"recording {recording_id}, chunk {index}: {exc}") from exc
                if header is None:
                    header = names
                    yield (",".join(names) + "\n").encode()
                elif names != header:
                    raise SamplesError(f"recording {recording_id}: columns change at chunk {index}")
                yield format_columns(names, block)
        if header is None:
            yield b""
