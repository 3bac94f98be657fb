"""The composition root: `create_app(settings)` builds the FastAPI app and its lifespan.

Only here are the concrete parts chosen and wired (STYLE: dependency rule): the database
(migrated to head at start, runs left open by a crash marked interrupted), the control runtime
(the loop in its own process on the simulator or the boards, docs/architecture.md), the
recorder (subscribed to every sample batch), the material identifier and the routers.

Lifespan, in order: open and migrate the database; start the loop (it connects the boards and
says hello, or start-up fails with the loop's error); start the recorder. On ANY exit —
normal shutdown, Ctrl-C, an exception during start-up or while serving — the loop is stopped
first, which puts both sides in the safe state and closes the boards; if the loop could not
say it did (it died), the boards are opened from here once more and switched off. Then the
recorder is flushed (an active recording ends as interrupted) and the database closed.

To add a router, add its module to `ROUTERS` (each module has a `router`).
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib
import logging
import ssl
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI

from server import __version__
from server.api import errors as api_errors
from server.api.auth import install_log_redaction, load_or_create_token
from server.runtime.parts import LoopSpec, resolve
from server.runtime.service import Runtime
from server.settings import Settings

log = logging.getLogger("teletherm.app")

#: Router modules, in the order their routes are matched. Add one line per module.
ROUTERS: tuple[str, ...] = (
    "server.api.health",
    "server.api.control",
    "server.api.estop",
    "server.api.recording",
    "server.api.materials",
    "server.api.identification",
    "server.api.identification_objects",
    "server.api.telemetry",
    "server.api.experiments",
    "server.api.subject",
    "server.api.pages",
    "server.api.link",
)


def loop_spec(settings: Settings, **overrides: Any) -> LoopSpec:
    """The control process's spec from the settings (`overrides`: factories, for tests)."""
    limits = dict(settings.limits)
    limits.setdefault("neutral_c", settings.neutral_c)
    spec = LoopSpec(
        rate_hz=settings.rate,
        spin_us=settings.spin_us,
        spin_adapt=settings.spin_adapt,
        cpu=settings.loop_cpu,
        mlock=settings.mlock,
        realtime=settings.realtime,
        master_port=settings.master_port,
        slave_port=settings.slave_port,
        baudrate=settings.baudrate,
        seed=settings.seed,
        coupling=settings.coupling,
        neutral_c=settings.neutral_c,
        limits=limits,
    )
    if settings.role != "one-host":
        _station_spec(spec, settings)
    for key, value in overrides.items():
        setattr(spec, key, value)
    return spec


def _station_spec(spec: LoopSpec, settings: Settings) -> None:
    """One station of two (docs/remote.md): its own side's board, the peer's side fed by the
    link (server/remote/board.py). The supervisor's staleness limit for a reading that does not
    change becomes the link's watchdog (a network signal arrives every ~5 ms with jitter, not
    every tick); the local serial driver still flags its own readings stale after 50 ms."""
    import os
    import secrets

    from server.remote.board import FEED_ENV

    spec.boards_factory = f"server.remote.board:build_{settings.role}_station"
    spec.controller_factory = f"server.remote.coupling:make_{settings.role}_controller"
    spec.guard = settings.passivity_guard
    spec.limits.setdefault("stale_s", max(0.05, settings.link_watchdog_s))
    # the feed's name reaches the control process through its environment (one per station)
    os.environ.setdefault(FEED_ENV, f"{os.getpid()}-{secrets.token_hex(6)}")


def _attach_link(runtime: Runtime, settings: Settings, app: FastAPI) -> Any:
    """The station's link (server/remote/station.py), subscribed to the loop; None on one host.
    The material it reports is the identifier's latest (`app.state.identifier`, when running)."""
    if settings.role == "one-host":
        return None
    import os

    from server.remote.board import FEED_ENV
    from server.remote.station import LinkStation

    def material() -> str | None:
        identifier = app.state.identifier
        last = identifier.last_event if identifier is not None else None
        best = last.get("best") if isinstance(last, dict) else None
        return str(best) if best is not None else None

    assert settings.link_token is not None  # Settings refuses a station without one
    station = LinkStation(
        runtime,
        settings.role,
        settings.link_token.get_secret_value(),
        os.environ[FEED_ENV],
        watchdog_s=settings.link_watchdog_s,
        material=material,
    )
    runtime.sample_listeners.append(station.on_samples)
    runtime.event_listeners.append(station.on_event)
    return station


def _fallback_safe_off(spec: LoopSpec) -> None:
    """The loop died without confirming the safe state: switch the boards off from here."""
    if spec.simulated:
        return
    try:
        boards = resolve(spec.boards_factory)(spec)
    except Exception as exc:
        log.error("could not rebuild the boards to switch them off: %s", exc)
        return
    for board in boards:
        try:
            board.connect()
            board.safe_off()
        except Exception as exc:
            log.error("fallback safe_off failed on %s: %s", board, exc)
        finally:
            with contextlib.suppress(Exception):
                board.close()


def _safe_on_storage_error(
    runtime: Runtime, aloop: asyncio.AbstractEventLoop
) -> Callable[[str], None]:
    """The recorder's `on_error`: a recording that cannot be stored (disk full, read-only
    database) is a trial that cannot be analysed, so the drive goes safe through the runtime's
    own command path — an e-stop that also latches the `storage_error` fault (in /api/health's
    `safety.faults`; the event's message says why). Called from the recorder's writer thread."""
    tasks: set[asyncio.Task[Any]] = set()

    async def estop(message: str) -> None:
        try:
            await runtime.command(
                "estop", reason=f"storage_error: {message}"[:500], cause="storage_error"
            )
        except Exception as exc:
            log.error("could not e-stop on a storage error: %s", exc)

    def start(message: str) -> None:
        task = aloop.create_task(estop(message))
        tasks.add(task)
        task.add_done_callback(tasks.discard)

    def on_error(message: str) -> None:
        log.error("storage error while recording, e-stop: %s", message)
        aloop.call_soon_threadsafe(start, message)

    return on_error


def _attach_identifier(runtime: Runtime, settings: Settings) -> Any:
    """The material identifier (server.identification), subscribed to the loop's samples; its
    events go out on the experimenter's telemetry. Optional: a failure here never stops the
    server."""
    try:
        from server.identification.subscriber import attach

        return attach(runtime, settings.data_dir, settings.station, settings.ident_deadline_s)
    except Exception:
        log.exception("material identification is off")
        return None


def create_app(settings: Settings | None = None, **spec_overrides: Any) -> FastAPI:
    settings = settings or Settings()
    install_log_redaction()
    token = load_or_create_token(
        settings.data_dir, settings.token.get_secret_value() if settings.token else None
    )
    spec = loop_spec(settings, **spec_overrides)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        engine: Any = None
        recorder: Any = None
        identifier: Any = None
        link: Any = None
        dialer: asyncio.Task[None] | None = None
        runtime = Runtime(
            spec,
            runner=settings.loop_runner,
            history_s=settings.history_s,
            ws_period_s=settings.ws_batch_ms / 1000.0,
            ws_max_frames=settings.ws_queue_frames,
        )
        try:
            from server.storage.db import open_database

            engine, factory = await asyncio.to_thread(open_database, settings.database_url())
            app.state.engine = engine
            app.state.session_factory = factory
            await runtime.start()
            app.state.runtime = runtime
            from server.storage.recorder import Recorder

            link = _attach_link(runtime, settings, app)
            app.state.link = link
            recorder = Recorder(
                engine,
                runtime.columns if link is None else (*runtime.columns, link.PEER_T_COLUMN),
                spec.rate_hz,
                on_error=_safe_on_storage_error(runtime, asyncio.get_running_loop()),
            )
            if link is None:
                runtime.sample_listeners.append(recorder.offer)
            else:  # a station's recordings also say when the peer's columns were sampled
                runtime.sample_listeners.append(lambda rows: recorder.offer(link.augment(rows)))
            app.state.recorder = recorder
            identifier = _attach_identifier(runtime, settings)
            app.state.identifier = identifier
            if link is not None and settings.role == "master":
                from server.remote.client import dial_forever

                assert settings.link_token is not None and settings.slave_url is not None
                ca = settings.link_ca_file
                dialer = asyncio.create_task(
                    dial_forever(
                        link,
                        settings.slave_url,
                        settings.link_token.get_secret_value(),
                        ssl_context=ssl.create_default_context(cafile=str(ca)) if ca else None,
                    )
                )
            yield
        finally:
            app.state.runtime = None
            app.state.identifier = None
            app.state.link = None
            if link is not None:
                link.closing = True  # a stop is no link loss: no e-stop, no report
            if dialer is not None:
                dialer.cancel()
                with contextlib.suppress(BaseException):
                    await dialer
            if link is not None:
                await link.close()
            try:
                await runtime.stop()
            finally:
                if runtime.hello and runtime.bye is None:
                    await asyncio.to_thread(_fallback_safe_off, spec)
                if identifier is not None:
                    await asyncio.to_thread(identifier.close)
                if recorder is not None:
                    app.state.recorder = None
                    await asyncio.to_thread(recorder.close)
                if engine is not None:
                    engine.dispose()

    app = FastAPI(
        title="teletherm",
        version=__version__,
        summary="Operator console and experiment server for thermal teleoperation",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.token = token
    # Every part a route may ask for exists from here on, None while it is not running (the
    # lifespan fills them in): routes read them as attributes, never with getattr fallbacks.
    app.state.runtime = None
    app.state.recorder = None
    app.state.identifier = None
    app.state.link = None  # server.remote.station.LinkStation on a master or slave station
    app.state.engine = None
    app.state.session_factory = None
    app.state.experiments = None
    app.state.calibration_session = None
    api_errors.install(app)
    for name in ROUTERS:
        app.include_router(importlib.import_module(name).router)
    return app
