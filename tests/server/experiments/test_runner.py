"""The session runner on a real SQLite file, with a fake clock and a recording station double.

The station is the boundary to the control process (tested end to end in
tests/server/api/test_experiments_e2e.py); here it records what it is asked and can fail.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select

from server.experiments.definitions import load_definition
from server.experiments.errors import Conflict, InvalidArgument, StationFailed
from server.experiments.protocols import ExperimentProtocol
from server.experiments.runner import SessionRunner
from server.experiments.station import StationError, StationTimeout
from server.experiments.trial import NS
from server.storage import db
from server.storage.models import (
    Block,
    Event,
    ExperimentSession,
    Protocol,
    Response,
    Subject,
    Trial,
)

PHYS = {
    "kind": "nafc",
    "name": "phys",
    "timing": {"stimulus_window_s": 1.0, "iti_s": 1.0, "interval_gap_s": 0.0},
    "conditions": [
        {
            "name": "c",
            "target": {"type": "physical", "label": "copper block"},
            "foils": [{"type": "physical", "label": "oak block"}],
            "repetitions": 2,
        }
    ],
}
VIRT = {
    "kind": "identification",
    "name": "virt",
    "timing": {"stimulus_window_s": 1.0, "iti_s": 0.5},
    "prompt": {"question": "Which?", "confidence": {"min": 1, "max": 3}},
    "items": [
        {
            "answer": "metal",
            "stimulus": {"type": "virtual", "material": "copper"},
            "repetitions": 2,
        },
        {"answer": "wood", "stimulus": {"type": "virtual", "effusivity": 500.0}, "repetitions": 2},
    ],
}


class Clock:
    def __init__(self) -> None:
        self.ns = 10 * NS

    def __call__(self) -> int:
        return self.ns

    def advance(self, s: float) -> None:
        self.ns += round(s * NS)


class StubStation:
    """Records each call; `fail_on` refuses an op, `timeout_on` lets it time out (a stalled
    loop); `safety` and `progress` are what the supervisor and the loop's ticks report."""

    def __init__(self, fail_on: str | None = None) -> None:
        self.calls: list[tuple[str, Any]] = []
        self.fail_on = fail_on
        self.timeout_on: str | None = None
        self.safety: dict[str, Any] = {"state": "ok", "estop": False, "faults": []}
        self.progress: dict[str, Any] = {"state": "ok", "reasons": []}
        self.prepared: list[list[Any]] = []  # each `prepare` call's stimuli (not in `calls`)

    async def prepare(self, stimuli: list[Any]) -> None:
        self.prepared.append(list(stimuli))

    async def _do(self, op: str, arg: Any = None) -> None:
        self.calls.append((op, arg))
        if op == self.timeout_on:
            raise StationTimeout(f"{op}: the control loop did not answer in time")
        if op == self.fail_on:
            raise StationError(f"{op} refused")

    def safety_state(self) -> dict[str, Any]:
        return dict(self.safety)

    def loop_progress(self) -> dict[str, Any]:
        return dict(self.progress)

    async def present(self, stimulus: Any) -> None:
        await self._do("present", stimulus.name)

    async def withdraw(self) -> None:
        await self._do("withdraw")

    async def declare_object_temperature(self, temp_c: float | None) -> None:
        await self._do("declare", temp_c)

    async def set_display(self, temp_c: float) -> None:
        await self._do("display", temp_c)

    async def release_display(self) -> None:
        await self._do("release_display")

    async def set_coupling(self, coupling: str) -> None:
        await self._do("coupling", coupling)

    async def start_recording(self, session_id: int, trial_id: int) -> int | None:
        await self._do("record", trial_id)
        return None

    async def stop_recording(self) -> None:
        await self._do("stop_recording")

    async def safe(self) -> None:
        self.calls.append(("safe", None))


def setup(tmp_path: Path, definition: dict[str, Any], station: StubStation, clock: Clock):  # type: ignore[no-untyped-def]
    _engine, factory = db.open_database(f"sqlite:///{tmp_path / 't.db'}")
    with db.transaction(factory) as s:
        subj = Subject(code="S1")
        proto = Protocol(
            name=definition["name"], version=1, kind=definition["kind"], definition=definition
        )
        s.add_all([subj, proto])
        s.flush()
        row = ExperimentSession(subject_id=subj.id, protocol_id=proto.id, seed=3)
        s.add(row)
        s.flush()
        sid = row.id
    protocol = ExperimentProtocol(load_definition(definition), seed=3)
    runner = SessionRunner(
        factory, sid, protocol, station, default_coupling="flux-flux", clock_ns=clock, tick_s=3600.0
    )
    return factory, runner


async def through_intervals(runner: SessionRunner, clock: Clock, physical: bool) -> None:
    for _ in range(len(runner.machine.plan.stimuli)):  # type: ignore[union-attr]
        if physical:
            assert runner.awaiting_confirm
            await runner.confirm()
        await runner.on_contact(True)
        clock.advance(1.0)
        await runner.tick()


def test_physical_trials_answers_stored_at_once(tmp_path: Path) -> None:
    async def scenario() -> None:
        clock, station = Clock(), StubStation()
        factory, runner = setup(tmp_path, PHYS, station, clock)
        await runner.start()
        assert "block" in (runner.instruction or "") and runner.awaiting_confirm
        with pytest.raises(Conflict):
            await runner.answer("1", prompt_id="nope")  # no prompt yet
        await through_intervals(runner, clock, physical=True)
        msg = runner.channel.message
        assert msg["type"] == "prompt" and set(msg) <= {
            "type",
            "prompt_id",
            "question",
            "choices",
            "confidence",
            "trial_number",
            "version",
        }
        with pytest.raises(Conflict):
            await runner.answer("1", prompt_id="stale")
        clock.advance(0.4)
        await runner.answer("2", prompt_id=msg["prompt_id"], reaction_time_s=0.35)
        with factory() as s:  # stored before any further tick
            resp = s.scalars(select(Response)).one()
            assert resp.answer == "2" and resp.reaction_time_s == 0.35
            assert resp.server_reaction_time_s == pytest.approx(0.4)
        with pytest.raises(Conflict):
            await runner.answer("1", prompt_id=msg["prompt_id"])  # never overwritten
        clock.advance(1.0)
        await runner.tick()  # ITI over -> trial 2
        assert runner.trial_index == 2
        await through_intervals(runner, clock, physical=True)
        await runner.answer("1", source="experimenter")
        clock.advance(1.0)
        await runner.tick()
        assert runner.state.value == "complete" and runner.channel.message["type"] == "done"
        with factory() as s:
            trials = s.scalars(select(Trial).order_by(Trial.index)).all()
            assert [t.state for t in trials] == ["complete", "complete"]
            assert all(t.started_at and t.contact_at and t.ended_at for t in trials)
            assert s.get_one(ExperimentSession, runner.session_id).state == "complete"
            names = [e.name for e in s.scalars(select(Event).where(Event.kind == "action"))]
            assert names[0] == "start" and names.count("confirm") == 4
        assert ("coupling", "flux-flux") in station.calls and ("safe", None) in station.calls
        assert not any(op == "present" for op, _ in station.calls)  # physical: nothing to present
        await runner.close()

    asyncio.run(scenario())


def test_virtual_skip_repeat_pause_abort(tmp_path: Path) -> None:
    async def scenario() -> None:
        clock, station = Clock(), StubStation()
        factory, runner = setup(tmp_path, VIRT, station, clock)
        await runner.start()
        assert station.calls[-1][0] == "present"
        first_plan = runner.machine.plan  # type: ignore[union-attr]
        await runner.repeat()
        assert runner.machine.plan == first_plan and runner.trial_index == 2  # type: ignore[union-attr]
        await runner.on_contact(True)
        clock.advance(1.0)
        await runner.tick()
        with pytest.raises(InvalidArgument, match="scale"):
            await runner.answer("metal", prompt_id=runner.prompt_id, confidence=9)
        with pytest.raises(InvalidArgument, match="choices"):
            await runner.answer("plastic", prompt_id=runner.prompt_id)
        await runner.answer(
            first_plan.correct_answer or "", prompt_id=runner.prompt_id, confidence=3
        )
        with pytest.raises(Conflict):
            await runner.repeat()  # answered: the answer stays
        await runner.pause()
        clock.advance(1.0)
        await runner.tick()
        assert runner.machine is None  # paused: the next trial waits
        await runner.resume()
        await runner.tick()
        assert runner.machine is not None
        await runner.skip()  # skips trial 3, trial 4 starts
        await runner.abort("enough")
        assert runner.state.value == "aborted" and runner.channel.message["type"] == "done"
        with factory() as s:
            trials = s.scalars(select(Trial).order_by(Trial.index)).all()
            assert [(t.state, t.outcome) for t in trials] == [
                ("aborted", "repeated"),
                ("complete", "answered"),
                ("skipped", "skipped"),
                ("aborted", "aborted"),
            ]
            assert trials[1].repeat_of_id == trials[0].id
            assert s.scalars(select(Response)).one().confidence == 3
        assert ("safe", None) in station.calls
        with pytest.raises(Conflict):
            await runner.abort()

    asyncio.run(scenario())


def test_the_start_announces_the_blocks_objects_before_the_first_touch(tmp_path: Path) -> None:
    """The station gets every distinct object of the block before anything is presented, so
    the simulator computes their physics off the real-time tick (drivers/sim/prepare.py)."""

    async def scenario() -> None:
        clock, station = Clock(), StubStation()
        _factory, runner = setup(tmp_path, VIRT, station, clock)
        await runner.start()
        assert len(station.prepared) == 2  # the session's start, then the first trial's
        announced = station.prepared[0]
        # four trials of two objects: both objects, once each (the first trial's own among them)
        assert len(announced) == 2
        assert {(s.material, s.effusivity) for s in announced} == {("copper", None), (None, 500.0)}
        assert runner.machine is not None
        assert runner.machine.plan.stimuli[0] in announced
        await runner.close()

    asyncio.run(scenario())


def _limited(duration_s: float, ongoing: bool = False) -> dict[str, Any]:
    """A `limited` event as the loop sends it (server.control.limiting, SafetyEvent.as_dict)."""
    return {
        "event": "limited",
        "kind": "limited",
        "cause": "fade_out",
        "side": "master",
        "message": "master limited by fade_out",
        "values": {
            "requested": -2.0,
            "rendered": -0.4,
            "duration_s": duration_s,
            "ongoing": 1.0 if ongoing else 0.0,
        },
    }


def test_a_clipped_rendering_is_stored_and_tallied_with_its_trial(tmp_path: Path) -> None:
    async def scenario() -> None:
        clock, station = Clock(), StubStation()
        factory, runner = setup(tmp_path, VIRT, station, clock)
        await runner.start()
        first = runner.trial_id
        runner.record_limited(_limited(0.5, ongoing=True))  # reported while still going
        runner.record_limited(_limited(0.82))  # ... and at its end: one stretch
        await runner.abort("enough")
        clock.advance(0.3)
        runner.record_limited(_limited(0.1))  # ended with the withdraw: still that trial's
        clock.advance(5.0)
        runner.record_limited(_limited(0.2))  # long after: the session's, no trial's
        with factory() as s:
            rows = s.scalars(select(Event).where(Event.kind == "limited")).all()
            assert [r.trial_id for r in rows] == [first, first, first, None]
            assert all(r.name == "fade_out" and r.source == "loop" for r in rows)
            assert rows[1].data["values"]["rendered"] == -0.4
            metrics = s.get_one(Trial, first).metrics
            assert metrics["limited_events"] == 2
            assert metrics["limited_s"] == pytest.approx(0.92)

    asyncio.run(scenario())


def test_station_failure_aborts_cleanly(tmp_path: Path) -> None:
    async def scenario() -> None:
        clock, station = Clock(), StubStation(fail_on="present")
        factory, runner = setup(tmp_path, VIRT, station, clock)
        with pytest.raises(StationFailed, match="station"):
            await runner.start()
        assert runner.state.value == "aborted" and "present refused" in (runner.error or "")
        with factory() as s:
            assert s.get_one(ExperimentSession, runner.session_id).state == "aborted"
            assert s.scalars(select(Trial)).one().state == "aborted"

    asyncio.run(scenario())


def test_close_marks_live_session_interrupted(tmp_path: Path) -> None:
    async def scenario() -> None:
        clock, station = Clock(), StubStation()
        factory, runner = setup(tmp_path, VIRT, station, clock)
        await runner.start()
        await runner.close()
        with factory() as s:
            assert s.get_one(ExperimentSession, runner.session_id).state == "interrupted"
            assert s.scalars(select(Trial)).one().state == "interrupted"

    asyncio.run(scenario())


MOL = {
    "kind": "method_of_limits",
    "name": "qst",
    "adapt_s": 1.0,
    "ramp_rate_c_per_s": 1.0,
    "return_rate_c_per_s": 5.0,
    "timing": {"iti_s": 1.0},
    "design": {"blocks": [{"name": "b1"}, {"name": "b2"}]},
    "ramps": [{"direction": "cold", "repetitions": 1}],
}


def test_method_of_limits_drives_the_display_and_stores_the_stop(tmp_path: Path) -> None:
    async def scenario() -> None:
        clock, station = Clock(), StubStation()
        factory, runner = setup(tmp_path, MOL, station, clock)
        await runner.start()
        assert station.calls[-1] == ("display", 32.0)  # baseline while adapting
        assert runner.channel.message["type"] == "wait"
        clock.advance(1.0)
        await runner.tick()
        msg = runner.channel.message
        assert msg["type"] == "prompt" and [c["value"] for c in msg["choices"]] == ["stop"]
        for _ in range(3):
            clock.advance(0.5)
            await runner.tick()
        assert station.calls[-1] == ("display", pytest.approx(30.5))
        await runner.answer("stop", prompt_id=msg["prompt_id"])
        clock.advance(0.3)  # returning at 5 C/s: 30.5 -> 32 in 0.3 s
        await runner.tick()
        assert station.calls[-1] == ("display", pytest.approx(32.0))
        clock.advance(1.1)
        await runner.tick()
        assert ("release_display", None) in station.calls
        with factory() as s:
            resp = s.scalars(select(Response)).one()
            assert resp.value == pytest.approx(30.5) and resp.correct is None
            assert resp.server_reaction_time_s == pytest.approx(1.5)
        # second block: nobody stops it; the cut-off (15 C) ends the ramp after 17 s
        clock.advance(1.0)
        await runner.tick()
        clock.advance(17.0)
        await runner.tick()
        clock.advance(5.0)
        await runner.tick()
        assert runner.state.value == "complete"
        with factory() as s:
            trials = s.scalars(select(Trial).order_by(Trial.index)).all()
            assert [t.outcome for t in trials] == ["stopped", "cutoff"]
            blocks = s.scalars(select(Block).order_by(Block.index)).all()
            assert [b.name for b in blocks] == ["b1", "b2"]
            assert [t.block_id for t in trials] == [b.id for b in blocks]
            assert all(b.started_at and b.ended_at for b in blocks)

    asyncio.run(scenario())


def test_each_presented_object_declares_its_temperature_to_the_identifier(
    tmp_path: Path,
) -> None:
    definition = {
        **PHYS,
        "conditions": [
            {
                "name": "c",
                "target": {"type": "physical", "label": "copper block", "temp_c": 18.5},
                "foils": [{"type": "physical", "label": "oak block"}],  # temperature not stated
                "repetitions": 1,
            }
        ],
    }

    async def scenario() -> None:
        clock, station = Clock(), StubStation()
        _factory, runner = setup(tmp_path, definition, station, clock)
        await runner.start()
        await through_intervals(runner, clock, physical=True)
        declared = [arg for op, arg in station.calls if op == "declare"]
        # Each interval declares its object's temperature (or None: unknown) and clears it
        # at the withdraw; the copper block's 18.5 C is among them, the oak block's None too.
        assert 18.5 in declared
        assert declared.count(None) >= 2
        assert declared[-1] is None  # nothing stays declared once the objects are withdrawn
        await runner.close()

    asyncio.run(scenario())


def test_a_virtual_object_declares_its_simulated_temperature_before_the_touch(
    tmp_path: Path,
) -> None:
    async def scenario() -> None:
        clock, station = Clock(), StubStation()
        _factory, runner = setup(tmp_path, VIRT, station, clock)
        await runner.start()
        ops = [op for op, _ in station.calls]
        k = ops.index("present")
        assert station.calls[k - 1] == ("declare", 23.0)  # VirtualStimulus's default temp_c
        await runner.close()

    asyncio.run(scenario())
