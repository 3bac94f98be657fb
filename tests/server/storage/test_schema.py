"""The schema: Alembic head == the models, pragmas, round trips, start-up recovery."""

from __future__ import annotations

import datetime as dt
import itertools
import sys
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect, select, text
from sqlalchemy.exc import IntegrityError

from server.storage import db
from server.storage.models import (
    Base,
    Event,
    ExperimentSession,
    Protocol,
    Recording,
    Response,
    SampleChunk,
    Subject,
    Trial,
)


def test_migration_head_matches_models(db_url: str) -> None:
    engine = db.make_engine(db_url)
    db.upgrade(engine)
    with engine.connect() as connection:
        context = MigrationContext.configure(connection, opts={"compare_type": True})
        diff = compare_metadata(context, Base.metadata)
    engine.dispose()
    assert diff == [], f"models and migration head disagree: {diff}"


def test_downgrade_to_base_and_back(db_url: str) -> None:
    engine = db.make_engine(db_url)
    db.upgrade(engine)
    assert db.current_revision(engine) == db.head_revision()
    db.downgrade(engine, "base")
    assert db.current_revision(engine) is None
    assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
    db.upgrade(engine)
    assert "sample_chunks" in inspect(engine).get_table_names()
    engine.dispose()


def test_one_linear_history() -> None:
    revisions = db.history()
    assert revisions[0][1] is None
    for (rev, _down, _msg), (_next, next_down, _m) in itertools.pairwise(revisions):
        assert next_down == rev
    assert revisions[-1][0] == db.head_revision()


def test_sqlite_pragmas(tmp_path: Path) -> None:
    engine = db.make_engine(f"sqlite:///{tmp_path / 'sub' / 'x.db'}")
    with engine.connect() as c:
        assert c.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert c.execute(text("PRAGMA foreign_keys")).scalar() == 1
        assert c.execute(text("PRAGMA busy_timeout")).scalar() == db.BUSY_TIMEOUT_MS
        assert c.execute(text("PRAGMA synchronous")).scalar() == 1  # NORMAL
    engine.dispose()


def test_resolve_url(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("TELETHERM_DB", raising=False)
    assert db.resolve_url(None, tmp_path) == f"sqlite:///{tmp_path.resolve()}/teletherm.db"
    monkeypatch.setenv("TELETHERM_DB", "sqlite:///elsewhere.db")
    assert db.resolve_url(None, tmp_path) == "sqlite:///elsewhere.db"
    assert db.resolve_url("postgresql://u@h/x", tmp_path) == "postgresql://u@h/x"


def test_bad_url_is_a_clear_error() -> None:
    with pytest.raises(db.DatabaseError, match="not a database URL"):
        db.make_engine("no such thing")


def test_rows_round_trip_and_constraints(db_url: str) -> None:
    engine, factory = db.open_database(db_url)
    stamp = dt.datetime(2026, 12, 13, 5, 0, 0, 123456, tzinfo=dt.UTC)
    with db.transaction(factory) as s:
        subj = Subject(code="S01", consent=True, consent_at=stamp, info={"hand": "right"})
        proto = Protocol(name="2afc", version=1, kind="nafc", definition={"kind": "nafc"})
        s.add_all([subj, proto])
        s.flush()
        sess = ExperimentSession(subject_id=subj.id, protocol_id=proto.id, seed=2**40)
        s.add(sess)
        s.flush()
        trial = Trial(session_id=sess.id, index=0, stimulus={"a": [1.5, 2]})
        s.add(trial)
        s.flush()
        s.add(Response(trial_id=trial.id, answer="left", reaction_time_s=0.8125, mono_ns=2**62))
        s.add(
            Event(
                session_id=sess.id,
                trial_id=trial.id,
                kind="action",
                name="start",
                mono_ns=2**62 + 1,
                wall_time=stamp,
            )
        )
        rec = Recording(trial_id=trial.id, session_id=sess.id, rate_hz=1000.0)
        s.add(rec)
        s.flush()
        s.add(
            SampleChunk(
                recording_id=rec.id,
                chunk_index=0,
                t_start_s=0.0,
                t_end_s=0.1,
                n_samples=2,
                columns="t_s,T_display_c",
                data=b"\x00" * 32,
            )
        )
    with factory() as s:
        got = s.scalars(select(Subject)).one()
        assert got.consent_at == stamp and got.consent_at.tzinfo is not None
        assert got.info == {"hand": "right"}
        ev = s.scalars(select(Event)).one()
        assert ev.mono_ns == 2**62 + 1 and ev.wall_time == stamp
        assert s.scalars(select(ExperimentSession)).one().seed == 2**40
        assert s.scalars(select(SampleChunk)).one().data == b"\x00" * 32
    # one response per trial; a trial needs a real session (foreign keys are enforced)
    with pytest.raises(IntegrityError), db.transaction(factory) as s:
        s.add(Response(trial_id=trial.id, answer="right"))
    with pytest.raises(IntegrityError), db.transaction(factory) as s:
        s.add(Trial(session_id=999, index=0))
    with pytest.raises(IntegrityError), db.transaction(factory) as s:
        s.add(Protocol(name="2afc", version=1, kind="nafc", definition={}))
    engine.dispose()


def test_startup_marks_open_runs_interrupted(db_url: str) -> None:
    engine, factory = db.open_database(db_url)
    with db.transaction(factory) as s:
        subj = Subject(code="S02")
        proto = Protocol(name="p", version=1, kind="nafc", definition={})
        s.add_all([subj, proto])
        s.flush()
        sess = ExperimentSession(
            subject_id=subj.id, protocol_id=proto.id, state="running", join_code="ABC123"
        )
        s.add(sess)
        s.flush()
        s.add_all(
            [
                Trial(session_id=sess.id, index=0, state="complete", outcome="correct"),
                Trial(session_id=sess.id, index=1, state="stimulus"),
                Trial(session_id=sess.id, index=2, state="planned"),
            ]
        )
        s.add(Recording(session_id=sess.id, rate_hz=1000.0, state="recording"))
    engine.dispose()
    engine, factory = db.open_database(db_url)  # the "next start"
    with factory() as s:
        states = [t.state for t in s.scalars(select(Trial).order_by(Trial.index))]
        assert states == ["complete", "interrupted", "planned"]
        row = s.scalars(select(ExperimentSession)).one()
        assert row.state == "interrupted" and row.join_code is None and row.ended_at is not None
        assert s.scalars(select(Recording)).one().state == "interrupted"
        names = {(e.kind, e.name) for e in s.scalars(select(Event))}
        assert ("transition", "interrupted") in names
    engine.dispose()


def test_cli_upgrade_current_downgrade(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from server.commands import db as db_command

    def cli(*args: str) -> tuple[int, str, str]:
        import argparse

        parser = argparse.ArgumentParser()
        db_command.register(parser.add_subparsers())
        ns = parser.parse_args(["db", "--data-dir", str(tmp_path), *args])
        from server.commands.errors import UsageError

        try:
            rc = ns.func(ns)
        except UsageError as exc:
            rc = 2
            print(exc, file=sys.stderr)
        out = capsys.readouterr()
        return rc, out.out, out.err

    assert cli("current")[0] == 1
    assert cli("upgrade")[0] == 0
    rc, out, _ = cli("current")
    assert rc == 0 and "(head)" in out
    assert (tmp_path / "teletherm.db").exists()
    rc, _, err = cli("upgrade", "nope")
    assert rc == 2 and "nope" in err
    assert cli("downgrade", "base")[0] == 0
    assert cli("current")[0] == 1
    assert "-> 0001" in cli("history")[1]
