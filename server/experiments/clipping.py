"""Which trial a `limited` event belongs to, and what it adds to that trial's tally.

The loop reports each stretch of clipping (server.control.limiting) when it ends — `QUIET_S`
after its last clipped tick, which can be after the trial's withdraw and even after the next
trial began — or once while still going, after `ONGOING_S` (a clip held for a whole contact,
which may outlast the session). A stretch goes with the trial in which it *started*: now minus
its duration (and the quiet time, for an ended one). An `ongoing` report is counted at once; the
same stretch's end then adds only the rest of its time. Pure: the runner passes the times
(monotonic ns) and writes the tally.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

from server.control.limiting import QUIET_S

#: A stretch that began up to this long after a trial ended still goes with it, s (a clip the
#: withdraw itself ends, delivered late on a busy machine).
GRACE_S = 0.5


@dataclass(frozen=True)
class Clip:
    """What one `limited` event adds: to `trial_id` (None: no trial), `stretches` (0 or 1)
    and `seconds` of clipping."""

    trial_id: int | None
    stretches: int
    seconds: float


class ClipLedger:
    """The last few trials' spans and the stretches reported as still going, per side."""

    def __init__(self, keep: int = 8) -> None:
        self._trials: deque[list[Any]] = deque(maxlen=keep)  # [id, start_ns, end_ns | None]
        self._open: dict[str, tuple[int | None, float]] = {}  # side -> (trial, seconds counted)

    def trial_started(self, trial_id: int, now_ns: int) -> None:
        self._trials.append([trial_id, now_ns, None])

    def trial_ended(self, now_ns: int) -> None:
        if self._trials and self._trials[-1][2] is None:
            self._trials[-1][2] = now_ns

    def trial_at(self, t_ns: int, default: int | None = None) -> int | None:
        """The trial live at `t_ns` (or ended less than `GRACE_S` before it), else `default`."""
        for trial_id, start_ns, end_ns in reversed(self._trials):
            if start_ns <= t_ns and (end_ns is None or t_ns <= end_ns + GRACE_S * 1e9):
                return int(trial_id)
        return default

    def record(self, msg: dict[str, Any], now_ns: int, live_trial: int | None) -> Clip:
        """What the `limited` event `msg` (SafetyEvent.as_dict: side, values.duration_s,
        values.ongoing) arriving at `now_ns` adds, and to which trial."""
        raw = msg.get("values")
        values: dict[str, Any] = raw if isinstance(raw, dict) else msg
        ongoing = bool(values.get("ongoing"))
        duration_s = max(0.0, float(values.get("duration_s") or 0.0))
        side = str(msg.get("side") or "")
        opened = self._open.pop(side, None)
        if opened is not None:  # the end (or a repeat) of a stretch already counted
            trial_id, counted_s = opened
            if ongoing:
                self._open[side] = (trial_id, max(counted_s, duration_s))
            return Clip(trial_id, 0, max(0.0, duration_s - counted_s))
        began_ns = now_ns - round((duration_s + (0.0 if ongoing else QUIET_S)) * 1e9)
        trial_id = self.trial_at(began_ns, default=live_trial)
        if ongoing:
            self._open[side] = (trial_id, duration_s)
        return Clip(trial_id, 1, duration_s)
