"""Exports: tidy CSV/BIDS columns, lossless samples, JSON and zip that reload, streaming."""

from __future__ import annotations

import io
import json
import math
import tracemalloc
import zipfile

import numpy as np
import pandas as pd
import pytest

from server.storage import archive, db, export
from server.storage.models import (
    ExperimentSession,
    Protocol,
    Recording,
    Response,
    SampleChunk,
    Subject,
    Trial,
)

COLUMNS = ["t_s", "T_display_c", "phi_master_w", "contact"]
TRICKY = [0.1 + 0.2, 1 / 3, 1e-300, -0.0, math.pi * 1e10, 5e-324, 123456789.123456789]


def chunk_bytes(block: np.ndarray) -> bytes:
    """Column-major float64 little-endian (docs/interfaces.md)."""
    return np.ascontiguousarray(block.T, dtype="<f8").tobytes()


def populate(url: str, n_chunks: int = 3, chunk_n: int = 5):  # type: ignore[no-untyped-def]
    engine, factory = db.open_database(url)
    with db.transaction(factory) as s:
        subj = Subject(code="S 07")
        proto = Protocol(name="which metal", version=2, kind="nafc", definition={})
        s.add_all([subj, proto])
        s.flush()
        sess = ExperimentSession(subject_id=subj.id, protocol_id=proto.id, coupling="flux-flux")
        s.add(sess)
        s.flush()
        stim = {
            "intervals": [
                {"type": "virtual", "material": "copper", "temp_c": 23.0},
                {"type": "virtual", "effusivity": 500.0, "temp_c": 23.0},
            ],
            "labels": ["copper", "e=500"],
            "effusivities": [37100.0, 500.0],
            "block": "main",
        }
        t0 = Trial(
            session_id=sess.id,
            index=0,
            practice=True,
            condition="cu-x",
            stimulus=stim,
            correct_answer="1",
            coupling="flux-flux",
            state="complete",
            outcome="answered",
            metrics={"rms_temperature_error_c": 0.25, "stable": True},
        )
        t1 = Trial(
            session_id=sess.id,
            index=1,
            condition="cu-x",
            stimulus=stim,
            correct_answer="2",
            coupling="flux-flux",
            state="skipped",
            outcome="skipped",
        )
        s.add_all([t0, t1])
        s.flush()
        s.add(
            Response(trial_id=t0.id, answer="1", correct=True, reaction_time_s=0.5, confidence=2.0)
        )
        rec = Recording(trial_id=t0.id, session_id=sess.id, rate_hz=1000.0, state="complete")
        s.add(rec)
        s.flush()
        rows = []
        for c in range(n_chunks):
            t = (c * chunk_n + np.arange(chunk_n)) / 1000.0
            block = np.column_stack([t, 30 + np.sin(t), np.cos(t) * 1e-3, (t > 0.004) * 1.0])
            if c == 0:
                block[: len(TRICKY[:chunk_n]), 1] = TRICKY[:chunk_n]
            rows.append(block)
            s.add(
                SampleChunk(
                    recording_id=rec.id,
                    chunk_index=c,
                    t_start_s=float(t[0]),
                    t_end_s=float(t[-1]),
                    n_samples=chunk_n,
                    columns=",".join(COLUMNS),
                    data=chunk_bytes(block),
                )
            )
        ids = (sess.id, t0.id, t1.id)
    return engine, factory, ids, np.concatenate(rows)


def test_csv_is_tidy_and_reloads(db_url: str) -> None:
    engine, factory, (sid, _t0, _t1), _ = populate(db_url)
    df = pd.read_csv(io.BytesIO(b"".join(export.session_csv(factory, sid))))
    assert list(df["trial_index"]) == [0, 1]
    assert df.loc[0, "subject"] == "S 07" and df.loc[0, "protocol_version"] == 2
    assert df.loc[0, "stimulus_1_material"] == "copper"
    assert (
        df.loc[0, "stimulus_1_effusivity"] == 37100.0 and df.loc[0, "stimulus_2_effusivity"] == 500
    )
    assert df.loc[0, "correct"] == 1 and math.isnan(df.loc[1, "correct"])
    assert df.loc[0, "reaction_time_s"] == 0.5 and df.loc[0, "practice"] == 1
    assert df.loc[0, "rms_temperature_error_c"] == 0.25 and df.loc[0, "stable"] == 1
    assert df.loc[1, "state"] == "skipped"
    assert not any(str(v).startswith("{") for v in df.to_numpy().ravel())  # no JSON in cells
    tsv = b"".join(export.bids_tsv(factory, sid)).decode()
    assert "\tn/a\t" in tsv and tsv.splitlines()[0].split("\t") == list(df.columns)
    side = export.bids_sidecar(factory, sid)
    assert side["TaskName"] == "which metal"
    assert side["stimulus_2_effusivity"]["Units"] == "W s^0.5 m^-2 K^-1"
    assert set(df.columns) <= set(side)
    assert export.bids_names(factory, sid) == ("S07", "whichmetal")
    engine.dispose()


def test_samples_are_lossless_and_columnar(db_url: str) -> None:
    engine, factory, (_sid, t0, t1), data = populate(db_url, n_chunks=4, chunk_n=7)
    text = b"".join(export.trial_samples_csv(factory, t0)).decode()
    lines = text.splitlines()
    assert lines[0] == ",".join(COLUMNS) and len(lines) == 1 + 28
    parsed = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    assert np.array_equal(parsed, data)  # bit-exact (repr round-trips float64)
    assert [float(line.split(",")[1]) for line in lines[1:8]] == TRICKY
    assert math.copysign(1.0, parsed[3, 1]) == -1.0  # -0.0 kept
    cols = export.load_trial_samples(factory, t0)
    assert np.array_equal(cols["T_display_c"], data[:, 1])
    with pytest.raises(export.ExportError, match="no recorded samples"):
        export.trial_samples_csv(factory, t1)
    with pytest.raises(export.ExportError):
        export.trial_samples_csv(factory, 9999)
    with pytest.raises(export.ExportError):
        export.session_csv(factory, 9999)
    engine.dispose()


def test_json_and_zip_reload(tmp_path: object) -> None:
    engine, factory, (sid, _t0, _t1), data = populate("sqlite://")
    doc = json.loads(b"".join(export.session_json(factory, sid)))
    assert doc["format"] == "teletherm-session" and len(doc["trials"]) == 2
    assert doc["trials"][0]["response"]["answer"] == "1"
    assert "join_code" not in doc["session"]
    with zipfile.ZipFile(io.BytesIO(b"".join(archive.session_zip(factory, sid)))) as zf:
        names = zf.namelist()
        assert f"session-{sid}/trials.csv" in names and f"session-{sid}/session.json" in names
        samples = [n for n in names if "/samples/" in n]
        assert len(samples) == 1
        arr = np.loadtxt(zf.open(samples[0]), delimiter=",", skiprows=1)
        assert np.array_equal(arr, data)
    with zipfile.ZipFile(io.BytesIO(b"".join(archive.bids_zip(factory, sid)))) as zf:
        assert "dataset_description.json" in zf.namelist()
        assert "sub-S07/beh/sub-S07_task-whichmetal_beh.tsv" in zf.namelist()
    engine.dispose()


def test_sample_export_streams_in_constant_memory(tmp_path: object) -> None:
    """A 20x longer recording must not need 20x the memory: chunks are read one at a time."""
    peaks = []
    for n_chunks in (3, 60):
        engine, factory, (_sid, t0, _t1), _ = populate("sqlite://", n_chunks, 1000)
        tracemalloc.start()
        total = 0
        for part in export.trial_samples_csv(factory, t0):
            total += len(part)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        peaks.append((peak, total))
        engine.dispose()
    (small_peak, small_total), (big_peak, big_total) = peaks
    assert big_total > 15 * small_total
    assert big_peak < 3 * small_peak + 2_000_000
    assert big_peak < big_total / 3


def _add_recording(factory, trial_id: int | None, t0_s: float, n: int) -> tuple[int, np.ndarray]:  # type: ignore[no-untyped-def]
    """A complete one-chunk recording of `n` samples from `t0_s`, for the trial or free."""
    t = t0_s + np.arange(n) / 1000.0
    block = np.column_stack([t, 31 + t, t * 1e-3, np.ones(n)])
    with factory() as s, s.begin():
        rec = Recording(trial_id=trial_id, rate_hz=1000.0, state="complete", n_samples=n)
        s.add(rec)
        s.flush()
        s.add(
            SampleChunk(
                recording_id=rec.id,
                chunk_index=0,
                t_start_s=float(t[0]),
                t_end_s=float(t[-1]),
                n_samples=n,
                columns=",".join(COLUMNS),
                data=chunk_bytes(block),
            )
        )
        return rec.id, block


def test_nothing_recorded_is_hidden(db_url: str) -> None:
    """Issue 14 item 6: a second recording attached to a trial is added to its samples export,
    not put in place of the first; a free recording has its own export; both are listed."""
    engine, factory, (_sid, t0, _t1), first = populate(db_url, n_chunks=2, chunk_n=5)
    second_id, second = _add_recording(factory, t0, 1.0, 6)
    free_id, free = _add_recording(factory, None, 5.0, 4)
    ids = export.trial_samples_recordings(factory, t0)
    assert len(ids) == 2 and ids[1] == second_id  # oldest first, both named
    lines = b"".join(export.trial_samples_csv(factory, t0)).decode().splitlines()
    parsed = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    assert np.array_equal(parsed, np.vstack([first, second]))
    only = b"".join(export.trial_samples_csv(factory, t0, recording_id=second_id)).decode()
    assert len(only.splitlines()) == 1 + len(second)
    with pytest.raises(export.ExportError, match="not one of trial"):
        export.trial_samples_recordings(factory, t0, recording_id=free_id)
    text = b"".join(export.recording_samples_csv(factory, free_id)).decode()
    assert np.array_equal(
        np.array([[float(v) for v in line.split(",")] for line in text.splitlines()[1:]]), free
    )
    listed = export.list_recordings(factory)
    assert [r["id"] for r in listed][:2] == [free_id, second_id]
    assert next(r for r in listed if r["id"] == free_id)["trial_id"] is None
    assert [r["id"] for r in export.list_recordings(factory, trial_id=t0)] == ids[::-1]
    with pytest.raises(export.ExportError):
        export.recording_samples_csv(factory, 99999)
    engine.dispose()
