"""The bilateral control loop: one tick, its self-measurement and its fixed-rate scheduler.

A tick (docs/interfaces.md): read both sides -> `supervisor.check` -> `controller.update`
(-> `master_override`, the display hold, when set) -> `supervisor.filter` -> command both
sides -> publish one sample row. `ControlLoop.tick` does exactly that and nothing else; it
never waits on I/O it does not own (`Board.read` and `Board.command` never block by contract),
so the only thing that can make it late is the OS.

`run_periodic` schedules ticks on absolute deadlines `t0 + k * period_s` (no drift: a late tick
does not push the next one). It sleeps until `spin_s` before the deadline, then spins on the
monotonic clock: `time.sleep` wakes up 50-100 us late at best on this VM, the spin removes that
(REFERENCES.md section 7: p99 ~0.24 ms for sleep+spin against ~0.5 ms for a selector loop).
A tick that starts one period or more after its deadline is a *missed deadline*; the deadlines
it overran are skipped (counted as missed too), never run in a burst.

`LatencyStats` keeps lateness and compute time per tick: a sliding window (last `window_s`) and a
since-start histogram with 1 us bins, so p50/p99/max are available without storing every tick.

This module is pure: it imports only `drivers.base` and numpy (the import-linter contract), and
takes the clock and the sleep function as parameters, so tests can drive it with a fake clock.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from drivers.base import Board, ChannelReading, DriveCommand, DriveMode, Side
from server.control import ticktrace as tt
from server.control.ticktrace import TickTrace

#: Columns of a published sample, in order. The first names are the simulator's CSV columns
#: (docs/interfaces.md "Sample columns"); then what the loop adds: the command it sent (value in
#: the command's unit, A for current mode), whether any drive is on, its own timing and tick index.
BASE_COLUMNS: tuple[str, ...] = (
    "t_s",
    "T_display_c",
    "T_robot_c",
    "phi_master_w",
    "phi_slave_w",
    "i_master_a",
    "i_slave_a",
    "contact",
    "T_display_plate_c",
    "T_robot_plate_c",
    "v_master_v",
    "v_slave_v",
    "cmd_master_a",
    "cmd_slave_a",
    "drive_on",
    "lateness_us",
    "compute_us",
    "tick",
)
#: Ground truth only a simulator knows (appended when a board exposes `plant.truth()`).
TRUTH_COLUMNS: tuple[str, ...] = ("T_finger_c", "T_object_c")
#: Columns whose values are integers (stored as float64 like every column; exports write them
#: as integers): the tick index, and the contact and drive flags (0/1).
INTEGER_COLUMNS: frozenset[str] = frozenset({"tick", "contact", "drive_on"})


class Controller(Protocol):
    """What the loop and the session need of a controller (server.control.schemes; a new
    coupling or rendering mode implements this, docs/interfaces.md)."""

    @property
    def gains(self) -> Any: ...

    def update(
        self, master: ChannelReading, slave: ChannelReading
    ) -> tuple[DriveCommand, DriveCommand]: ...

    def reset(self) -> None: ...

    def set_gains(self, gains: Any = None, **loops: Any) -> None: ...

    def set_neutral(self, temp_c: float) -> None: ...


class SupervisorLike(Protocol):
    """What the loop needs of the safety supervisor (server.control.supervisor)."""

    def check(self, now_s: float, readings: Mapping[Side, ChannelReading]) -> Any: ...

    def filter(
        self,
        now_s: float,
        readings: Mapping[Side, ChannelReading],
        commands: Mapping[Side, DriveCommand],
    ) -> Mapping[Side, DriveCommand]: ...

    def estop(self, reason: str) -> Any: ...

    def trip(self, now_s: float | None, cause: Any, message: str, **values: float) -> None: ...

    def reset(self) -> bool: ...

    @property
    def state(self) -> Any: ...

    @property
    def limits(self) -> Any: ...

    def set_limits(self, limits: Any) -> None: ...


# ---------------------------------------------------------------------------------------------
# self-measurement


@dataclass(frozen=True, slots=True)
class Percentiles:
    """p50 / p99 / max of a quantity in microseconds (NaN before the first tick)."""

    p50: float
    p99: float
    max: float

    def as_dict(self) -> dict[str, float]:
        return {"p50": self.p50, "p99": self.p99, "max": self.max}


_NAN3 = Percentiles(math.nan, math.nan, math.nan)


class LatencyStats:
    """Lateness and compute time per tick, in a sliding window and since start.

    Recording a tick is O(1) and allocation-free (numpy scalar stores). The since-start
    histogram has 1 us bins below 1 ms and 100 us bins from 1 ms to 100 ms (beyond: the last
    bin; the max is kept exactly), so since-start percentiles are exact to 1 us where it
    matters. `snapshot` costs ~0.1-0.3 ms at 1 kHz with a 5 s window; the scheduler calls it
    in a tick's slack, a few times a second, never per tick.
    """

    FINE_US = 1000  # 1 us bins below this
    COARSE_US = 100  # bin width above it
    NBINS = FINE_US + (100_000 - FINE_US) // COARSE_US + 1

    def __init__(self, rate_hz: float, window_s: float = 5.0) -> None:
        self.window_n = max(1, round(rate_hz * window_s))
        self.window_s = window_s
        self._late = np.zeros(self.window_n)
        self._comp = np.zeros(self.window_n)
        self._hist_late = np.zeros(self.NBINS, dtype=np.int64)
        self._hist_comp = np.zeros(self.NBINS, dtype=np.int64)
        edges = np.arange(self.NBINS, dtype=float)
        coarse = edges >= self.FINE_US
        edges[coarse] = self.FINE_US + (edges[coarse] - self.FINE_US) * self.COARSE_US
        self._bin_us = edges  # lower edge of each bin, us
        self.n = 0
        self.max_late_us = 0.0
        self.max_comp_us = 0.0

    def _bin(self, us: float) -> int:
        if us < self.FINE_US:
            return int(us) if us > 0 else 0
        return min(self.FINE_US + int((us - self.FINE_US) // self.COARSE_US), self.NBINS - 1)

    def record(self, lateness_us: float, compute_us: float) -> None:
        i = self.n % self.window_n
        self._late[i] = lateness_us
        self._comp[i] = compute_us
        self._hist_late[self._bin(lateness_us)] += 1
        self._hist_comp[self._bin(compute_us)] += 1
        self.n += 1
        if lateness_us > self.max_late_us:
            self.max_late_us = lateness_us
        if compute_us > self.max_comp_us:
            self.max_comp_us = compute_us

    def _window(self, values: np.ndarray) -> Percentiles:
        m = min(self.n, self.window_n)
        if m == 0:
            return _NAN3
        p50, p99 = _percentiles(values[:m], (50.0, 99.0))
        return Percentiles(p50, p99, float(values[:m].max()))

    def _since_start(self, hist: np.ndarray, max_us: float) -> Percentiles:
        if self.n == 0:
            return _NAN3
        cum = np.cumsum(hist)
        i50, i99 = np.searchsorted(cum, [0.50 * self.n, 0.99 * self.n])
        return Percentiles(float(self._bin_us[i50]), float(self._bin_us[i99]), max_us)

    def snapshot(self) -> dict[str, Any]:
        """Window and since-start percentiles (us); since-start ones are bin lower edges."""
        return {
            "window_s": self.window_s,
            "lateness_us": self._window(self._late).as_dict(),
            "compute_us": self._window(self._comp).as_dict(),
            "since_start": {
                "lateness_us": self._since_start(self._hist_late, self.max_late_us).as_dict(),
                "compute_us": self._since_start(self._hist_comp, self.max_comp_us).as_dict(),
            },
        }


def _percentiles(values: np.ndarray, qs: tuple[float, ...]) -> list[float]:
    """`np.percentile(values, qs)` (linear interpolation), by `np.partition`: the same numbers
    in ~30 us instead of ~190 us for 5,000 values (it runs in a tick's slack)."""
    n = values.shape[0]
    pos = [q / 100.0 * (n - 1) for q in qs]
    idx = sorted({math.floor(p) for p in pos} | {math.ceil(p) for p in pos})
    part = np.partition(values, idx)
    out = []
    for p in pos:
        lo, hi = math.floor(p), math.ceil(p)
        a, b = float(part[lo]), float(part[hi])
        out.append(a + (b - a) * (p - lo))
    return out


class SpinWindow:
    """How long the scheduler spins before each deadline, chosen from how late `sleep` returns.

    The scheduler sleeps until `s` before the deadline and spins the rest; a sleep that returns
    more than `s` late makes the tick late. `observe` is fed each sleep's oversleep (when it
    returned, minus when it was asked to; a store into a preallocated ring), and `update`
    (in a tick's slack, once a second) sets `s` to the `quantile` of the last `window_s` of
    oversleeps plus `margin_s`, within [`min_s`, `max_s`]: a spin as long as the machine's
    wake-up jitter needs, no longer (spinning is CPU taken from everything else on that core;
    on this VM at SCHED_FIFO sleep returns ~15 us late at p50, ~35 us at p99). With
    `adapt=False` it stays at `max_s`.
    """

    def __init__(
        self,
        max_s: float,
        rate_hz: float,
        *,
        adapt: bool = True,
        window_s: float = 5.0,
        quantile: float = 99.9,
        margin_s: float = 10e-6,
        min_s: float = 20e-6,
    ) -> None:
        self.max_s = max_s
        self.s = max_s
        self.adapt = adapt and max_s > 0
        self.quantile = quantile
        self.margin_s = margin_s
        self.min_s = min(min_s, max_s)
        self._over = np.zeros(max(100, round(window_s * rate_hz)))
        self.n = 0

    def observe(self, oversleep_s: float) -> None:
        self._over[self.n % self._over.shape[0]] = oversleep_s
        self.n += 1

    def update(self) -> float:
        """Re-choose `s` from the window (once it is full); the spin in force, s."""
        if self.adapt and self.n >= self._over.shape[0]:
            (q,) = _percentiles(self._over, (self.quantile,))
            self.s = min(self.max_s, max(self.min_s, q + self.margin_s))
        return self.s

    def snapshot(self) -> dict[str, Any]:
        m = min(self.n, self._over.shape[0])
        p50, p99, p999 = _percentiles(self._over[:m], (50.0, 99.0, 99.9)) if m else (math.nan,) * 3
        return {
            "spin_us": self.s * 1e6,
            "adaptive": self.adapt,
            "max_us": self.max_s * 1e6,
            "oversleep_us": {"p50": p50 * 1e6, "p99": p99 * 1e6, "p99.9": p999 * 1e6},
        }


# ---------------------------------------------------------------------------------------------
# one tick


class OverrunWatch:
    """The persistence rule for missed deadlines: a loop that can no longer keep its rate trips.

    One slow tick (a GC pause, a page fault) skips some deadlines and is only counted. A loop
    whose ticks are late again and again has lost its rate: its commands act on old readings and
    the supervisor's own time-based checks sample too seldom. `update` is fed every tick's
    lateness; it returns True while, over the deadlines of the last `window_s`, more than
    `max_missed_fraction` were missed (no tick started within one period) *and* at least
    `min_late_ticks` ticks were late — the second condition keeps one long stall (a single late
    tick, however long) a counted event, not a fault. Defaults: 1 s window, half the deadlines
    missed, 20 late ticks (at 1 kHz, every tick 2 ms late trips in under 1 s; one 200 ms tick
    misses 200 of ~1200 deadlines and does not).
    """

    def __init__(
        self,
        rate_hz: float,
        window_s: float = 1.0,
        max_missed_fraction: float = 0.5,
        min_late_ticks: int = 20,
    ) -> None:
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
        self.period_us = 1e6 / rate_hz
        self.window_deadlines = max(1, round(window_s * rate_hz))
        self.max_missed_fraction = max_missed_fraction
        self.min_late_ticks = min_late_ticks
        self._ticks: deque[int] = deque()  # missed deadlines before each tick in the window
        self._deadlines = 0  # deadlines the window covers (1 + missed per tick)
        self._missed = 0
        self._late = 0  # ticks in the window with missed > 0

    @property
    def missed_fraction(self) -> float:
        return self._missed / self._deadlines if self._deadlines else 0.0

    @property
    def late_ticks(self) -> int:
        return self._late

    def update(self, lateness_us: float) -> bool:
        """Record one tick started `lateness_us` after its deadline; True if the rule holds."""
        missed = int(lateness_us // self.period_us) if lateness_us >= self.period_us else 0
        self._ticks.append(missed)
        self._deadlines += 1 + missed
        self._missed += missed
        self._late += missed > 0
        while self._deadlines - (1 + self._ticks[0]) >= self.window_deadlines:
            old = self._ticks.popleft()
            self._deadlines -= 1 + old
            self._missed -= old
            self._late -= old > 0
        return (
            self._late >= self.min_late_ticks
            and self._missed > self.max_missed_fraction * self._deadlines
        )


def _value(cmd: DriveCommand | None) -> float:
    return 0.0 if cmd is None or cmd.mode is DriveMode.OFF else cmd.value


class ControlLoop:
    """Boards + controller + supervisor, ticked by a scheduler. Owns nothing else.

    `boards` may be one two-sided board (SimBoard, a two-channel SerialBoard or a Rig) or two
    one-sided boards; each side is routed to the board that reported it at the first read.
    `controller` and `supervisor` may be replaced between ticks (the runtime does it on a
    coupling change); the loop reads them afresh every tick.
    """

    def __init__(
        self,
        boards: Sequence[Board],
        controller: Controller,
        supervisor: SupervisorLike,
        truth: Callable[[], tuple[float, float]] | None = None,
        rate_hz: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.boards = tuple(boards)
        self.controller = controller
        self.supervisor = supervisor
        self.truth = truth
        #: When set, replaces the controller's master command (server.control.hold.DisplayHold:
        #: the display held at a commanded temperature); the supervisor still filters it.
        self.master_override: Callable[[ChannelReading], DriveCommand] | None = None
        self.columns = BASE_COLUMNS + (TRUTH_COLUMNS if truth is not None else ())
        self._route: dict[Side, Board] = {}
        for board in self.boards:
            for side in board.info.sides:
                self._route.setdefault(side, board)
        missing = {Side.MASTER, Side.SLAVE} - set(self._route)
        if missing:
            raise ValueError(f"no board carries the side(s) {sorted(missing)}")
        self.last_commands: dict[Side, DriveCommand] = {
            Side.MASTER: DriveCommand.off(),
            Side.SLAVE: DriveCommand.off(),
        }
        self.last_readings: Mapping[Side, ChannelReading] = {}
        self.ticks = 0
        #: The persistent-overrun rule, when the loop knows its rate (`rate_hz`).
        self.overrun = OverrunWatch(rate_hz) if rate_hz is not None else None
        #: The per-tick trace whose current row the tick marks (server.control.ticktrace),
        #: and the clock of those marks (the scheduler's).
        self.trace: TickTrace | None = None
        self.clock = clock

    def read(self, now_s: float) -> Mapping[Side, ChannelReading]:
        if len(self.boards) == 1:  # one two-sided board: its mapping as it is
            return self.boards[0].read(now_s)
        readings: dict[Side, ChannelReading] = {}
        for board in self.boards:
            readings.update(board.read(now_s))
        return readings

    def tick(self, now_s: float, t_s: float, lateness_us: float) -> list[float]:
        """Run one tick at monotonic time `now_s`; return the sample row (without compute_us).

        `t_s` is the sample time published (seconds since the loop started). The row's
        `compute_us` slot is left 0 for the scheduler to fill once the tick has ended.
        """
        marks = self.trace.row if self.trace is not None else tt.SCRATCH_ROW
        clock = self.clock
        readings = self.read(now_s)
        marks[tt.M_READ] = clock()
        sup = self.supervisor
        sup.check(now_s, readings)
        if self.overrun is not None and self.overrun.update(lateness_us):
            self._trip_overrun(now_s, lateness_us)
        marks[tt.M_CHECK] = clock()
        master = readings[Side.MASTER]
        slave = readings[Side.SLAVE]
        cmd_m, cmd_s = self.controller.update(master, slave)
        if self.master_override is not None:
            cmd_m = self.master_override(master)
        marks[tt.M_CONTROL] = clock()
        safe = sup.filter(now_s, readings, {Side.MASTER: cmd_m, Side.SLAVE: cmd_s})
        marks[tt.M_FILTER] = clock()
        self.command(safe)
        marks[tt.M_COMMAND] = clock()
        self.last_readings = readings
        self.ticks += 1
        out_m = safe.get(Side.MASTER)
        out_s = safe.get(Side.SLAVE)
        u_m = _value(out_m)
        u_s = _value(out_s)
        row = [
            t_s,
            master.face_temp_c,
            slave.face_temp_c,
            master.flux_w,
            slave.flux_w,
            master.current_a,
            slave.current_a,
            1.0 if slave.contact else 0.0,
            master.plate_temp_c,
            slave.plate_temp_c,
            master.voltage_v,
            slave.voltage_v,
            u_m,
            u_s,
            1.0 if (u_m != 0.0 or u_s != 0.0) else 0.0,
            lateness_us,
            0.0,
            float(self.ticks),
        ]
        if self.truth is not None:
            row.extend(self.truth())
        return row

    def _trip_overrun(self, now_s: float, lateness_us: float) -> None:
        """Latch `loop_overrun` through the supervisor's trip path (after `check`, so the cause
        stays active, and a reset refused, while the rule holds; before `filter`, so this
        tick's commands are already the safe ones)."""
        watch = self.overrun
        assert watch is not None
        message = (
            f"loop overrun: {watch.missed_fraction:.0%} of the deadlines of the last "
            f"{watch.window_deadlines} missed ({watch.late_ticks} late ticks)"
        )
        self.supervisor.trip(
            now_s,
            "loop_overrun",
            message,
            missed_fraction=watch.missed_fraction,
            late_ticks=float(watch.late_ticks),
            window_deadlines=float(watch.window_deadlines),
            lateness_us=lateness_us,
        )

    def command(self, commands: Mapping[Side, DriveCommand]) -> None:
        """Send each side's command to the board carrying it (one call per board)."""
        if len(self.boards) == 1:  # one two-sided board: no routing
            self.boards[0].command(commands)
            self.last_commands.update(commands)
            return
        per_board: dict[int, dict[Side, DriveCommand]] = {}
        for side, cmd in commands.items():
            board = self._route.get(side)
            if board is not None:
                per_board.setdefault(id(board), {})[side] = cmd
                self.last_commands[side] = cmd
        for board in self.boards:
            cmds = per_board.get(id(board))
            if cmds:
                board.command(cmds)

    def safe_off(self) -> None:
        """Drive off on every board. Never raises (called from `finally`)."""
        for board in self.boards:
            with contextlib.suppress(Exception):
                board.safe_off()
        self.last_commands = {Side.MASTER: DriveCommand.off(), Side.SLAVE: DriveCommand.off()}


# ---------------------------------------------------------------------------------------------
# the scheduler


@dataclass(slots=True)
class SchedulerCounters:
    """What the scheduler counts since start."""

    ticks: int = 0
    missed_deadlines: int = 0  # deadlines with no tick started within one period
    overruns: int = 0  # ticks that ended after the next deadline


def run_periodic(
    rate_hz: float,
    tick: Callable[[int, float, float, float], float | None],
    should_stop: Callable[[], bool],
    *,
    spin_s: float = 200e-6,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    stats: LatencyStats | None = None,
    counters: SchedulerCounters | None = None,
    after_tick: Iterable[Callable[[float], None]] = (),
    max_ticks: int | None = None,
    t0: float | None = None,
    trace: TickTrace | None = None,
    spin: SpinWindow | None = None,
) -> SchedulerCounters:
    """Call `tick(k, deadline_s, now_s, lateness_us)` on absolute deadlines until `should_stop()`.

    `tick` returns its compute time in us, or None to let the scheduler measure it. Each of
    `after_tick(slack_s)` runs after the tick with the time left before the next deadline (for
    bookkeeping that must not eat into the next tick: stats snapshots, publishing). Returns the
    counters. `t0` (monotonic s) is the loop's zero; deadlines are `t0 + k / rate_hz`, k >= 1.
    With a `trace`, every tick gets a row (server.control.ticktrace): when the sleep returned,
    its lateness and its cause, the phases' marks; the row is finished after the hooks.
    With a `spin` window, its `s` replaces `spin_s` and every sleep's oversleep is fed to it.
    """
    if not (rate_hz > 0 and math.isfinite(rate_hz)):
        raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
    period_s = 1.0 / rate_hz
    counters = counters if counters is not None else SchedulerCounters()
    hooks = tuple(after_tick)
    start = clock() if t0 is None else t0
    k = 0
    while not should_stop():
        if max_ticks is not None and counters.ticks >= max_ticks:
            break
        k += 1
        deadline = start + k * period_s
        remaining = deadline - clock()
        woke: float | None = None
        if spin is not None:
            spin_s = spin.s
        if remaining > spin_s:
            sleep(remaining - spin_s)
            woke = clock()
            if spin is not None:
                spin.observe(woke - (deadline - spin_s))
        now = clock()
        while now < deadline:
            now = clock()
        lateness_s = now - deadline
        skipped = 0
        if lateness_s >= period_s:
            skipped = int(lateness_s // period_s)
            counters.missed_deadlines += skipped
            k += skipped  # the overrun deadlines are skipped, not run in a burst
        lateness_us = lateness_s * 1e6
        if trace is not None:
            trace.begin(counters.ticks + 1, deadline, woke, now, lateness_us, skipped)
        compute_us = tick(k, deadline, now, lateness_us)
        end = clock()
        if compute_us is None:
            compute_us = (end - now) * 1e6
        counters.ticks += 1
        next_deadline = start + (k + 1) * period_s
        if end > next_deadline:
            counters.overruns += 1
        if stats is not None:
            stats.record(lateness_us, compute_us)
        for hook in hooks:
            hook(next_deadline - clock())
        if trace is not None:
            trace.end(clock())
    return counters
