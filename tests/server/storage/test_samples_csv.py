"""The samples CSV (server.storage.samples): lossless floats, integer columns as integers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from server.control.loop import BASE_COLUMNS, INTEGER_COLUMNS, TRUTH_COLUMNS
from server.storage import db, export
from server.storage.models import Recording, SampleChunk
from server.storage.samples import recording_csv

COLUMNS = BASE_COLUMNS + TRUTH_COLUMNS


def store(url: str, blocks: list[np.ndarray]) -> tuple[object, int]:
    """A recording whose chunks are `blocks` (each (n_samples, n_columns)), in a real file."""
    engine, factory = db.open_database(url)
    with db.transaction(factory) as s:
        rec = Recording(rate_hz=1000.0, state="complete")
        s.add(rec)
        s.flush()
        for index, block in enumerate(blocks):
            s.add(
                SampleChunk(
                    recording_id=rec.id,
                    chunk_index=index,
                    t_start_s=0.0,
                    t_end_s=0.0,
                    n_samples=block.shape[0],
                    columns=",".join(COLUMNS),
                    data=np.ascontiguousarray(block.T, dtype="<f8").tobytes(),
                )
            )
        rec_id = rec.id
    engine.dispose()
    return factory, rec_id


def random_floats(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """Every kind of float64: random bit patterns (any exponent, subnormals, both zeros)."""
    bits = rng.integers(0, 2**64, size=shape, dtype=np.uint64, endpoint=False)
    values = bits.view(np.float64).copy()
    values[~np.isfinite(values)] = 1.5  # non-finite values have their own test
    values[0, :] = -0.0
    values[1, :] = 5e-324
    values[2, :] = 0.1 + 0.2
    return values


def parse(text: str) -> tuple[list[str], list[list[str]]]:
    lines = text.splitlines()
    return lines[0].split(","), [line.split(",") for line in lines[1:]]


def test_every_float_round_trips_bit_exactly(tmp_path: Path) -> None:
    rng = np.random.default_rng(14)
    blocks = []
    for n in (500, 1, 317):
        block = random_floats(rng, (max(n, 3), len(COLUMNS)))[:n]
        for name in INTEGER_COLUMNS:
            block[:, COLUMNS.index(name)] = rng.integers(0, 2**53, n)
        blocks.append(block)
    factory, rec_id = store(f"sqlite:///{tmp_path / 'a.db'}", blocks)
    header, rows = parse(b"".join(recording_csv(factory, [rec_id])).decode())
    assert header == list(COLUMNS)
    data = np.concatenate(blocks)
    parsed = np.array([[float(cell) for cell in row] for row in rows])
    assert parsed.shape == data.shape
    assert np.array_equal(parsed.view(np.uint64), data.view(np.uint64))  # bit for bit (-0.0 too)


def test_integer_columns_are_written_as_integers(tmp_path: Path) -> None:
    n = 600
    block = np.zeros((n, len(COLUMNS)))
    block[:, COLUMNS.index("t_s")] = np.arange(n) / 1000.0
    block[:, COLUMNS.index("tick")] = 21326 + np.arange(n)
    block[:, COLUMNS.index("contact")] = np.arange(n) % 2
    block[:, COLUMNS.index("drive_on")] = 1.0
    block[:, COLUMNS.index("T_display_c")] = 32.0
    factory, rec_id = store(f"sqlite:///{tmp_path / 'b.db'}", [block])
    header, rows = parse(b"".join(recording_csv(factory, [rec_id])).decode())
    tick, contact, drive = (header.index(c) for c in ("tick", "contact", "drive_on"))
    assert rows[0][tick] == "21326" and rows[-1][tick] == str(21326 + n - 1)
    assert [r[contact] for r in rows[:3]] == ["0", "1", "0"]
    assert {r[drive] for r in rows} == {"1"}
    assert rows[0][header.index("T_display_c")] == "32.0"  # a float column stays a float


def test_non_finite_values_are_kept(tmp_path: Path) -> None:
    """NaN and infinities (a float column) and a NaN in an integer column are not lost."""
    block = np.ones((4, len(COLUMNS)))
    block[1, COLUMNS.index("T_robot_c")] = math.nan
    block[2, COLUMNS.index("phi_master_w")] = -math.inf
    block[3, COLUMNS.index("contact")] = math.nan
    block[3, COLUMNS.index("tick")] = 7.0
    factory, rec_id = store(f"sqlite:///{tmp_path / 'c.db'}", [block])
    header, rows = parse(b"".join(recording_csv(factory, [rec_id])).decode())
    assert rows[1][header.index("T_robot_c")] == "nan"
    assert rows[2][header.index("phi_master_w")] == "-inf"
    assert rows[3][header.index("contact")] == "nan" and rows[0][header.index("contact")] == "1"
    assert rows[3][header.index("tick")] == "7"
    parsed = np.array([[float(cell) for cell in row] for row in rows])
    assert np.array_equal(parsed, block, equal_nan=True)


def test_trial_export_uses_the_same_writer(tmp_path: Path) -> None:
    """The trial's samples endpoint goes through the columnar writer (integers as integers)."""
    block = np.zeros((3, len(COLUMNS)))
    block[:, COLUMNS.index("tick")] = [5, 6, 7]
    factory, rec_id = store(f"sqlite:///{tmp_path / 'd.db'}", [block])
    text = b"".join(export._samples_csv(factory, rec_id)).decode()  # type: ignore[arg-type]
    header, rows = parse(text)
    assert [r[header.index("tick")] for r in rows] == ["5", "6", "7"]
