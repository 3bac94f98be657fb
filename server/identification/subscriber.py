"""The identifier in the server: a sample-batch subscriber that publishes identification events.

The control loop publishes sample batches (STYLE principle 8: the loop publishes, everyone else
subscribes). `TelemetryIdentifier.offer` is a sample listener: it copies the four columns it needs
(`t_s`, `T_robot_c`, `phi_slave_w`, `contact`) into a bounded queue and returns at once, so the
server's event loop never waits on a fit. A worker thread feeds them to an `OnlineIdentifier` and
hands each identification event to `publish` (which the composition root points at the
runtime's event path: the experimenter's `/ws/telemetry`, the event listeners that store it with
the trial; never the subject's channel).

A full queue (the worker fell > `max_batches` behind) drops the batch and abandons the contact in
progress, rather than identifying from a transient with a hole in it.

The station's calibration, when `<data_dir>/identification/<station>.json` exists, sets the
sensor model; otherwise the defaults apply (`estimator.SensorModel`). Imports: the standard
library, numpy and this package.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import queue
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from server.identification.calibration import CalibrationError, load_calibration
from server.identification.estimator import SensorModel
from server.identification.online import OnlineIdentifier

log = logging.getLogger("teletherm.identification")

#: The sample columns the identifier reads (docs/interfaces.md "Sample columns").
COLUMNS = ("t_s", "T_robot_c", "phi_slave_w", "contact")

Publish = Callable[[dict[str, Any]], None]


class RuntimeLike(Protocol):
    """What `attach` needs of server.runtime.service.Runtime."""

    columns: tuple[str, ...]
    sample_listeners: list[Callable[[np.ndarray], None]]

    def publish_event(self, msg: dict[str, Any]) -> None: ...


def station_model(data_dir: Path | None, station: str = "default") -> SensorModel:
    """The station's calibrated sensor model, or the defaults (logged) when it has none."""
    if data_dir is None:
        return SensorModel()
    try:
        cal = load_calibration(Path(data_dir), station)
    except CalibrationError as exc:
        log.error("identification calibration unusable, using defaults: %s", exc)
        return SensorModel()
    if cal is None:
        log.info("no identification calibration for station %r: using defaults", station)
        return SensorModel()
    return cal.model


class TelemetryIdentifier:
    """Sample listener + worker thread around one `OnlineIdentifier` (the slave channel)."""

    def __init__(
        self,
        columns: Sequence[str],
        publish: Publish,
        identifier: OnlineIdentifier | None = None,
        max_batches: int = 2000,
    ) -> None:
        missing = [c for c in COLUMNS if c not in columns]
        if missing:
            raise ValueError(f"sample columns lack {', '.join(missing)}: cannot identify")
        self._idx = [list(columns).index(c) for c in COLUMNS]
        self._publish = publish
        self.identifier = identifier or OnlineIdentifier()
        self._queue: queue.Queue[np.ndarray | None] = queue.Queue(maxsize=max_batches)
        self._thread = threading.Thread(target=self._run, name="identification", daemon=True)
        self._gap = False
        self.dropped_batches = 0
        self.events_published = 0
        self.errors = 0

    def start(self) -> TelemetryIdentifier:
        self._thread.start()
        return self

    def offer(self, rows: np.ndarray) -> None:
        """Sample listener: never blocks."""
        try:
            self._queue.put_nowait(np.array(rows[:, self._idx], dtype=float))
        except queue.Full:
            self.dropped_batches += 1
            self._gap = True

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop the worker (pending batches are still processed first, within the timeout)."""
        if not self._thread.is_alive():
            return
        with contextlib.suppress(queue.Full):
            self._queue.put(None, timeout=timeout_s)
        self._thread.join(timeout_s)

    def _run(self) -> None:
        while True:
            batch = self._queue.get()
            if batch is None:
                return
            if self._gap:
                self._gap = False
                self.identifier = OnlineIdentifier(
                    self.identifier.model,
                    self.identifier.classifier,
                    self.identifier.window,
                    self.identifier.rule,
                )
            try:
                events = self.identifier.feed_batch(
                    batch[:, 0], batch[:, 1], batch[:, 2], batch[:, 3] > 0.5
                )
            except Exception:  # a bug here must never take the server down
                self.errors += 1
                log.exception("identification failed on a sample batch")
                continue
            for event in events:
                try:
                    self._publish(event)
                    self.events_published += 1
                except Exception:
                    self.errors += 1
                    log.exception("publishing an identification event failed")


def attach(
    runtime: RuntimeLike, data_dir: Path | None, station: str = "default"
) -> TelemetryIdentifier:
    """Subscribe an identifier to a running runtime's samples; its events go out through
    `runtime.publish_event` on the caller's event loop. Call from the event loop; `close()` the
    result at shutdown."""
    aloop = asyncio.get_running_loop()
    target = runtime.publish_event

    def publish(event: dict[str, Any]) -> None:
        # RuntimeError: the event loop is closing, nobody is left to tell.
        with contextlib.suppress(RuntimeError):
            aloop.call_soon_threadsafe(target, event)

    ident = TelemetryIdentifier(
        runtime.columns, publish, OnlineIdentifier(station_model(data_dir, station))
    )
    runtime.sample_listeners.append(ident.offer)
    return ident.start()
