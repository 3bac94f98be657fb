"""The ticks of a bring-up run (excitation.py, relay.py): when tick k happens, on which clock.

On a `SimBoard` a run goes in plant time, tick k at k / rate s, as fast as the host computes it.
On a real-time board (a serial link, the emulator) it waits for both sides' first fresh telemetry
(a link just opened has sent none yet), then paces tick k at start + k / rate s of the host's
clock (late ticks run at once: a starved host gives a gap, never a burst ahead of time); a run
that overruns its wall-time budget ends (`at` answers None: a timeout, not a hang).

Pure apart from the board: the clock and the sleep are arguments.
"""

from __future__ import annotations

from collections.abc import Callable

from drivers.base import Board, Side
from drivers.sim.board import SimBoard
from server.tuning.errors import Refused


class Ticks:
    """Tick times of one run at `rate_hz`, given `budget_s` of wall time on a real-time board;
    `realtime` None: True unless the board is a `SimBoard`."""

    def __init__(
        self,
        board: Board,
        rate_hz: float,
        budget_s: float,
        *,
        clock: Callable[[], float],
        sleep: Callable[[float], None],
        realtime: bool | None = None,
    ) -> None:
        self.board = board
        self.dt = 1.0 / rate_hz
        self.budget_s = budget_s
        self.clock = clock
        self.sleep = sleep
        self.realtime = not isinstance(board, SimBoard) if realtime is None else realtime
        self.start = self.deadline = 0.0

    def begin(self) -> None:
        """Start the run's clock (on a real-time board after its first fresh telemetry)."""
        if self.realtime:
            wait_for_readings(self.board, self.clock, self.sleep)
        self.start = self.clock()
        self.deadline = self.start + self.budget_s

    def at(self, k: int) -> float | None:
        """The time of tick k, s, once it is due; None when the wall-time budget is spent."""
        if not self.realtime:
            return k * self.dt
        target = self.start + k * self.dt
        now = self.clock()
        if now > self.deadline:
            return None
        if target > now:
            self.sleep(target - now)
        return max(target, self.clock())

    def wall_s(self) -> float:
        """Wall time since `begin`, s."""
        return self.clock() - self.start


def wait_for_readings(
    board: Board,
    clock: Callable[[], float],
    sleep: Callable[[float], None],
    timeout_s: float = 3.0,
) -> None:
    """Poll a real-time board until both sides report a fresh, finite reading (a link just
    opened has sent no telemetry yet); Refused("timeout") after `timeout_s`."""
    start = clock()
    while True:
        now = clock()
        readings = board.read(now)
        ready = [
            side
            for side in (Side.MASTER, Side.SLAVE)
            if side in readings and not readings[side].stale and readings[side].finite
        ]
        if len(ready) == 2:
            return
        if now - start > timeout_s:
            raise Refused(
                "timeout",
                f"no fresh telemetry from {', '.join(s.value for s in Side if s not in ready)} "
                f"within {timeout_s:g} s of connecting",
            )
        sleep(0.01)
