"""The session runner: owns the I/O around the pure protocol and trial state machines.

One `SessionRunner` per running session. It asks the protocol for the next `PlannedTrial`,
drives a `TrialMachine` with the loop's contact events, the experimenter's actions and its own
ticker, carries out the machine's effects on the `Station`, pushes prompts to the subject's
channel, and stores everything *as it happens*, each in one short transaction (REFERENCES §6:
save every trial as it ends, through one writer; here every transition and every answer):

- each trial row when it is planned, and its state/outcome/timestamps at every transition;
- each transition as an `events` row (kind "transition", monotonic ns + wall clock);
- each answer as a `responses` row in the same transaction as the transition it causes;
- experimenter actions (kind "action") and the protocol's summary at the end (kind "info").

Every path ends in a terminal state (bluesky#1012): an exception in the ticker aborts the
session (reason logged as an event) and `close()` always runs the station's teardown.
Experimenter actions: start, pause, resume, confirm, repeat, skip, abort, answer (on the
subject's behalf). Anything out of order raises `server.experiments.errors.Conflict`, a bad
value `InvalidArgument`, a failed station step `StationFailed` (the session is aborted).

Holds (server/experiments/holds.py): a safety stop or a loop that stops ticking pauses the
session at once; the stopped trial comes again; only the experimenter resumes, once the station
is fit. `Holds` decides; this runner carries the hold out in its own sequence (`_hold`).
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import logging
import secrets
import time
from collections.abc import Callable
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from server.experiments.clipping import ClipLedger
from server.experiments.errors import Conflict, InvalidArgument, StationFailed
from server.experiments.holds import Holds, safety_cause
from server.experiments.hub import SubjectChannel
from server.experiments.plan import PlannedTrial
from server.experiments.protocols import ExperimentProtocol, ProtocolStatus
from server.experiments.station import Station, StationError, StationTimeout
from server.experiments.trial import Effect, TrialMachine
from server.states import SessionState, TrialState
from server.storage.models import Block, Event, ExperimentSession, Response, Trial, utcnow

log = logging.getLogger("teletherm.experiments")
MetricsFn = Callable[[sessionmaker[Session], int], dict[str, Any]]


class SessionRunner:
    def __init__(
        self,
        factory: sessionmaker[Session],
        session_id: int,
        protocol: ExperimentProtocol,
        station: Station,
        *,
        default_coupling: str,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        tick_s: float = 0.02,
        metrics_fn: MetricsFn | None = None,
    ) -> None:
        self.factory = factory
        self.session_id = session_id
        self.protocol = protocol
        self.station = station
        self.default_coupling = default_coupling
        self.clock_ns = clock_ns
        self.tick_s = tick_s
        self.metrics_fn = metrics_fn
        self.channel = SubjectChannel()
        self.state = SessionState.CREATED
        self.machine: TrialMachine | None = None
        self.trial_id: int | None = None
        self.trial_index = 0
        self.instruction: str | None = None
        self.awaiting_confirm = False
        self.prompt_id: str | None = None
        self.error: str | None = None
        self._persisted = 0
        self._recording = False
        self._presented = False
        self._coupling: str | None = None
        self._repeat: tuple[PlannedTrial, int | None] | None = None
        self._blocks: dict[int, int] = {}  # block index -> blocks.id
        self._lock = asyncio.Lock()
        self._task: asyncio.Task[None] | None = None
        self.finished = asyncio.Event()
        #: the session's hold (`holds.current`: why it is paused for safety, None when it is not)
        self.holds = Holds(station)
        #: the trials' spans, to give a `limited` stretch to the trial it started in
        self._clips = ClipLedger()

    @property
    def hold(self) -> dict[str, Any] | None:
        """Why the session is held (a safety stop or a stalled loop), None when it is not."""
        return self.holds.current

    # -- clocks ---------------------------------------------------------------------------------
    def _wall(self, mono_ns: int) -> dt.datetime:
        return utcnow() - dt.timedelta(microseconds=(self.clock_ns() - mono_ns) / 1000)

    # -- experimenter actions -------------------------------------------------------------------
    async def start(self) -> None:
        async with self._lock:
            if self.state is not SessionState.CREATED:
                raise Conflict(f"session is {self.state.value}, not created")
            problem = self.holds.problem()
            if problem is not None:
                raise Conflict(f"{problem}; the session was not started")
            self.state = SessionState.RUNNING
            now = self.clock_ns()
            with self.factory() as db, db.begin():
                row = db.get_one(ExperimentSession, self.session_id)
                row.state = SessionState.RUNNING.value
                row.started_at = self._wall(now)
                db.add(self._event("action", "start", now))
            await self.station.prepare(self.protocol.upcoming_stimuli())
            self._task = asyncio.create_task(self._ticker(), name=f"session-{self.session_id}")
            await self._guarded(self._next_trial())

    async def pause(self) -> None:
        await self._set_live(SessionState.PAUSED, "pause", {SessionState.RUNNING})

    async def resume(self) -> None:
        """Resume a paused session; after a hold only once the station is fit again."""
        await self._set_live(SessionState.RUNNING, "resume", {SessionState.PAUSED})

    async def _set_live(self, to: SessionState, action: str, allowed: set[SessionState]) -> None:
        async with self._lock:
            if self.state not in allowed:
                raise Conflict(f"cannot {action} a session that is {self.state.value}")
            message = ""
            if action == "resume" and self.hold is not None:
                message = self.holds.release()  # a Conflict while the station is unfit
            self.state = to
            now = self.clock_ns()
            with self.factory() as db, db.begin():
                db.get_one(ExperimentSession, self.session_id).state = to.value
                db.add(self._event("action", action, now, message))

    async def confirm(self) -> None:
        """The experimenter placed the physical object the console asked for."""
        async with self._lock:
            m = self._live_machine()
            effects = m.confirm(self.clock_ns())
            self._action("confirm")
            await self._guarded(self._apply(effects))

    async def skip(self) -> None:
        async with self._lock:
            m = self._live_machine()
            self._action("skip")
            await self._guarded(self._apply(m.skip(self.clock_ns())))
            await self._guarded(self._after_trial())

    async def repeat(self) -> None:
        """Abandon the current trial and present the same plan again (before its answer)."""
        async with self._lock:
            m = self._live_machine()
            if m.answer is not None:
                raise Conflict("the trial is answered; its answer stays")
            assert self.trial_id is not None
            self._repeat = (m.plan, self.trial_id)
            self._action("repeat")
            await self._guarded(self._apply(m.abort(self.clock_ns(), "repeat", "repeated")))
            await self._guarded(self._after_trial())

    async def abort(self, reason: str = "aborted by the experimenter") -> None:
        async with self._lock:
            if self.state not in (SessionState.RUNNING, SessionState.PAUSED, SessionState.CREATED):
                raise Conflict(f"session is already {self.state.value}")
            self._action("abort", reason)
            await self._end_session(SessionState.ABORTED, reason)

    async def on_contact(self, touching: bool) -> None:
        """The loop's contact event (slave touching an object or not)."""
        async with self._lock:
            if self.machine is None or self.machine.done:
                return
            now = self.clock_ns()
            with self.factory() as db, db.begin():
                db.add(self._event("contact", "contact" if touching else "release", now))
            await self._guarded(self._apply(self.machine.contact(touching, now)))

    async def answer(
        self,
        answer: str,
        *,
        prompt_id: str | None = None,
        reaction_time_s: float | None = None,
        confidence: float | None = None,
        value: float | None = None,
        source: str = "subject",
    ) -> dict[str, Any]:
        """Book an answer: stored before anything else happens; never overwritten."""
        async with self._lock:
            m = self._live_machine()
            if source == "subject" and (prompt_id is None or prompt_id != self.prompt_id):
                raise Conflict("this prompt is no longer open")
            problem = self.holds.problem()
            if problem is not None:  # the stop's event may still be on its way: hold now
                await self._hold("safety", "station", problem)
                raise Conflict("the session is paused; this answer was not booked")
            scale = m.plan.confidence
            if confidence is not None and (
                scale is None or not scale.min <= confidence <= scale.max
            ):
                raise InvalidArgument("confidence outside the protocol's scale")
            if reaction_time_s is not None and not 0 <= reaction_time_s < 3600:
                raise InvalidArgument("reaction_time_s must be in [0, 3600)")
            now = self.clock_ns()
            effects = m.answer_given(answer, now, value)
            given = m.answer
            assert given is not None and self.trial_id is not None
            correct = self.protocol.record_response(m.plan.key, answer, given.value)
            response = Response(
                trial_id=self.trial_id,
                answer=answer,
                value=given.value,
                correct=correct,
                reaction_time_s=reaction_time_s
                if reaction_time_s is not None
                else given.reaction_time_s,
                server_reaction_time_s=given.reaction_time_s,
                confidence=confidence,
                source=source,
                mono_ns=now,
                received_at=self._wall(now),
            )
            self.prompt_id = None
            self._persist(extra=[response])
            await self._guarded(self._apply(effects))
            return {"accepted": True, "trial_index": m.plan.key}

    # -- status ---------------------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        """The console's view (experimenter-side: includes the stimulus)."""
        m = self.machine
        trial: dict[str, Any] | None = None
        if m is not None:
            trial = {
                "id": self.trial_id,
                "index": self.trial_index - 1,
                "state": m.state.value,
                "interval": m.interval,
                "n_intervals": len(m.plan.stimuli),
                "block": m.plan.block_name,
                "practice": m.plan.practice,
                "condition": m.plan.condition,
                "stimulus": m.plan.stimulus_json(),
                "correct_answer": m.plan.correct_answer,
                "answered": m.answer is not None,
                "ramp_setpoint_c": m.ramp_setpoint_c,
            }
        return {
            "session_id": self.session_id,
            "state": self.state.value,
            "protocol_status": self.protocol.status.value,
            "trials_started": self.trial_index,
            "instruction": self.instruction,
            "awaiting_confirm": self.awaiting_confirm,
            "trial": trial,
            "error": self.error,
            "hold": self.hold,
        }

    # -- the ticker -------------------------------------------------------------------------------
    async def _ticker(self) -> None:
        try:
            while self.state in (SessionState.RUNNING, SessionState.PAUSED):
                await asyncio.sleep(self.tick_s)
                async with self._lock:
                    await self._tick()
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # the session must still end in a terminal state
            log.exception("session %s failed", self.session_id)
            async with self._lock:
                self.error = f"{type(exc).__name__}: {exc}"
                await self._end_session(SessionState.ABORTED, f"error: {self.error}")

    async def tick(self) -> None:
        """One step of the ticker (tests with a fake clock call this instead of waiting)."""
        async with self._lock:
            await self._tick()

    async def _tick(self) -> None:
        if self.state not in (SessionState.RUNNING, SessionState.PAUSED):
            return
        why = self.holds.stall()
        if why is not None:
            await self._hold("stall", "loop_stalled", why)
            return
        try:
            if self.machine is not None and not self.machine.done:
                await self._apply(self.machine.tick(self.clock_ns()))
            await self._after_trial()
        except StationTimeout as exc:
            await self._hold("stall", "loop_timeout", str(exc))

    async def _guarded(self, coro: Any) -> None:
        """Run a step; a loop that does not answer holds the session (it may recover); any
        other station failure aborts it cleanly instead of hanging it."""
        try:
            await coro
        except StationTimeout as exc:
            await self._hold("stall", "loop_timeout", str(exc))
        except StationError as exc:
            self.error = str(exc)
            await self._end_session(SessionState.ABORTED, f"station: {exc}")
            raise StationFailed(f"station failed: {exc}") from exc

    async def _after_trial(self) -> None:
        m = self.machine
        if m is not None and m.done:
            await self._finish_trial(m)
        if self.machine is None and self.state is SessionState.RUNNING:
            await self._next_trial()

    # -- trials -------------------------------------------------------------------------------
    async def _next_trial(self) -> None:
        if self._repeat is not None:
            plan, repeat_of = self._repeat
            self._repeat = None
        else:
            next_plan = self.protocol.next_stimulus()
            if next_plan is None:
                if self.protocol.status is ProtocolStatus.FINISHED:
                    await self._end_session(SessionState.COMPLETE, "protocol finished")
                return
            plan, repeat_of = next_plan, None
        # this trial's objects (a staircase's new level) and the block's still to come: a
        # simulator computes their physics now, off the tick, not at the touch (cheap if known)
        await self.station.prepare([*plan.stimuli, *self.protocol.upcoming_stimuli()])
        coupling = plan.coupling or self.default_coupling
        if plan.ramp is None and coupling != self._coupling:
            try:
                await self.station.set_coupling(coupling)
            except StationError:
                self._repeat = (plan, repeat_of)  # not presented: it comes again on resume
                raise
            self._coupling = coupling
        now = self.clock_ns()
        with self.factory() as db, db.begin():
            block_id = self._block_row(db, plan, coupling, now)
            trial = Trial(
                session_id=self.session_id,
                block_id=block_id,
                index=self.trial_index,
                index_in_block=plan.index_in_block,
                practice=plan.practice,
                condition=plan.condition,
                staircase=plan.staircase,
                intensity=plan.intensity,
                stimulus={**plan.stimulus_json(), "block": plan.block_name, "key": plan.key},
                correct_answer=plan.correct_answer,
                coupling=coupling if plan.ramp is None else "display",
                stimulus_window_s=plan.stimulus_window_s,
                iti_s=plan.iti_s,
                state=TrialState.PLANNED.value,
                repeat_of_id=repeat_of,
            )
            db.add(trial)
            db.flush()
            self.trial_id = trial.id
            self._clips.trial_started(trial.id, now)
        self.trial_index += 1
        self.machine = TrialMachine(plan)
        self._persisted = 0
        self._presented = False
        if self.trial_id is not None:
            self._recording = (
                await self.station.start_recording(self.session_id, self.trial_id) is not None
            )
        await self._apply(self.machine.start(now))

    def _block_row(self, db: Session, plan: PlannedTrial, coupling: str, now: int) -> int:
        """The `blocks` row of the plan's block (created when its first trial starts)."""
        if plan.block_index in self._blocks:
            return self._blocks[plan.block_index]
        wall = self._wall(now)
        if self._blocks:  # the previous block ends where this one starts
            previous = db.get(Block, self._blocks[max(self._blocks)])
            if previous is not None and previous.ended_at is None:
                previous.ended_at = wall
        row = Block(
            session_id=self.session_id,
            index=plan.block_index,
            name=plan.block_name,
            practice=plan.practice,
            condition={"coupling": coupling if plan.ramp is None else "display"},
            started_at=wall,
        )
        db.add(row)
        db.flush()
        self._blocks[plan.block_index] = row.id
        return row.id

    async def _finish_trial(self, m: TrialMachine) -> None:
        outstanding = self.protocol.outstanding
        if outstanding is not None and outstanding.key == m.plan.key and self._repeat is None:
            self.protocol.skip(m.plan.key)  # no answer: timeout, no contact, skip
        await self._stop_recording()
        if (
            self.metrics_fn is not None
            and self.trial_id is not None
            and m.state is TrialState.COMPLETE
        ):
            try:
                metrics = await asyncio.to_thread(self.metrics_fn, self.factory, self.trial_id)
            except Exception as exc:
                log.warning("metrics of trial %s: %s", self.trial_id, exc)
                metrics = {}
            if metrics:
                with self.factory() as db, db.begin():
                    trial = db.get_one(Trial, self.trial_id)  # keeps a `limited` tally
                    trial.metrics = {**(trial.metrics or {}), **metrics}
        self._clips.trial_ended(self.clock_ns())
        self.machine = None
        self.instruction = None
        self.awaiting_confirm = False

    async def _stop_recording(self) -> None:
        if self._recording:
            self._recording = False
            await self.station.stop_recording()

    async def _apply(self, effects: list[Effect]) -> None:
        self._persist()
        m = self.machine
        for effect in effects:
            op = effect.op
            if op == "present":
                stim = effect.args["stimulus"]
                # The object's temperature, when the protocol states it, is the material
                # identifier's prior of T0 (docs/identification.md): never its material.
                await self.station.declare_object_temperature(stim.temp_c)
                if stim.type == "virtual":
                    touching = await self.station.present(stim)
                    self._presented = True
                    if touching and m is not None:
                        # The station confirmed the touch: do not wait for the loop's event.
                        await self._apply(m.contact(True, self.clock_ns()))
            elif op == "withdraw":
                if self._presented:
                    self._presented = False
                    await self.station.withdraw()
                await self.station.declare_object_temperature(None)
            elif op == "instruct":
                self.instruction = str(effect.args["text"])
                self.awaiting_confirm = bool(effect.args.get("confirm"))
            elif op == "prompt":
                assert m is not None
                self.awaiting_confirm = False
                self.prompt_id = secrets.token_urlsafe(12)
                self.channel.publish(
                    {
                        "type": "prompt",
                        "prompt_id": self.prompt_id,
                        "trial_number": self.trial_index,
                        **m.plan.subject_prompt(),
                    }
                )
            elif op == "clear_prompt":
                self.prompt_id = None
                self.channel.publish({"type": "wait", "message": "please wait"})
            elif op == "display":
                await self.station.set_display(float(effect.args["temp_c"]))
            elif op == "display_release":
                await self.station.release_display()
        if m is not None and m.state in (TrialState.INTER_TRIAL, *TERMINAL):
            await self._stop_recording()

    def _persist(self, extra: list[Any] | None = None) -> None:
        """Store the machine's new transitions (and `extra` rows) in one transaction."""
        m = self.machine
        new = [] if m is None else m.transitions[self._persisted :]
        if not new and not extra:
            return
        with self.factory() as db, db.begin():
            for row in extra or []:
                db.add(row)
            if m is not None and new and self.trial_id is not None:
                trial = db.get_one(Trial, self.trial_id)
                for tr in new:
                    wall = self._wall(tr.mono_ns)
                    db.add(
                        Event(
                            session_id=self.session_id,
                            trial_id=self.trial_id,
                            kind="transition",
                            name=tr.to_state.value,
                            mono_ns=tr.mono_ns,
                            wall_time=wall,
                            source="runner",
                            message=tr.cause,
                            data={
                                "from": tr.from_state.value,
                                "to": tr.to_state.value,
                                "interval": tr.interval,
                            },
                        )
                    )
                    if tr.from_state is TrialState.PLANNED:
                        trial.started_at = wall
                    if tr.to_state is TrialState.STIMULUS and trial.contact_at is None:
                        trial.contact_at = wall
                    if tr.to_state in TERMINAL:
                        trial.ended_at = wall
                trial.state = m.state.value
                trial.outcome = m.outcome
                self._persisted = len(m.transitions)

    def _event(self, kind: str, name: str, now: int, message: str = "") -> Event:
        trial_id = self.trial_id if self.machine is not None else None
        if trial_id is None and self.hold is not None:
            trial_id = self.hold.get("trial_id")  # events of a hold go with the trial it stopped
        return Event(
            session_id=self.session_id,
            trial_id=trial_id,
            kind=kind,
            name=name,
            mono_ns=now,
            wall_time=self._wall(now),
            source="experimenter" if kind == "action" else "runner",
            message=message,
        )

    def record_identification(self, msg: dict[str, Any]) -> None:
        """Store a material identification event (docs/identification.md) as an `info` event of
        the live trial (of the session when no trial is live); exports carry it with the trial."""
        row = self._event("info", "identification", self.clock_ns(), str(msg.get("best", "")))
        row.source = "identifier"
        row.data = _jsonable(msg)
        with self.factory() as db, db.begin():
            db.add(row)

    def record_limited(self, msg: dict[str, Any]) -> None:
        """Store a `limited` event of the loop (server.control.limiting: the supervisor clipped
        the rendering — cause, requested vs rendered, duration) with the trial it clipped (the
        one it started in: server.experiments.clipping), and tally it in that trial's metrics
        (`limited_events`, `limited_s`: the exports' columns; the report flags the trial)."""
        now = self.clock_ns()
        cause = str(msg.get("cause") or "limited")
        row = self._event("limited", cause, now, str(msg.get("message", "")))
        clip = self._clips.record(msg, now, live_trial=row.trial_id)
        row.trial_id = clip.trial_id
        row.source = "loop"
        row.data = _jsonable(msg)
        with self.factory() as db, db.begin():
            db.add(row)
            if clip.trial_id is not None and (clip.stretches or clip.seconds):
                trial = db.get_one(Trial, clip.trial_id)
                metrics = dict(trial.metrics or {})
                metrics["limited_events"] = int(metrics.get("limited_events") or 0) + clip.stretches
                metrics["limited_s"] = float(metrics.get("limited_s") or 0.0) + clip.seconds
                trial.metrics = metrics

    def _action(self, name: str, message: str = "") -> None:
        with self.factory() as db, db.begin():
            db.add(self._event("action", name, self.clock_ns(), message))

    def _live_machine(self) -> TrialMachine:
        if self.state not in (SessionState.RUNNING, SessionState.PAUSED):
            raise Conflict(f"session is {self.state.value}")
        if self.machine is None or self.machine.done:
            raise Conflict("no trial is running")
        return self.machine

    # -- holds: safety stops and a stalled loop (server/experiments/holds.py) --------------------
    async def on_safety(self, msg: dict[str, Any]) -> None:
        """A safety event of the loop (docs/api.md, telemetry events: `estop`, `safety`,
        `safety_state`, `reset`, `loop_error`, `loop_ended`): stored with the session (and the
        live or held trial) while the session is live; one that takes the drive off holds it."""
        async with self._lock:
            if self.state not in (SessionState.RUNNING, SessionState.PAUSED):
                return
            name = str(msg.get("event") or "safety")
            cause, message = safety_cause(msg)
            row = self._event("safety", name, self.clock_ns(), message)
            row.source = "loop"
            row.data = _jsonable(msg)
            with self.factory() as db, db.begin():
                db.add(row)
            if cause is None or self.holds.refine(cause, message):
                return
            await self._hold("safety", cause, message)

    async def _hold(self, kind: str, cause: str, message: str) -> None:
        """Pause at once for a safety stop (`kind` "safety") or a stalled loop ("stall")."""
        live = (SessionState.RUNNING, SessionState.PAUSED)
        if self.state not in live or self.hold is not None:
            return
        now = self.clock_ns()
        m = self.machine
        trial_id = self.trial_id if m is not None else None
        if self.holds.take(kind, cause, message, m, trial_id, now, self._wall(now).isoformat()):
            assert m is not None
            self._repeat = (m.plan, trial_id)
        self.state = SessionState.PAUSED
        self._persist()
        self.prompt_id = None
        self.instruction = None
        self.awaiting_confirm = False
        self.channel.publish({"type": "wait", "message": "please wait"})
        with self.factory() as db, db.begin():
            db.get_one(ExperimentSession, self.session_id).state = SessionState.PAUSED.value
            row = self._event("safety", "hold", now, f"session paused: {kind}: {cause}")
            row.data = _jsonable(self.hold)
            db.add(row)
        log.warning("session %s held: %s: %s %s", self.session_id, kind, cause, message)
        # The machine's own teardown effects (withdraw, clear the prompt, release the display)
        # are covered here: the station's teardown cannot be refused and never raises.
        await self.station.safe()  # withdraw, hand the display back, stop recording; no raise
        self._recording = False
        self._presented = False
        if m is not None and m.done:
            await self._finish_trial(m)

    # -- the end --------------------------------------------------------------------------------
    async def _end_session(self, to: SessionState, reason: str) -> None:
        if self.state in (SessionState.COMPLETE, SessionState.ABORTED, SessionState.INTERRUPTED):
            return
        self.state = to
        now = self.clock_ns()
        m = self.machine
        if m is not None and not m.done:
            if to is SessionState.INTERRUPTED:
                m.interrupt(now, reason)
            else:
                m.abort(now, reason)
        self._persist()
        if to is not SessionState.COMPLETE:
            self.protocol.abort()
        await self.station.safe()
        self._recording = False
        with self.factory() as db, db.begin():
            row = db.get_one(ExperimentSession, self.session_id)
            row.state = to.value
            row.ended_at = self._wall(now)
            for block_id in self._blocks.values():
                block = db.get(Block, block_id)
                if block is not None and block.ended_at is None:
                    block.ended_at = row.ended_at
            soon = self._wall(now) + dt.timedelta(minutes=10)
            expires = row.join_expires_at
            row.join_expires_at = soon if expires is None or expires > soon else expires
            db.add(self._event("info", to.value, now, reason))
            db.add(
                Event(
                    session_id=self.session_id,
                    kind="info",
                    name="summary",
                    mono_ns=now,
                    wall_time=self._wall(now),
                    data=_jsonable(self.protocol.summary()),
                )
            )
        if m is not None:
            self._clips.trial_ended(self.clock_ns())
        self.machine = None
        self.prompt_id = None
        self.instruction = None
        self.holds.current = None
        self.channel.publish({"type": "done", "message": "thank you"})
        self.finished.set()

    async def close(self) -> None:
        """Server shutdown: a live session ends as interrupted; the station goes safe."""
        task, self._task = self._task, None
        if task is not None and task is not asyncio.current_task():
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        if self.state in (SessionState.RUNNING, SessionState.PAUSED):
            await self._end_session(SessionState.INTERRUPTED, "server shutting down")


TERMINAL = (TrialState.COMPLETE, TrialState.SKIPPED, TrialState.ABORTED, TrialState.INTERRUPTED)


def _jsonable(value: Any) -> Any:
    """NaN/inf are not JSON: store them as None."""
    if isinstance(value, float):
        return value if value == value and abs(value) != float("inf") else None
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value
