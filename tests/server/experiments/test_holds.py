"""Holds (issue 14 items 1 and 3): a safety stop or a stalled loop pauses the session at once;
the stopped trial is not scored and comes again; only the experimenter resumes, and only once
the station is fit. On a real SQLite file with a fake clock and the recording station double
of test_runner.py; the same is run end to end on a real server in
tests/server/api/test_safety_holds.py."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from server.experiments.errors import Conflict
from server.experiments.runner import SessionRunner
from server.storage.models import Event, ExperimentSession, Response, Trial
from tests.server.experiments.test_runner import MOL, VIRT, Clock, StubStation, setup

ESTOP_EVENTS = [
    {"event": "estop", "reason": "e-stop (REST)", "tick": 120, "t_s": 1.2},
    {"event": "safety", "kind": "estop", "cause": "estop", "message": "e-stop (REST)"},
    {"event": "safety_state", "state": "estop", "previous": "ok", "tick": 121},
]


Scene = tuple[Clock, StubStation, sessionmaker[Session], SessionRunner]


async def touching(tmp_path: Path) -> Scene:
    """A virtual-materials session started on a fit station, its first trial's stimulus window
    running (the subject touches)."""
    clock, station = Clock(), StubStation()
    factory, runner = setup(tmp_path, VIRT, station, clock)
    await runner.start()
    await runner.on_contact(True)
    return clock, station, factory, runner


def test_an_estop_during_the_stimulus_holds_the_session_and_repeats_the_trial(
    tmp_path: Path,
) -> None:
    async def scenario() -> None:
        clock, station, factory, runner = await touching(tmp_path)
        stopped_plan = runner.machine.plan  # type: ignore[union-attr]
        stopped_id = runner.trial_id
        station.safety = {"state": "estop", "estop": True, "faults": []}
        for msg in ESTOP_EVENTS:
            await runner.on_safety(msg)
        assert runner.state.value == "paused" and runner.machine is None
        hold = runner.snapshot()["hold"]
        assert hold["kind"] == "safety" and hold["cause"] == "estop"
        assert hold["trial_id"] == stopped_id and hold["trial_repeated"] is True
        assert runner.channel.message["type"] == "wait"  # the subject is told nothing more
        assert ("safe", None) in station.calls
        clock.advance(5.0)
        await runner.tick()
        assert runner.machine is None  # nothing goes on while held
        with pytest.raises(Conflict, match="e-stop is engaged"):
            await runner.resume()  # not before the reset
        station.safety = {"state": "ok", "estop": False, "faults": []}
        await runner.on_safety({"event": "reset", "ok": True})
        assert runner.state.value == "paused"  # a reset alone does not resume
        await runner.resume()
        await runner.tick()
        assert runner.machine is not None and runner.machine.plan == stopped_plan
        with factory() as s:
            trials = s.scalars(select(Trial).order_by(Trial.index)).all()
            assert (trials[0].state, trials[0].outcome) == ("aborted", "safety_stop")
            assert trials[1].repeat_of_id == trials[0].id
            assert s.get_one(ExperimentSession, runner.session_id).state == "running"
            safety = s.scalars(select(Event).where(Event.kind == "safety")).all()
            assert [e.name for e in safety] == ["estop", "hold", "safety", "safety_state", "reset"]
            assert all(e.trial_id == stopped_id for e in safety)
            assert not s.scalars(select(Response)).all()  # nothing scored
        await runner.close()

    asyncio.run(scenario())


def test_an_answer_after_the_stop_is_not_booked(tmp_path: Path) -> None:
    async def scenario() -> None:
        clock, station, factory, runner = await touching(tmp_path)
        clock.advance(1.0)
        await runner.tick()
        prompt = runner.prompt_id
        assert prompt is not None
        station.safety = {"state": "tripped", "estop": False, "faults": ["display_over_temp"]}
        # the trip's event is still on its way when the answer comes
        with pytest.raises(Conflict, match="paused"):
            await runner.answer("metal", prompt_id=prompt)
        assert runner.state.value == "paused" and runner.hold is not None
        with factory() as s:
            assert not s.scalars(select(Response)).all()
            assert s.scalars(select(Trial)).one().outcome == "safety_stop"
        with pytest.raises(Conflict, match="display_over_temp"):
            await runner.resume()
        await runner.close()

    asyncio.run(scenario())


def test_a_trip_in_the_inter_trial_interval_keeps_the_answer(tmp_path: Path) -> None:
    async def scenario() -> None:
        clock, _station, factory, runner = await touching(tmp_path)
        clock.advance(1.0)
        await runner.tick()
        await runner.answer("metal", prompt_id=runner.prompt_id)  # -> inter-trial interval
        await runner.on_safety({"event": "safety", "kind": "trip", "cause": "warm_dwell"})
        assert runner.state.value == "paused"
        assert runner.hold is not None and runner.hold["trial_repeated"] is False
        with factory() as s:
            trial = s.scalars(select(Trial)).one()
            assert (trial.state, trial.outcome) == ("complete", "answered")
            assert s.scalars(select(Response)).one().answer == "metal"
        await runner.close()

    asyncio.run(scenario())


def test_a_stalled_loop_holds_instead_of_aborting(tmp_path: Path) -> None:
    async def scenario() -> None:
        clock, station, factory, runner = await touching(tmp_path)
        station.timeout_on = "withdraw"  # the loop does not answer the end of the window
        clock.advance(1.0)
        await runner.tick()
        assert runner.state.value == "paused", runner.error
        assert runner.hold is not None and runner.hold["kind"] == "stall"
        assert runner.error is None
        station.timeout_on = None
        station.progress = {"state": "stalled", "reasons": ["no tick for 9.0 s"]}
        with pytest.raises(Conflict, match="stalled"):
            await runner.resume()
        station.progress = {"state": "ok", "reasons": []}
        await runner.resume()
        await runner.tick()
        assert runner.machine is not None and runner.state.value == "running"
        with factory() as s:
            first = s.scalars(select(Trial).order_by(Trial.index)).first()
            assert first is not None and first.outcome == "loop_stalled"
        await runner.close()

    asyncio.run(scenario())


def test_the_ticker_holds_when_the_loop_stops_ticking(tmp_path: Path) -> None:
    async def scenario() -> None:
        clock, station = Clock(), StubStation()
        _factory, runner = setup(tmp_path, MOL, station, clock)
        await runner.start()
        clock.advance(1.0)
        await runner.tick()  # the ramp runs
        station.progress = {"state": "stalled", "reasons": ["the loop has not ticked for 2.1 s"]}
        clock.advance(0.5)
        await runner.tick()
        assert runner.state.value == "paused"
        assert runner.hold is not None and "2.1 s" in runner.hold["message"]
        assert runner.channel.message["type"] == "wait"
        await runner.close()

    asyncio.run(scenario())


def test_start_is_refused_while_the_station_is_stopped(tmp_path: Path) -> None:
    async def scenario() -> None:
        clock, station = Clock(), StubStation()
        _factory, runner = setup(tmp_path, VIRT, station, clock)
        station.safety = {"state": "estop", "estop": True, "faults": []}
        with pytest.raises(Conflict, match="reset it first"):
            await runner.start()
        assert runner.state.value == "created"

    asyncio.run(scenario())
