"""The station's experiment service: which session runs, and the way in for its subject.

One station has one thermal display, so at most one session runs at a time. `ExperimentService`
starts a session's runner (building the protocol state machine from the stored, now locked,
protocol version), routes the loop's contact events to it, finds a session by its subject join
code, and on shutdown closes every runner (a live session ends as interrupted, the station safe).

Join codes: 8 characters from a 31-letter alphabet without look-alikes (0/O, 1/I/L): ~40 bits,
from `secrets`; valid while the session is not over and before `join_expires_at`.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import logging
import secrets
import time
from collections.abc import Callable
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from server.experiments.definitions import load_definition
from server.experiments.errors import Conflict, NotFound
from server.experiments.hub import SubjectChannel
from server.experiments.protocols import ExperimentProtocol
from server.experiments.runner import MetricsFn, SessionRunner
from server.experiments.station import Station
from server.states import SessionState
from server.storage.models import ExperimentSession, Protocol, utcnow

log = logging.getLogger("teletherm.experiments")
JOIN_ALPHABET = "23456789ABCDEFGHJKMNPQRSTUVWXYZ"
JOIN_LENGTH = 8
JOIN_TTL = dt.timedelta(hours=12)
#: The loop's events that concern safety (docs/api.md, telemetry): stored with the live session,
#: and those that take the drive off hold it (holds.py).
SAFETY_EVENTS = frozenset({"estop", "safety", "safety_state", "reset", "loop_error", "loop_ended"})


def new_join_code() -> str:
    return "".join(secrets.choice(JOIN_ALPHABET) for _ in range(JOIN_LENGTH))


def normalise_code(code: str) -> str:
    return code.strip().upper().replace("-", "").replace(" ", "")


class ExperimentService:
    def __init__(
        self,
        factory: sessionmaker[Session],
        station_factory: Callable[[], Station],
        *,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        tick_s: float = 0.02,
        metrics_fn: MetricsFn | None = None,
        default_coupling: str = "flux-temperature",
    ) -> None:
        self.factory = factory
        self.station_factory = station_factory
        self.clock_ns = clock_ns
        self.tick_s = tick_s
        self.metrics_fn = metrics_fn
        self.default_coupling = default_coupling
        self.runners: dict[int, SessionRunner] = {}
        self._contact_tasks: set[asyncio.Task[None]] = set()

    def active(self) -> SessionRunner | None:
        for runner in self.runners.values():
            if runner.state in (SessionState.RUNNING, SessionState.PAUSED):
                return runner
        return None

    def runner(self, session_id: int) -> SessionRunner:
        runner = self.runners.get(session_id)
        if runner is None:
            raise Conflict(f"session {session_id} is not running on this server")
        return runner

    async def start(self, session_id: int) -> SessionRunner:
        live = self.active()
        if live is not None and live.session_id == session_id:
            verb = "resume it" if live.state is SessionState.PAUSED else "pause or abort it"
            raise Conflict(f"session {session_id} is already {live.state.value}; {verb}")
        if live is not None:
            raise Conflict(f"session {live.session_id} is running; one at a time per station")
        with self.factory() as db, db.begin():
            row = db.get(ExperimentSession, session_id)
            if row is None:
                raise NotFound(f"no session {session_id}")
            if row.state != SessionState.CREATED.value:
                raise Conflict(f"session {session_id} is {row.state}; create a new session")
            proto = db.get_one(Protocol, row.protocol_id)
            proto.locked = True  # immutable from its first use
            definition = load_definition(proto.definition)
            seed, cb, coupling = row.seed, row.counterbalance_index, row.coupling
        protocol = ExperimentProtocol(definition, seed=seed, counterbalance_index=cb)
        runner = SessionRunner(
            self.factory,
            session_id,
            protocol,
            self.station_factory(),
            default_coupling=coupling or self.default_coupling,
            clock_ns=self.clock_ns,
            tick_s=self.tick_s,
            metrics_fn=self.metrics_fn,
        )
        self.runners[session_id] = runner
        await runner.start()
        return runner

    def channel_for_code(self, code: str) -> tuple[int, SubjectChannel | None]:
        """(session id, its channel or None when not running); NotFound when invalid."""
        code = normalise_code(code)
        if len(code) != JOIN_LENGTH or any(c not in JOIN_ALPHABET for c in code):
            raise NotFound("unknown or expired join code")
        with self.factory() as db:
            row = db.scalars(
                select(ExperimentSession).where(ExperimentSession.join_code == code)
            ).one_or_none()
            if row is None:
                raise NotFound("unknown or expired join code")
            expires = row.join_expires_at
            if expires is not None and expires < utcnow():
                raise NotFound("unknown or expired join code")
            session_id = row.id
        runner = self.runners.get(session_id)
        return session_id, None if runner is None else runner.channel

    # -- the loop's events ------------------------------------------------------------------------
    def on_runtime_event(self, msg: dict[str, Any]) -> None:
        """Runtime event listener (plain callable on the event loop): contact -> the runner;
        a material identification (server.identification) is stored with the live trial."""
        if msg.get("event") == "identification":
            live = self.active()
            if live is not None:
                live.record_identification(msg)
            return
        if msg.get("event") == "limited":  # the rendering was clipped: stored with its trial
            live = self.active()
            if live is not None:
                live.record_limited(msg)
            return
        if msg.get("event") in SAFETY_EVENTS:
            live = self.active()
            if live is not None:
                self._spawn(live.on_safety(msg))
            return
        if msg.get("event") != "contact":
            return
        runner = self.active()
        if runner is None:
            return
        self._spawn(runner.on_contact(bool(msg.get("contact"))))

    def _spawn(self, coro: Any) -> None:
        """Run a runner's handler on the event loop; handlers queue on the runner's lock (FIFO),
        so the loop's events are handled in the order they came."""
        task = asyncio.get_running_loop().create_task(coro)
        self._contact_tasks.add(task)
        task.add_done_callback(self._contact_tasks.discard)

    async def close(self) -> None:
        for runner in list(self.runners.values()):
            try:
                await runner.close()
            except Exception:
                log.exception("closing session %s", runner.session_id)
