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

For the station calibration (`server.api.identification`), the worker also keeps the slave samples
of the last completed contact exactly as the identifier saw them (`ContactRecorder`: ~1 s before
the touch to the release, or to `post_s` after it, whichever comes first), and a new `SensorModel`
can be swapped in from any thread (`set_model`): the worker applies it between contacts, never in
the middle of one, so every contact is identified with one model from start to end.

The station's calibration, when `<data_dir>/identification/<station>.json` exists, sets the
sensor model; otherwise the defaults apply (`estimator.SensorModel`). The lab's own object
library, when `<data_dir>/identification/library.json` exists and is usable, replaces the
handbook catalogue as the classifier's candidates (`server.identification.library`; a corrupt
file is logged and ignored); `set_classifier` swaps a new one in between contacts, like
`set_model`. The experimenter's (or the experiments runner's) declared object temperature, the
prior of T0, is kept across every such renewal. Imports: the standard library, numpy and this
package.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import queue
import threading
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from server.identification.calibration import CalibrationError, load_calibration
from server.identification.classifier import Classifier
from server.identification.estimator import SensorModel
from server.identification.library import LibraryError, classifier_for, load_library
from server.identification.online import ObjectTemperature, OnlineIdentifier

log = logging.getLogger("teletherm.identification")

#: The sample columns the identifier reads (docs/interfaces.md "Sample columns").
COLUMNS = ("t_s", "T_robot_c", "phi_slave_w", "contact")

Publish = Callable[[dict[str, Any]], None]


@dataclass(frozen=True, slots=True)
class CapturedContact:
    """The slave's samples of one completed contact (pre-contact second included).

    `seq` counts contacts since the worker started (1, 2, ...), so a client can tell two
    contacts apart. `first_contact_t_s` is the first sample with the switch closed (the touch
    itself came `SensorModel.switch_delay_s` earlier); `duration_s` runs from it to the last
    recorded contact sample; `released` is False when the finger was still touching after
    `post_s` (the recording then stops there). Times in the samples' own clock, s; face
    temperature in C; flux as the board reports it, W.

    `period_s` is the median sample interval, `touch_gap_s` the interval from the last free
    sample to the first contact sample: a loop late at the touch makes the first contact sample
    late, and the touch instant taken from it with it (the fit is sensitive to it at the ms
    level; gaps later in the contact only remove samples).
    """

    seq: int
    time_s: np.ndarray
    face_temp_c: np.ndarray
    flux_w: np.ndarray
    contact: np.ndarray
    first_contact_t_s: float
    duration_s: float
    released: bool
    period_s: float = float("nan")
    touch_gap_s: float = float("nan")


class ContactRecorder:
    """Keeps the last completed contact's samples; fed in time order by the worker thread.

    Bounded: at most `pre_s` + `post_s` of samples are kept (2.2 s: 4 400 rows at 2 kHz).
    `last` may be read from any thread (the reference swap is atomic; the arrays are never
    changed after a contact is stored).
    """

    def __init__(self, pre_s: float = 1.0, post_s: float = 1.2) -> None:
        if not (pre_s > 0 and post_s > 0):
            raise ValueError("pre_s and post_s must be positive")
        self.pre_s = pre_s
        self.post_s = post_s
        self._pre: deque[np.ndarray] = deque()  # chunks of rows (t, temp, flux)
        self._pre_rows: np.ndarray | None = None  # frozen at the touch
        self._post: list[np.ndarray] = []
        self._first_t: float | None = None
        self._holding = False  # still touching after post_s: wait for the release
        self._skipping = False  # a contact with a hole in it: wait for the release
        self._seq = 0
        self.last: CapturedContact | None = None

    @property
    def recording(self) -> bool:
        return self._first_t is not None and not self._holding

    def abandon(self) -> None:
        """A hole in the samples (dropped batch): forget the contact in progress, and the rest
        of it up to its release (it would start without its touch)."""
        self._pre.clear()
        self._post = []
        self._first_t = None
        self._pre_rows = None
        self._holding = False
        self._skipping = True

    def feed(self, rows: np.ndarray) -> None:
        """Rows of (t_s, face_temp_c, flux_w, contact), in time order."""
        rows = rows[np.all(np.isfinite(rows), axis=1)]
        if rows.shape[0] == 0:
            return
        touching = rows[:, 3] > 0.5
        edges = np.flatnonzero(np.diff(touching.astype(np.int8))) + 1
        for seg in np.split(rows, edges):
            if seg[0, 3] > 0.5:
                self._touching(seg)
            else:
                self._free(seg)

    def _free(self, seg: np.ndarray) -> None:
        self._skipping = False
        if self._first_t is not None:
            if not self._holding:
                self._store(released=True)
            self._first_t = None
            self._holding = False
            self._post = []
        self._pre.append(seg[:, :3])
        t_end = float(seg[-1, 0])
        while self._pre and float(self._pre[0][-1, 0]) < t_end - self.pre_s:
            self._pre.popleft()

    def _touching(self, seg: np.ndarray) -> None:
        if self._skipping:
            return
        if self._first_t is None:
            self._first_t = float(seg[0, 0])
            pre = np.concatenate(list(self._pre)) if self._pre else np.zeros((0, 3))
            self._pre_rows = pre[pre[:, 0] >= self._first_t - self.pre_s]
            self._pre.clear()
            self._post = []
        if self._holding:
            return
        end = self._first_t + self.post_s
        keep = seg[seg[:, 0] <= end]
        if keep.shape[0]:
            self._post.append(keep[:, :3])
        if keep.shape[0] < seg.shape[0]:
            self._store(released=False)
            self._holding = True

    def _store(self, released: bool) -> None:
        assert self._first_t is not None and self._pre_rows is not None
        post = np.concatenate(self._post) if self._post else np.zeros((0, 3))
        rows = np.concatenate((self._pre_rows, post))
        flags = np.concatenate((np.zeros(self._pre_rows.shape[0]), np.ones(post.shape[0])))
        self._seq += 1
        duration = float(post[-1, 0]) - self._first_t if post.shape[0] else 0.0
        t = rows[:, 0]
        dt = np.diff(t)
        period = float(np.median(dt)) if dt.size else float("nan")
        n_pre = self._pre_rows.shape[0]
        touch_gap = float(dt[n_pre - 1]) if 0 < n_pre < t.size else float("nan")
        self.last = CapturedContact(
            seq=self._seq,
            time_s=rows[:, 0].copy(),
            face_temp_c=rows[:, 1].copy(),
            flux_w=rows[:, 2].copy(),
            contact=flags > 0.5,
            first_contact_t_s=self._first_t,
            duration_s=duration,
            released=released,
            period_s=period,
            touch_gap_s=touch_gap,
        )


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
        library_source: str = "handbook",
    ) -> None:
        """`library_source`: where `identifier`'s classifier candidates come from ("handbook"
        or "lab"), as `library_source` reports it."""
        missing = [c for c in COLUMNS if c not in columns]
        if missing:
            raise ValueError(f"sample columns lack {', '.join(missing)}: cannot identify")
        self._idx = [list(columns).index(c) for c in COLUMNS]
        self._publish = publish
        self.identifier = identifier or OnlineIdentifier()
        self._queue: queue.Queue[np.ndarray | None] = queue.Queue(maxsize=max_batches)
        self._thread = threading.Thread(target=self._run, name="identification", daemon=True)
        self._gap = False
        self.contacts = ContactRecorder()
        self._model_lock = threading.Lock()
        self._pending_model: SensorModel | None = None
        self._pending_classifier: Classifier | None = None
        self._library_source = library_source
        self._declared: ObjectTemperature | None = self.identifier.object_temperature
        #: The last identification event published (any thread may read it; replaced whole).
        self.last_event: dict[str, Any] | None = None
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

    @property
    def model(self) -> SensorModel:
        """The model the next contact will be identified with (a pending swap included)."""
        with self._model_lock:
            return self._pending_model or self.identifier.model

    @property
    def model_pending(self) -> bool:
        """True while a `set_model` waits for the contact in progress to end."""
        with self._model_lock:
            return self._pending_model is not None

    def set_model(self, model: SensorModel) -> None:
        """Identify from the next contact on with `model` (thread-safe; applied by the worker
        between contacts, so a contact in progress keeps the model it began with)."""
        with self._model_lock:
            self._pending_model = model

    @property
    def classifier(self) -> Classifier:
        """The classifier the next contact will be classified with (a pending swap included)."""
        with self._model_lock:
            return self._pending_classifier or self.identifier.classifier

    @property
    def library_source(self) -> str:
        """Where `classifier`'s candidates come from: "handbook" or "lab"."""
        with self._model_lock:
            return self._library_source

    def set_classifier(self, classifier: Classifier, source: str) -> None:
        """Classify from the next contact on with `classifier` (its candidates from `source`,
        "handbook" or "lab"); thread-safe, applied between contacts like `set_model`."""
        with self._model_lock:
            self._pending_classifier = classifier
            self._library_source = source

    @property
    def object_temperature(self) -> ObjectTemperature | None:
        """The declared temperature of the objects touched next (None: not declared)."""
        with self._model_lock:
            return self._declared

    def declare_object_temperature(self, temp_c: float | None, sd_c: float = 0.3) -> None:
        """The temperature (C, +- `sd_c` K) of the objects touched from the next contact on, as
        the identifier's prior of T0 (`OnlineIdentifier.set_object_temperature`), or None to
        forget it. Any thread; kept across the identifier's renewals (a model swap, a gap).
        Raises ValueError for a temperature outside -20..80 C (`ObjectTemperature`)."""
        declared = None if temp_c is None else ObjectTemperature(float(temp_c), sd_c)
        with self._model_lock:
            self._declared = declared
            self.identifier.set_object_temperature(declared)

    def last_contact(self) -> CapturedContact | None:
        """The most recent completed contact's samples (any thread)."""
        return self.contacts.last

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
                self.contacts.abandon()
                self._renew(self.identifier.model)
            try:
                self.contacts.feed(batch)
                events = self._identify(batch)
            except Exception:  # a bug here must never take the server down
                self.errors += 1
                log.exception("identification failed on a sample batch")
                continue
            for event in events:
                self.last_event = event
                try:
                    self._publish(event)
                    self.events_published += 1
                except Exception:
                    self.errors += 1
                    log.exception("publishing an identification event failed")

    def _renew(self, model: SensorModel) -> None:
        new = OnlineIdentifier(
            model, self.identifier.classifier, self.identifier.window, self.identifier.rule
        )
        with self._model_lock:  # a declaration made meanwhile is not lost
            new.set_object_temperature(self._declared)
            self.identifier = new

    def _apply(self) -> None:
        """Swap the pending model and classifier in (out of contact only); each stops being
        pending unless a newer one was set meanwhile."""
        with self._model_lock:
            model, classifier = self._pending_model, self._pending_classifier
        if classifier is not None:
            # Classification only: the pre-contact noise the identifier holds stays valid.
            self.identifier.classifier = classifier  # before a renewal, which copies it
        if model is not None:
            self._renew(model)
        with self._model_lock:
            if self._pending_model is model:
                self._pending_model = None
            if self._pending_classifier is classifier:
                self._pending_classifier = None

    def _has_pending(self) -> bool:
        with self._model_lock:
            return self._pending_model is not None or self._pending_classifier is not None

    def _identify(self, batch: np.ndarray) -> list[dict[str, Any]]:
        """Feed the identifier, swapping in a pending model or classifier at the first moment
        out of contact (before the batch, or right after the release sample that ends the
        current contact)."""
        pending = self._has_pending()
        if pending and not self.identifier.in_contact:
            self._apply()
            pending = False
        touching = batch[:, 3] > 0.5
        split = batch.shape[0]
        if pending:
            free = np.flatnonzero(~touching)
            split = int(free[0]) + 1 if free.size else split
        head, tail = batch[:split], batch[split:]
        events = self.identifier.feed_batch(head[:, 0], head[:, 1], head[:, 2], touching[:split])
        if pending and not self.identifier.in_contact:
            self._apply()
        if tail.shape[0]:
            events += self.identifier.feed_batch(
                tail[:, 0], tail[:, 1], tail[:, 2], touching[split:]
            )
        return events


def lab_classifier(data_dir: Path | None) -> tuple[Classifier, str]:
    """(classifier, source): over the lab's library when its file is usable, else over the
    handbook catalogue (a corrupt file is logged, and left as it is)."""
    try:
        lab = load_library(data_dir)
    except LibraryError as exc:
        log.error("lab object library unusable, using the handbook catalogue: %s", exc)
        lab = None
    return classifier_for(lab), "lab" if lab else "handbook"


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

    classifier, source = lab_classifier(data_dir)
    ident = TelemetryIdentifier(
        runtime.columns,
        publish,
        OnlineIdentifier(station_model(data_dir, station), classifier),
        library_source=source,
    )
    runtime.sample_listeners.append(ident.offer)
    return ident.start()
