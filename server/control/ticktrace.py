"""The loop's per-tick trace: where each tick's time went, and why a late tick was late.

One row per tick in a preallocated float64 ring (any 2-D array the caller gives: the control
process maps a shared-memory file, server/runtime/tracefile.py, so the server reads the trace
without costing the loop anything). Per tick the loop only stores scalars into the current row:
~10 clock reads and stores, a few microseconds, no allocation that outlives the tick.

Columns (`COLUMNS`): `tick` (the scheduler's count, = the samples' `tick` unless a tick raised),
`deadline_s` (monotonic), `woke_us` (when `sleep` returned, relative to the deadline; negative
when it woke early for the spin, NaN when the tick did not sleep), `lateness_us` (start of the
tick - deadline), `missed` (deadlines skipped before this tick), `cause` (index in `CAUSES`),
`gc_us` (garbage collection inside the tick), then the tick's marks (monotonic s): `m_start`
(the spin ended), then the end of each phase in order: `commands` (the runtime's command poll),
`read` (both boards), `check` and `filter` (the supervisor, before and after the controller),
`control` (controller update, display hold), `command` (both boards), `publish` (the sample
row, the batch to the server, events, replies), `end` (the scheduler's bookkeeping and the
after-tick hooks: stats). A mark no code set this tick stays NaN (its phase then counts as 0).

The cause of a late tick (lateness >= `late_us`) is decided when it starts, from what came
before it:
- the previous tick ended after this deadline: that tick's longest phase (`commands`, `read`,
  `supervisor` = check + filter, `control`, `command`, `publish`, `after`), or `gc` when a
  collection inside it took at least half that phase;
- else the sleep returned after the deadline: `wakeup` (the OS woke the loop late: timer slack,
  another task on the CPU; what cyclictest measures);
- else `spin`: the loop woke in time but lost the CPU while spinning (preempted, or the
  hypervisor took the vCPU).
A phase named as the cause took the time; whether it computed or lost the CPU inside it the
trace cannot tell (a CPU clock per tick costs ~4 us on this VM: a syscall, no vDSO).

Since-start counts per cause are kept for late ticks and for missed deadlines (each skipped
deadline counted once, so the missed counts add up to the scheduler's `missed_deadlines`).

Pure: numpy and the standard library (`gc` for the collection callback).
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

#: The phases of a tick, in order, as named in causes and durations.
PHASES: tuple[str, ...] = (
    "commands",
    "read",
    "supervisor",
    "control",
    "command",
    "publish",
    "after",
)
#: Why a tick was late (index = the `cause` column).
CAUSES: tuple[str, ...] = ("on_time", "wakeup", "spin", *PHASES, "gc", "tick")
ON_TIME, WAKEUP, SPIN = 0, 1, 2
GC_CAUSE = CAUSES.index("gc")
TICK_CAUSE = CAUSES.index("tick")  # the previous tick overran, its phases unmarked

MARKS: tuple[str, ...] = (
    "m_start",
    "m_commands",
    "m_read",
    "m_check",
    "m_control",
    "m_filter",
    "m_command",
    "m_publish",
    "m_end",
)
COLUMNS: tuple[str, ...] = (
    "tick",
    "deadline_s",
    "woke_us",
    "lateness_us",
    "missed",
    "cause",
    "gc_us",
    *MARKS,
)
C_TICK, C_DEADLINE, C_WOKE, C_LATE, C_MISSED, C_CAUSE, C_GC = range(7)
M0 = len(COLUMNS) - len(MARKS)
(M_START, M_COMMANDS, M_READ, M_CHECK, M_CONTROL, M_FILTER, M_COMMAND, M_PUBLISH, M_END) = (
    M0 + i for i in range(len(MARKS))
)
NCOLS = len(COLUMNS)
#: Which phase each mark interval belongs to (interval j = mark j+1 - mark j).
_INTERVAL_PHASE = (
    PHASES.index("commands"),
    PHASES.index("read"),
    PHASES.index("supervisor"),  # check
    PHASES.index("control"),
    PHASES.index("supervisor"),  # filter
    PHASES.index("command"),
    PHASES.index("publish"),
    PHASES.index("after"),
)

#: A scratch row for a loop that runs without a trace (its marks go nowhere).
SCRATCH_ROW = np.full(NCOLS, math.nan)


def phase_durations_us(rows: np.ndarray) -> np.ndarray:
    """(n, len(PHASES)) durations in us from trace rows; an unset mark counts as no time."""
    marks = rows[:, M_START : M_END + 1].copy()
    for j in range(1, marks.shape[1]):  # forward-fill unset marks
        unset = np.isnan(marks[:, j])
        marks[unset, j] = marks[unset, j - 1]
    steps = np.diff(marks, axis=1) * 1e6
    out = np.zeros((rows.shape[0], len(PHASES)))
    for j, p in enumerate(_INTERVAL_PHASE):
        out[:, p] += steps[:, j]
    return np.nan_to_num(out)


class TickTrace:
    """The ring and the since-start cause counts. The scheduler calls `begin` when a tick
    starts and `end` after its hooks; the code in between sets marks in `row`."""

    def __init__(
        self,
        rate_hz: float,
        ring: np.ndarray | None = None,
        *,
        capacity: int | None = None,
        late_us: float | None = None,
        header: np.ndarray | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if ring is None:
            ring = np.full((capacity or max(1, round(rate_hz * 30.0)), NCOLS), math.nan)
        if ring.ndim != 2 or ring.shape[1] != NCOLS:
            raise ValueError(f"the ring must be (n, {NCOLS}), got {ring.shape}")
        self.ring = ring
        self.capacity = ring.shape[0]
        self.period_us = 1e6 / rate_hz
        #: A tick this late or later is *late* and gets a cause (default: a tenth of the period).
        self.late_us = self.period_us / 10.0 if late_us is None else late_us
        #: `header[0]` is set to the number of rows written after each tick (for a reader).
        self.header = header if header is not None else np.zeros(1)
        self.clock = clock
        self.n = 0
        self.row: np.ndarray = SCRATCH_ROW
        self._prev: np.ndarray | None = None
        self.late_counts = np.zeros(len(CAUSES), dtype=np.int64)
        self.missed_counts = np.zeros(len(CAUSES), dtype=np.int64)
        self._gc_t0 = 0.0
        self._gc_installed = False

    # -- the scheduler's side ----------------------------------------------------------------
    def begin(
        self,
        tick: int,
        deadline_s: float,
        woke_s: float | None,
        now_s: float,
        lateness_us: float,
        missed: int,
    ) -> None:
        row = self.ring[self.n % self.capacity]
        row.fill(math.nan)
        row[C_TICK] = tick
        row[C_DEADLINE] = deadline_s
        if woke_s is not None:
            row[C_WOKE] = (woke_s - deadline_s) * 1e6
        row[C_LATE] = lateness_us
        row[C_MISSED] = missed
        row[C_GC] = 0.0
        row[M_START] = now_s
        cause = ON_TIME
        if lateness_us >= self.late_us or missed:
            cause = self._cause(deadline_s, woke_s)
            self.late_counts[cause] += 1
            if missed:
                self.missed_counts[cause] += missed
        row[C_CAUSE] = cause
        self.row = row

    def end(self, end_s: float) -> None:
        row = self.row
        row[M_END] = end_s
        self._prev = row
        self.n += 1
        self.header[0] = self.n
        self.row = SCRATCH_ROW

    def _cause(self, deadline_s: float, woke_s: float | None) -> int:
        prev = self._prev
        if prev is not None and prev[M_END] > deadline_s:
            return self._dominant(prev)
        if woke_s is not None and woke_s > deadline_s:
            return WAKEUP
        return SPIN

    @staticmethod
    def _dominant(row: np.ndarray) -> int:
        """The longest phase of a finished tick (or `gc`, or `tick` when none was marked)."""
        durations = phase_durations_us(row[np.newaxis, :])[0]
        p = int(np.argmax(durations))
        if durations[p] <= 0.0:
            return TICK_CAUSE
        if row[C_GC] >= 0.5 * durations[p]:
            return GC_CAUSE
        return CAUSES.index(PHASES[p])

    # -- garbage collection --------------------------------------------------------------------
    def install_gc(self) -> None:
        """Time every collection into the current tick's `gc_us` (gc.callbacks)."""
        if not self._gc_installed:
            gc.callbacks.append(self._on_gc)
            self._gc_installed = True

    def uninstall_gc(self) -> None:
        if self._gc_installed:
            gc.callbacks.remove(self._on_gc)
            self._gc_installed = False

    def _on_gc(self, phase: str, _info: dict[str, Any]) -> None:
        if phase == "start":
            self._gc_t0 = self.clock()
        else:
            self.row[C_GC] += (self.clock() - self._gc_t0) * 1e6

    # -- reading -------------------------------------------------------------------------------
    def rows(self) -> np.ndarray:
        """The finished rows, oldest first (a copy)."""
        return ordered_rows(self.ring, self.n)

    def counts(self) -> dict[str, dict[str, int]]:
        """Since-start causes of late ticks and of missed deadlines (zero counts left out)."""
        return {
            "late": {CAUSES[i]: int(c) for i, c in enumerate(self.late_counts) if c},
            "missed": {CAUSES[i]: int(c) for i, c in enumerate(self.missed_counts) if c},
        }


def ordered_rows(ring: np.ndarray, written: int, last: int | None = None) -> np.ndarray:
    """The last min(written, capacity, `last`) rows of a ring, oldest first (a copy of those
    rows only)."""
    cap = ring.shape[0]
    n = min(written, cap) if last is None else min(written, cap, max(0, last))
    end = written % cap
    start = end - n
    if start >= 0:
        return ring[start:end].copy()
    return np.concatenate((ring[start:], ring[:end]))


def summarize(rows: np.ndarray, period_us: float, late_us: float) -> dict[str, Any]:
    """Health's view of trace rows: per-phase p50/p99/max (us), wake-up lateness, and the
    causes of the late ticks and missed deadlines among them."""
    if rows.shape[0] == 0:
        return {"ticks": 0}
    durations = phase_durations_us(rows)
    causes = rows[:, C_CAUSE].astype(int)
    missed = rows[:, C_MISSED]
    late = rows[:, C_LATE] >= late_us
    woke = rows[:, C_WOKE]
    woke = woke[~np.isnan(woke)]

    def pct(values: np.ndarray) -> dict[str, float]:
        if values.size == 0:
            return {"p50": math.nan, "p99": math.nan, "max": math.nan}
        p50, p99 = np.percentile(values, [50.0, 99.0])
        return {"p50": float(p50), "p99": float(p99), "max": float(values.max())}

    return {
        "ticks": int(rows.shape[0]),
        "first_tick": int(rows[0, C_TICK]),
        "last_tick": int(rows[-1, C_TICK]),
        "late_us": late_us,
        "late_ticks": int(late.sum()),
        "missed_deadlines": int(missed.sum()),
        "woke_us": pct(woke),
        "phases_us": {p: pct(durations[:, j]) for j, p in enumerate(PHASES)},
        "gc_us": pct(rows[:, C_GC]),
        "causes": {
            "late": {
                CAUSES[c]: int(n)
                for c, n in enumerate(np.bincount(causes[late], minlength=len(CAUSES)))
                if n
            },
            "missed": {
                CAUSES[c]: int(n)
                for c, n in enumerate(np.bincount(causes, weights=missed, minlength=len(CAUSES)))
                if n
            },
        },
    }


__all__ = ["CAUSES", "COLUMNS", "PHASES", "TickTrace", "ordered_rows", "summarize"]
