"""The identifier in the server: a sample-batch subscriber that publishes identification events.

The control loop publishes sample batches (STYLE principle 8: the loop publishes, everyone else
subscribes). `TelemetryIdentifier.offer` is a sample listener: it copies the four columns it needs
(`t_s`, `T_robot_c`, `phi_slave_w`, `contact`) into a bounded queue and returns at once, so the
server's event loop never waits on a fit. A worker thread feeds them to an `OnlineIdentifier` and
hands each identification event to `publish` (which the composition root points at the
runtime's event path: the experimenter's `/ws/telemetry`, the event listeners that store it with
the trial; never the subject's channel).

A hole in the samples abandons the contact in progress (no answer is sent for it) and any contact
whose touch fell in the hole: a full queue (the worker fell > `max_batches` behind) drops a batch,
and a jump in the loop's `tick` column over more than `HOLE_S` (when the runtime sends it) is
samples lost upstream. The
hole is marked on the first batch after it, so the worker abandons exactly there.

The deadline. The answer is due `deadline_wall_s` (1.2 s) after the touch reached the server, on
the server's clock, whatever the load: the worker takes all queued batches at once (one feed, at
most one intermediate check: `OnlineIdentifier.feed_batch`), and when the deadline (less
`DECIDE_MARGIN_S`) has come it decides with what it has (`decide_now`: the latest check's
estimate, or one fit on the samples fed), waking for it even when no batch comes. A check
running when the deadline comes is cut short (the identifier's `expired` is this clock: its
budget stops the fit and the check decides with what it has computed), so a fit slowed by a
loaded machine cannot hold the answer past the deadline either. `status()`
reports the backlog, the holes, the abandoned contacts, the decision latency (touch reaching the
server -> event handed to `publish`) and the CPU per contact: `/api/health` shows them under
`identification`.

Declarations. A declared object temperature is stamped with the loop's time (the newest sample
offered, `t_s`), handed to the worker in order, and applies to the contacts whose touch comes after
it (`OnlineIdentifier.set_object_temperature`), however far behind the worker is.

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
import bisect
import contextlib
import logging
import math
import queue
import threading
import time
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
#: Optional: the loop's tick number; a jump in it is samples lost before they reached the server.
TICK_COLUMN = "tick"
#: Samples lost upstream over more than this (s of the loop's time) make a hole. Shorter losses
#: (the control process drops 2-sample batches when the server falls behind) only thin the data:
#: the fit bins by time, and the touch instant is bracketed up to 0.05 s (`OnlineIdentifier`).
HOLE_S = 0.05

#: The answer is due this long after the touch reached the server, s. The identifier decides on
#: 0.95 s of samples (`DecisionRule.deadline_s`), which reach the server ~1 s after the touch, and
#: its last fit takes ~0.05-0.2 s: on a machine that keeps up the answer comes at ~1-1.15 s from
#: its own deadline; the wall-clock one only acts when the worker is late beyond that.
DEADLINE_WALL_S = 1.2
#: What a forced decision costs at most, s: after the deadline stops a check it still ends the
#: model evaluation under way (<= 2 ms of CPU, a profile's coarse grid ~20 ms), the fit's closing
#: (6 evaluations) and a classification; on a loaded core that is a few times more in wall time.
DECIDE_MARGIN_S = 0.05
#: How many recent contacts the latency and CPU figures of `status()` are taken over.
STATS_CONTACTS = 100
#: The worker takes at most this many queued batches into one feed (bounded memory and work).
MAX_COALESCE = 400


@dataclass(frozen=True, slots=True)
class _Batch:
    """One queued batch: the identifier's columns, whether a hole precedes it, when it came."""

    rows: np.ndarray
    gap_before: bool
    arrived_s: float  # time.monotonic() at offer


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
        deadline_wall_s: float = DEADLINE_WALL_S,
    ) -> None:
        """`library_source`: where `identifier`'s classifier candidates come from ("handbook"
        or "lab"), as `library_source` reports it; `deadline_wall_s`: when the answer is due
        after the touch reached the server (s, its monotonic clock)."""
        missing = [c for c in COLUMNS if c not in columns]
        if missing:
            raise ValueError(f"sample columns lack {', '.join(missing)}: cannot identify")
        self._idx = [list(columns).index(c) for c in COLUMNS]
        self._tick_idx = list(columns).index(TICK_COLUMN) if TICK_COLUMN in columns else None
        self._publish = publish
        self.identifier = identifier or OnlineIdentifier()
        self.identifier.expired = self._deadline_passed
        self._queue: queue.Queue[_Batch | None] = queue.Queue(maxsize=max_batches)
        self._thread = threading.Thread(target=self._run, name="identification", daemon=True)
        self._gap = False  # a batch was dropped: the next one queued starts after a hole
        self._last_tick: float | None = None
        self._last_row_t_s = math.nan
        self._loop_t_s = -math.inf  # the newest sample time offered: the loop's "now"
        self.contacts = ContactRecorder()
        self._model_lock = threading.Lock()
        self._pending_model: SensorModel | None = None
        self._pending_classifier: Classifier | None = None
        self._library_source = library_source
        self._declared: ObjectTemperature | None = self.identifier.object_temperature
        self._pending_declarations: list[tuple[float, ObjectTemperature | None]] = []
        self.deadline_wall_s = deadline_wall_s
        #: The last identification event published (any thread may read it; replaced whole).
        self.last_event: dict[str, Any] | None = None
        self.dropped_batches = 0
        self.holes = 0
        self.events_published = 0
        self.errors = 0
        self.decided_at_deadline = 0
        self._abandoned_before = 0  # contacts abandoned by identifiers renewed since
        #: (newest t_s, time.monotonic() at offer) of the batches of the last 10 s fed.
        self._arrivals: deque[tuple[float, float]] = deque()
        self._contact_cpu_s = 0.0
        self._latencies: deque[float] = deque(maxlen=STATS_CONTACTS)
        self._cpu: deque[float] = deque(maxlen=STATS_CONTACTS)
        self._busy_since: float | None = None
        self._due_cache: tuple[float, float] | None = None  # (first contact t_s, due, monotonic)

    def start(self) -> TelemetryIdentifier:
        self._thread.start()
        return self

    def offer(self, rows: np.ndarray) -> None:
        """Sample listener: never blocks. Call from one thread (the runtime's event loop)."""
        if rows.shape[0] == 0:
            return
        now = time.monotonic()
        cols = np.array(rows[:, self._idx], dtype=float)
        parts = [cols]
        jumps = [False]
        if self._tick_idx is not None:
            # Lost upstream: ticks missing over more than HOLE_S of the loop's time.
            ticks = np.asarray(rows[:, self._tick_idx], dtype=float)
            t = cols[:, 0]
            first_jump = (
                self._last_tick is not None
                and ticks[0] != self._last_tick + 1
                and not t[0] - self._last_row_t_s <= HOLE_S
            )
            cuts = np.flatnonzero((np.diff(ticks) != 1) & ~(np.diff(t) <= HOLE_S)) + 1
            parts = np.split(cols, cuts)
            jumps = [bool(first_jump)] + [True] * cuts.size
            self._last_tick = float(ticks[-1])
            self._last_row_t_s = float(t[-1])
        for part, jump in zip(parts, jumps, strict=True):
            if jump:
                self._gap = True
            try:
                self._queue.put_nowait(_Batch(part, self._gap, now))
            except queue.Full:
                self.dropped_batches += 1
                self._gap = True
            else:
                if self._gap:
                    self.holes += 1
                self._gap = False
        t_last = float(cols[-1, 0])
        if math.isfinite(t_last):
            self._loop_t_s = t_last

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
        """The temperature (C, +- `sd_c` K) of the objects touched from now on, as the
        identifier's prior of T0 (`OnlineIdentifier.set_object_temperature`), or None to forget
        it. "Now" is the loop's time (the newest sample offered): the contacts whose touch comes
        after it take it, however far behind the worker is. Any thread; kept across the
        identifier's renewals (a model swap). Raises ValueError for a temperature outside
        -20..80 C (`ObjectTemperature`)."""
        declared = None if temp_c is None else ObjectTemperature(float(temp_c), sd_c)
        with self._model_lock:
            self._declared = declared
            self._pending_declarations.append((self._loop_t_s, declared))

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

    def status(self) -> dict[str, Any]:
        """The worker's figures for `/api/health` (any thread; JSON-safe).

        `backlog_batches`/`backlog_s`: batches queued and how long the oldest has waited;
        `dropped_batches`: batches the full queue refused; `holes`: gaps in the samples (drops
        and tick jumps); `contacts_abandoned`: contacts given no answer (their touch, or the
        0.1 s before it, fell in a hole); `decided_at_deadline`: answers forced by the wall-clock
        deadline (a check cut short by it, or none running: the event says so too);
        `latency_s`: touch reaching the server -> event handed out, over the last contacts
        (median, p95, max); `cpu_s_per_contact`: the worker's CPU per contact (median, max);
        `errors`: batches or events that raised (logged)."""
        with self._queue.mutex:
            oldest = self._queue.queue[0] if self._queue.queue else None
            backlog = len(self._queue.queue)
        now = time.monotonic()
        busy = self._busy_since
        waited = [now - b for b in (busy, getattr(oldest, "arrived_s", None)) if b is not None]
        lat = np.array(self._latencies)
        cpu = np.array(self._cpu)

        def stat(x: np.ndarray, q: float) -> float | None:
            return round(float(np.quantile(x, q)), 4) if x.size else None

        return {
            "running": self._thread.is_alive(),
            "backlog_batches": backlog,
            "backlog_s": round(max(waited), 4) if waited else 0.0,
            "dropped_batches": self.dropped_batches,
            "holes": self.holes,
            "contacts_abandoned": self._abandoned_before + self.identifier.contacts_abandoned,
            "events_published": self.events_published,
            "decided_at_deadline": self.decided_at_deadline,
            "errors": self.errors,
            "deadline_s": self.deadline_wall_s,
            "latency_s": {
                "n": int(lat.size),
                "median": stat(lat, 0.5),
                "p95": stat(lat, 0.95),
                "max": stat(lat, 1.0),
            },
            "cpu_s_per_contact": {"median": stat(cpu, 0.5), "max": stat(cpu, 1.0)},
        }

    def _arrival_of(self, t_s: float) -> float | None:
        """When the batch holding the sample at loop time `t_s` (or the next one) was offered."""
        arrivals = self._arrivals
        k = bisect.bisect_left(arrivals, (t_s, -math.inf))
        return arrivals[k][1] if k < len(arrivals) else None

    def _deadline_passed(self) -> bool:
        """True once the answer of the contact being decided is due (the identifier's clock:
        its checks stop their work then and decide with what they have)."""
        first = self.identifier.contact_first_t_s
        if first is None:
            return False
        cached = self._due_cache
        if cached is None or cached[0] != first:  # asked per model evaluation: look up once
            arrived = self._arrival_of(first)
            if arrived is None:
                return False
            cached = self._due_cache = (first, arrived + self.deadline_wall_s - DECIDE_MARGIN_S)
        return time.monotonic() >= cached[1]

    def _due_in(self) -> float | None:
        """Seconds until the answer of the contact being decided must be forced (None: none)."""
        first = self.identifier.contact_first_t_s
        if first is None or self.identifier.hurried:
            return None  # nothing to decide, or deciding at the next samples
        arrived = self._arrival_of(first)
        if arrived is None:
            return None
        due = arrived + self.deadline_wall_s - DECIDE_MARGIN_S
        return max(due - time.monotonic(), 0.0)

    def _take(self) -> list[_Batch] | None:
        """The next batches: one (waiting at most until the deadline), then all queued behind it
        (up to `MAX_COALESCE`). None: closing."""
        try:
            first = self._queue.get(timeout=self._due_in())
        except queue.Empty:
            return []
        if first is None:
            return None
        out = [first]
        while len(out) < MAX_COALESCE:
            try:
                nxt = self._queue.get_nowait()
            except queue.Empty:
                break
            if nxt is None:
                self._queue.put(None)  # close after these (the queue has room: one was taken)
                break
            out.append(nxt)
        return out

    def _run(self) -> None:
        while True:
            taken = self._take()
            if taken is None:
                return
            self._busy_since = taken[0].arrived_s if taken else None
            cpu0 = time.thread_time()
            was_deciding = self.identifier.deciding
            events: list[dict[str, Any]] = []
            try:
                self._apply_declarations()
                for group in _runs(taken):
                    events += self._process(group)
                events += self._at_deadline()
            except Exception:  # a bug here must never take the server down
                self.errors += 1
                log.exception("identification failed on a sample batch")
            if was_deciding or events or self.identifier.deciding:
                self._contact_cpu_s += time.thread_time() - cpu0
            self._busy_since = None
            for event in events:
                self._note_decision(event)
                self.last_event = event
                try:
                    self._publish(event)
                    self.events_published += 1
                except Exception:
                    self.errors += 1
                    log.exception("publishing an identification event failed")

    def _process(self, group: list[_Batch]) -> list[dict[str, Any]]:
        """Batches without a hole between them, fed as one."""
        if group[0].gap_before:
            self.contacts.abandon()
            self.identifier.abandon()
            self._contact_cpu_s = 0.0
        for b in group:
            self._arrivals.append((float(b.rows[-1, 0]), b.arrived_s))
        horizon = self._arrivals[-1][0] - 10.0
        while self._arrivals and self._arrivals[0][0] < horizon:
            self._arrivals.popleft()
        rows = group[0].rows if len(group) == 1 else np.concatenate([b.rows for b in group])
        self.contacts.feed(rows)
        return self._identify(rows)

    def _at_deadline(self) -> list[dict[str, Any]]:
        """Decide now if the contact being decided is due (see the module's docstring)."""
        due = self._due_in()
        if due is None or due > 0:
            return []
        event = self.identifier.decide_now()
        return [] if event is None else [event]

    def _note_decision(self, event: dict[str, Any]) -> None:
        """The event's latency (its touch reaching the server -> now), its contact's CPU, and
        whether the deadline made it."""
        if event.get("decided_at_deadline"):
            self.decided_at_deadline += 1
        arrived = self._arrival_of(float(event.get("contact_t_s", math.nan)))
        if arrived is not None:
            self._latencies.append(time.monotonic() - arrived)
        self._cpu.append(self._contact_cpu_s)
        self._contact_cpu_s = 0.0

    def _apply_declarations(self) -> None:
        """Hand the declarations made since the last batch to the identifier, in order."""
        with self._model_lock:
            pending, self._pending_declarations = self._pending_declarations, []
        for stamp, declared in pending:
            self.identifier.set_object_temperature(declared, stamp)

    def _renew(self, model: SensorModel) -> None:
        old = self.identifier
        new = OnlineIdentifier(model, old.classifier, old.window, old.rule, expired=old.expired)
        for stamp, declared in old.declarations:  # the declarations ahead carry over
            new.set_object_temperature(declared, stamp)
        new.adopt_history(old)  # and the free samples: the next touch has its pre-contact
        self._abandoned_before += old.contacts_abandoned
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


def _runs(batches: list[_Batch]) -> list[list[_Batch]]:
    """Split at the holes: each run starts with the batch after a hole (or the first)."""
    runs: list[list[_Batch]] = []
    for b in batches:
        if b.gap_before or not runs:
            runs.append([b])
        else:
            runs[-1].append(b)
    return runs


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
    runtime: RuntimeLike,
    data_dir: Path | None,
    station: str = "default",
    deadline_wall_s: float = DEADLINE_WALL_S,
) -> TelemetryIdentifier:
    """Subscribe an identifier to a running runtime's samples; its events go out through
    `runtime.publish_event` on the caller's event loop; answers due `deadline_wall_s` after the
    touch reached the server (`TELETHERM_IDENT_DEADLINE_S`). Call from the event loop; `close()`
    the result at shutdown."""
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
        deadline_wall_s=deadline_wall_s,
    )
    runtime.sample_listeners.append(ident.offer)
    return ident.start()
