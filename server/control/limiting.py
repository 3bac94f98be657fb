"""Limiting made visible: the supervisor's clipping of the rendering, as `limited` events.

The supervisor's envelope (supervisor.py) clips what the controller asks of the display: the
current/voltage magnitude of the module, the fade-out near the temperature limits (and the warm
dwell), and the heating/cooling rate limits. A clipped stimulus is not the stimulus the experiment
asked for, so the experimenter must know: each stretch of clipping becomes one `limited`
`SafetyEvent` (events.py) with its cause, what was requested and what was rendered, and how long.

A stretch starts at the first tick whose command was changed by more than `MIN_CLIP` of the
drive's full scale and ends after `QUIET_S` without such a tick (so a fade that chatters on and off
is one stretch, not hundreds). Its event is emitted when it ends; one that lasts `ONGOING_S`
is reported once while still going (`ongoing` 1.0), so a console sees a clip held for a whole
contact (the display held at 41.5 C by a 70 C block) without waiting for the release.
Values: `requested` and `rendered` at the stretch's largest clip (A, V or duty, as commanded),
`duration_s`, `ongoing`. The cause is the one in force at that largest clip.

Pure: standard library only (server.control is pure).
"""

from __future__ import annotations

from enum import StrEnum

from server.control.events import SafetyEvent


class LimitCause(StrEnum):
    """Why the envelope changed a command."""

    CURRENT = "current"  # the module's current (voltage, duty) magnitude
    FADE_OUT = "fade_out"  # near the display's temperature limits, or the warm dwell
    HEAT_RATE = "heat_rate"  # the heating rate limit
    COOL_RATE = "cool_rate"  # the cooling rate limit


MIN_CLIP = 0.02  # of full scale: smaller changes are rounding, not limiting
QUIET_S = 0.05
ONGOING_S = 0.5


class LimitTracker:
    """Aggregates per-tick clips of one side into stretches and their events."""

    def __init__(self, side: str) -> None:
        self.side = side
        self.count = 0  # stretches started
        self._start_s: float | None = None
        self._last_clip_s = 0.0
        self._peak = 0.0
        self._cause = LimitCause.CURRENT
        self._requested = 0.0
        self._rendered = 0.0
        self._reported_ongoing = False

    @property
    def active(self) -> bool:
        return self._start_s is not None

    def update(
        self,
        now_s: float,
        cause: LimitCause | None,
        requested: float,
        rendered: float,
        full_scale: float,
    ) -> SafetyEvent | None:
        """One tick: `cause` None when the command passed unchanged. Returns an event or None."""
        clip = abs(requested - rendered)
        clipped = cause is not None and clip > MIN_CLIP * max(full_scale, 1e-9)
        if clipped:
            assert cause is not None
            if self._start_s is None:
                self._start_s = now_s
                self._peak = 0.0
                self._reported_ongoing = False
                self.count += 1
            self._last_clip_s = now_s
            if clip >= self._peak:
                self._peak = clip
                self._cause, self._requested, self._rendered = cause, requested, rendered
            if not self._reported_ongoing and now_s - self._start_s >= ONGOING_S:
                self._reported_ongoing = True
                return self._event(now_s, ongoing=True)
            return None
        if self._start_s is not None and now_s - self._last_clip_s >= QUIET_S:
            event = self._event(self._last_clip_s, ongoing=False)
            self._start_s = None
            return event
        return None

    def flush(self, now_s: float) -> SafetyEvent | None:
        """End a stretch in progress (the supervisor tripped or was reset)."""
        if self._start_s is None:
            return None
        event = self._event(min(now_s, self._last_clip_s), ongoing=False)
        self._start_s = None
        return event

    def _event(self, end_s: float, *, ongoing: bool) -> SafetyEvent:
        start = self._start_s if self._start_s is not None else end_s
        duration = max(0.0, end_s - start)
        state = "still limiting" if ongoing else "limited"
        return SafetyEvent(
            start,
            "limited",
            str(self._cause),
            f"{self.side} {state} by {self._cause} for {duration:.2f} s: requested "
            f"{self._requested:.3g}, rendered {self._rendered:.3g}",
            self.side,
            {
                "requested": self._requested,
                "rendered": self._rendered,
                "duration_s": duration,
                "ongoing": 1.0 if ongoing else 0.0,
            },
        )
