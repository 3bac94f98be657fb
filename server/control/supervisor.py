"""The safety supervisor: every drive command passes through it; it trips, latches and reports.

Independent of the controllers (it shares no code or state with pid/fourchannel/schemes): it sees
the readings and the commands and nothing else. Each tick (docs/interfaces.md):

    sup.check(now_s, readings)                   # plausibility and limits; may trip (latched)
    cmds = sup.filter(now_s, readings, commands)  # what is actually sent to the boards

What it enforces (figures in `SafetyLimits`, declared once in limits.py):

1. Sensor plausibility, both sides: a missing, stale (the driver's `stale` flag, or no new sample
   - board time and sequence unchanged - for `stale_s`), non-finite, out-of-range (face outside
   `sensor_min_c..sensor_max_c`, |flux| > `max_flux_w`) or frozen reading (face temperature *and*
   flux bit-identical for `frozen_s` and 8 samples; real converters dither by an LSB or more),
   a board fault bit, or a current/voltage read-back beyond the module's limits (+10 %): trip, both
   drives OFF.
2. Display temperature: outside `display_min_c..display_max_c` trips to NEUTRAL (slave off, the
   display driven gently back to `neutral_c` at `return_rate_c_per_s` with at most
   `return_current_a`); a heating rate beyond 1.5 x `max_heat_rate_c_per_s` (cooling beyond
   1.5 x `max_cool_rate_c_per_s`) for 0.2 s trips to OFF (the drive
   is not doing what it is told); more than `max_time_warm_s` above `warm_c` (a leaky
   accumulator: +1 s/s above, -1 s/s below) trips to NEUTRAL.
3. The envelope, applied to every command that passes: magnitude clipped to `max_current_a` /
   `max_voltage_v` / duty 1; on the display, heating fades out linearly over `taper_c` below
   `display_max_c - guard_c` and cooling likewise above `display_min_c + guard_c`, judged on the
   temperature predicted `lookahead_s` ahead from the measured rate; past the guard it demands
   a cooling (heating) current proportional to the excess; heating (cooling) also fades out as
   the rate approaches `max_heat_rate_c_per_s` (`max_cool_rate_c_per_s`); once the warm dwell is
   80 % used, heating fades out
   below `warm_c`. On the robot, heating fades out below `robot_max_c - guard_c`, cooling above
   `robot_min_c + guard_c` (the robot finger may still be pushed past them by the object).
   Every change the envelope makes to the display's command is tracked (limiting.py): each
   stretch of clipping becomes a `limited` event (cause current / fade_out / heat_rate /
   cool_rate, requested vs rendered, duration); `limited_count` counts the stretches.
4. A latched e-stop (drives off). `reset()` clears the latch only if no trip condition holds in
   the last check; it returns whether it did. The caller should reset its controllers too.

Positive current cools the contact face (drivers/base.py). Pure: no clock (time is `now_s`), no I/O.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping

from drivers.base import ChannelReading, DriveCommand, DriveMode, Fault, Side
from server.control.events import ACTION, Cause, SafeAction, SafetyEvent, SafetyState
from server.control.limiting import LimitCause, LimitTracker
from server.control.limits import LimitsError, SafetyLimits

#: Board fault bits that mean the channel cannot be trusted (WATCHDOG and DRIVE_DISABLED only say
#: the drive is off; CONFIG is a rejected configuration, reported at handshake).
_BAD_FAULTS = int(Fault.OVERTEMP | Fault.OVERCURRENT | Fault.SENSOR | Fault.SUPPLY | Fault.LINK)
_OFF = DriveCommand.off()  # immutable: one instance serves every tick
_isfinite = math.isfinite

RATE_WINDOW_S = 0.05  # the display's rate is the slope over this window (noise: ~28 sigma / s)
FROZEN_MIN_SAMPLES = 8  # and at least this many repeats (slow loops)
RATE_TRIP_FACTOR = 1.5
RATE_TRIP_S = 0.2
PUSH_A_PER_K = 0.5  # demanded counter-current per kelvin past the guard
RETURN_A_PER_K = 1.0  # the safe state's own proportional gain
_SEVERITY = {SafeAction.NONE: 0, SafeAction.NEUTRAL: 1, SafeAction.OFF: 2}


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class Supervisor:
    """Safety supervisor for one teleoperator (master display + slave robot finger)."""

    def __init__(self, limits: SafetyLimits | None = None, rate_hz: float = 1000.0) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a positive number of hertz, got {rate_hz!r}")
        self._limits = limits if limits is not None else SafetyLimits()
        self.rate_hz = float(rate_hz)
        self.dt_s = 1.0 / self.rate_hz
        self._events: list[SafetyEvent] = []
        self._estop = False
        self._faults: list[Cause] = []
        self._action = SafeAction.NONE
        self._limited = LimitTracker(str(Side.MASTER))
        self._clip_cause: LimitCause | None = None
        # Time above warm_c survives a reset (_rearm): a reset must not restart the dwell clock.
        self._warm_s = 0.0
        self._rearm()

    def _rearm(self) -> None:
        """Forget the plausibility trackers (after a reset: a new run of data starts)."""
        self._fresh_key: dict[Side, tuple[float, int]] = {}
        self._fresh_at: dict[Side, float] = {}
        self._same_vals: dict[Side, tuple[float, float]] = {}
        self._same_at: dict[Side, float] = {}
        self._same_n: dict[Side, int] = {}
        n = max(2, round(RATE_WINDOW_S * self.rate_hz) + 1)
        self._hist: deque[tuple[float, float]] = deque(maxlen=n)
        self._rate_c_per_s = 0.0
        self._rate_over_since: float | None = None
        self._last_check_s: float | None = None
        self._active: set[Cause] = set()
        self._return_sp_c = math.nan
        self._last_filter_s: float | None = None

    # -- state ----------------------------------------------------------------------------------
    @property
    def limits(self) -> SafetyLimits:
        return self._limits

    def set_limits(self, limits: SafetyLimits) -> None:
        """New operating limits. The absolute limits are fixed at start-up: changing them raises."""
        for name in ("absolute_min_c", "absolute_max_c"):
            if getattr(limits, name) != getattr(self._limits, name):
                raise LimitsError(name, "can only be changed by a start-up setting")
        self._limits = limits

    @property
    def state(self) -> SafetyState:
        if self._estop:
            return SafetyState.ESTOP
        return SafetyState.TRIPPED if self._faults else SafetyState.OK

    @property
    def estopped(self) -> bool:
        return self._estop

    @property
    def action(self) -> SafeAction:
        """What the drives do now: NONE (commands pass, limited), NEUTRAL or OFF."""
        return SafeAction.OFF if self._estop else self._action

    @property
    def faults(self) -> list[str]:
        """Latched causes, in the order they tripped."""
        return [str(c) for c in self._faults]

    @property
    def display_rate_c_per_s(self) -> float:
        return self._rate_c_per_s

    @property
    def warm_dwell_s(self) -> float:
        return self._warm_s

    @property
    def limited_count(self) -> int:
        """Stretches of the display's rendering clipped by the envelope so far (limiting.py)."""
        return self._limited.count

    @property
    def limiting(self) -> bool:
        """Whether the display's rendering is being clipped now."""
        return self._limited.active

    def finish_limiting(self, now_s: float) -> None:
        """Close a stretch of clipping still in progress (end of a run): its `limited` event
        goes out with the next `pop_events`."""
        event = self._limited.flush(now_s)
        if event is not None:
            self._events.append(event)

    def pop_events(self) -> list[SafetyEvent]:
        out, self._events = self._events, []
        return out

    # -- operator actions -----------------------------------------------------------------------
    def estop(self, reason: str, now_s: float | None = None) -> None:
        """Latch the emergency stop: both drives off until `reset()`."""
        t = now_s if now_s is not None else (self._last_check_s or 0.0)
        if not self._estop:
            self._estop = True
            self._events.append(SafetyEvent(t, "estop", str(Cause.ESTOP), str(reason)))

    def reset(self) -> bool:
        """Clear the latch if no trip condition held in the last check. Returns True if cleared."""
        t = self._last_check_s or 0.0
        if self._active:
            causes = sorted(str(c) for c in self._active)
            self._events.append(
                SafetyEvent(t, "reset_refused", causes[0], "still present: " + ", ".join(causes))
            )
            return False
        cleared = [str(c) for c in self._faults] + (["estop"] if self._estop else [])
        self._estop = False
        self._faults = []
        self._action = SafeAction.NONE
        self._rearm()
        self._events.append(SafetyEvent(t, "reset", "reset", "cleared: " + ", ".join(cleared)))
        return True

    def trip(self, now_s: float | None, cause: Cause | str, message: str, **values: float) -> None:
        """Latch a fault found outside `check` (the loop's overrun rule, a storage error): the
        same path, event and safe action as a trip of `check`'s own (`now_s` None: the last
        check's time). Called after `check` in a tick, the cause counts as still present for
        `reset` until the next check. An unknown cause raises ValueError."""
        t = now_s if now_s is not None else (self._last_check_s or 0.0)
        self._trip(t, Cause(cause), None, message, **values)

    def _trip(
        self,
        now_s: float,
        cause: Cause,
        side: Side | None,
        message: str,
        **values: float,
    ) -> None:
        self._active.add(cause)
        if cause in self._faults:
            return
        self._faults.append(cause)
        action = ACTION[cause]
        if _SEVERITY[action] > _SEVERITY[self._action]:
            self._action = action
        self._events.append(
            SafetyEvent(
                now_s,
                "trip",
                str(cause),
                message,
                str(side) if side is not None else None,
                {k: float(v) for k, v in values.items()},
            )
        )

    # -- check ----------------------------------------------------------------------------------
    def check(self, now_s: float, readings: Mapping[Side, ChannelReading]) -> SafetyState:
        """Judge this tick's readings; trips latch. Returns the state after the check."""
        lim = self._limits
        dt = 0.0 if self._last_check_s is None else _clamp(now_s - self._last_check_s, 0.0, 0.1)
        self._last_check_s = now_s
        self._active = set()
        for side in (Side.MASTER, Side.SLAVE):
            r = readings.get(side)
            if r is None:
                self._trip(now_s, Cause.SENSOR_MISSING, side, f"no {side} reading")
                continue
            self._check_side(now_s, side, r)
        master = readings.get(Side.MASTER)
        if master is not None and math.isfinite(master.face_temp_c):
            t = master.face_temp_c
            self._update_rate(now_s, t)
            if t > lim.display_max_c:
                self._trip(
                    now_s,
                    Cause.DISPLAY_OVER_TEMP,
                    Side.MASTER,
                    f"display {t:.2f} C above {lim.display_max_c:g} C",
                    temp_c=t,
                    limit_c=lim.display_max_c,
                )
            if t < lim.display_min_c:
                self._trip(
                    now_s,
                    Cause.DISPLAY_UNDER_TEMP,
                    Side.MASTER,
                    f"display {t:.2f} C below {lim.display_min_c:g} C",
                    temp_c=t,
                    limit_c=lim.display_min_c,
                )
            self._check_rate(now_s)
            self._warm_s = max(0.0, self._warm_s + (dt if t > lim.warm_c else -dt))
            if self._warm_s > lim.max_time_warm_s:
                self._trip(
                    now_s,
                    Cause.WARM_DWELL,
                    Side.MASTER,
                    f"display above {lim.warm_c:g} C for more than {lim.max_time_warm_s:g} s",
                    temp_c=t,
                    dwell_s=self._warm_s,
                )
        if self._faults and math.isnan(self._return_sp_c) and master is not None:
            self._return_sp_c = master.face_temp_c
        return self.state

    def _check_side(self, now_s: float, side: Side, r: ChannelReading) -> None:
        lim = self._limits
        key = (r.board_time_s, r.seq)
        fresh = self._fresh_key.get(side) != key
        if fresh:
            self._fresh_key[side] = key
            self._fresh_at[side] = now_s
        age = now_s - self._fresh_at[side]
        if r.stale or age > lim.stale_s:
            self._trip(now_s, Cause.SENSOR_STALE, side, f"{side} reading stale", age_s=age)
        if not (
            _isfinite(r.face_temp_c)
            and _isfinite(r.flux_w)
            and _isfinite(r.plate_temp_c)
            and _isfinite(r.current_a)
            and _isfinite(r.voltage_v)
        ):
            self._trip(
                now_s,
                Cause.SENSOR_NAN,
                side,
                f"{side} reading not a number",
                face_temp_c=r.face_temp_c,
                flux_w=r.flux_w,
                current_a=r.current_a,
                voltage_v=r.voltage_v,
            )
            return
        t, q = r.face_temp_c, r.flux_w
        if not lim.sensor_min_c <= t <= lim.sensor_max_c:
            self._trip(
                now_s, Cause.SENSOR_RANGE, side, f"{side} face {t:.2f} C implausible", temp_c=t
            )
        if abs(q) > lim.max_flux_w:
            self._trip(
                now_s, Cause.SENSOR_RANGE, side, f"{side} flux {q:.2f} W implausible", flux_w=q
            )
        # Frozen: new samples (sequence advancing) that repeat the same values. A repeated
        # *sample* is the stale check's business, so the cause names the right culprit.
        if self._same_vals.get(side) != (t, q):
            self._same_vals[side] = (t, q)
            self._same_at[side] = now_s
            self._same_n[side] = 0
        elif fresh:
            self._same_n[side] += 1
        if self._same_n[side] >= FROZEN_MIN_SAMPLES and now_s - self._same_at[side] >= lim.frozen_s:
            self._trip(
                now_s,
                Cause.SENSOR_FROZEN,
                side,
                f"{side} readings frozen for {now_s - self._same_at[side]:.3f} s",
                temp_c=t,
                flux_w=q,
            )
        if int(r.faults) & _BAD_FAULTS:
            self._trip(
                now_s, Cause.BOARD_FAULT, side, f"{side} board fault {r.faults!r}", bits=r.faults
            )
        if abs(r.current_a) > 1.1 * lim.max_current_a + 0.05:
            self._trip(
                now_s,
                Cause.OVER_CURRENT,
                side,
                f"{side} current {r.current_a:.3f} A beyond {lim.max_current_a:g} A",
                current_a=r.current_a,
            )
        if abs(r.voltage_v) > 1.1 * lim.max_voltage_v + 0.1:
            self._trip(
                now_s,
                Cause.OVER_VOLTAGE,
                side,
                f"{side} voltage {r.voltage_v:.3f} V beyond {lim.max_voltage_v:g} V",
                voltage_v=r.voltage_v,
            )

    def _update_rate(self, now_s: float, temp_c: float) -> None:
        self._hist.append((now_s, temp_c))
        t0, y0 = self._hist[0]
        span = now_s - t0
        self._rate_c_per_s = (temp_c - y0) / span if span > 0 else 0.0

    def _check_rate(self, now_s: float) -> None:
        lim = self._limits
        rate = self._rate_c_per_s
        limit = lim.max_heat_rate_c_per_s if rate >= 0 else lim.max_cool_rate_c_per_s
        if abs(rate) <= RATE_TRIP_FACTOR * limit:
            self._rate_over_since = None
            return
        if self._rate_over_since is None:
            self._rate_over_since = now_s
        if now_s - self._rate_over_since >= RATE_TRIP_S:
            self._trip(
                now_s,
                Cause.DISPLAY_RATE,
                Side.MASTER,
                f"display changing at {self._rate_c_per_s:.1f} C/s despite the limit",
                rate_c_per_s=self._rate_c_per_s,
                limit_c_per_s=limit,
            )

    # -- filter ---------------------------------------------------------------------------------
    def filter(
        self,
        now_s: float,
        readings: Mapping[Side, ChannelReading],
        commands: Mapping[Side, DriveCommand],
    ) -> dict[Side, DriveCommand]:
        """The commands to send: the safe state's, or the given ones inside the envelope."""
        if self._last_check_s != now_s:
            self.check(now_s, readings)
        dt = (
            self.dt_s
            if self._last_filter_s is None
            else _clamp(now_s - self._last_filter_s, 0, 0.1)
        )
        self._last_filter_s = now_s
        action = self.action
        if action is not SafeAction.NONE:
            ended = self._limited.flush(now_s)  # a trip is reported as a trip, not a clip
            if ended is not None:
                self._events.append(ended)
        if action is SafeAction.OFF:
            return {Side.MASTER: _OFF, Side.SLAVE: _OFF}
        master = readings.get(Side.MASTER)
        slave = readings.get(Side.SLAVE)
        if master is None or slave is None:  # check() has tripped on it already
            return {Side.MASTER: _OFF, Side.SLAVE: _OFF}
        if action is SafeAction.NEUTRAL:
            return {
                Side.MASTER: self._return_command(master.face_temp_c, dt),
                Side.SLAVE: _OFF,
            }
        out: dict[Side, DriveCommand] = {}
        for side, reading in ((Side.MASTER, master), (Side.SLAVE, slave)):
            cmd = commands.get(side, _OFF)
            if not _isfinite(cmd.value) or not isinstance(cmd.mode, DriveMode):
                self._trip(
                    now_s, Cause.BAD_COMMAND, side, f"{side} command {cmd!r}", value=cmd.value
                )
                return {Side.MASTER: _OFF, Side.SLAVE: _OFF}
            out[side] = self._envelope(side, reading.face_temp_c, cmd)
            if side is Side.MASTER:
                self._track_limit(now_s, cmd, out[side])
        return out

    def _track_limit(self, now_s: float, requested: DriveCommand, rendered: DriveCommand) -> None:
        lim = self._limits
        if requested.mode is DriveMode.CURRENT:
            full = lim.max_current_a
        elif requested.mode is DriveMode.VOLTAGE:
            full = lim.max_voltage_v
        else:
            full = 1.0
        cause = self._clip_cause if rendered.value != requested.value else None
        event = self._limited.update(now_s, cause, requested.value, rendered.value, full)
        if event is not None:
            self._events.append(event)

    def _return_command(self, temp_c: float, dt: float) -> DriveCommand:
        """The safe state's gentle return: P control to a setpoint ramping to neutral."""
        lim = self._limits
        if math.isnan(self._return_sp_c):
            self._return_sp_c = temp_c
        step = lim.return_rate_c_per_s * dt
        self._return_sp_c += _clamp(lim.neutral_c - self._return_sp_c, -step, step)
        i = _clamp(
            RETURN_A_PER_K * (temp_c - self._return_sp_c),
            -lim.return_current_a,
            lim.return_current_a,
        )
        return self._envelope(Side.MASTER, temp_c, DriveCommand.current(i))

    def _envelope(self, side: Side, temp_c: float, cmd: DriveCommand) -> DriveCommand:
        """Clip a command to the module limits and fade heating/cooling near the face limits."""
        lim = self._limits
        if cmd.mode is DriveMode.OFF:
            return cmd
        if cmd.mode is DriveMode.CURRENT:
            full = lim.max_current_a
        elif cmd.mode is DriveMode.VOLTAGE:
            full = lim.max_voltage_v
        else:
            full = 1.0  # PWM duty
        if side is Side.MASTER:
            rate = self._rate_c_per_s
            t_pred = temp_c + rate * lim.lookahead_s
            top = lim.display_max_c - lim.guard_c
            if self._warm_s > 0.8 * lim.max_time_warm_s:
                top = min(top, lim.warm_c)
            bottom = lim.display_min_c + lim.guard_c
            heat = _clamp((top - t_pred) / lim.taper_c, 0.0, 1.0)
            cool = _clamp((t_pred - bottom) / lim.taper_c, 0.0, 1.0)
            heat_rate = cool_rate = 1.0
            up, down = lim.max_heat_rate_c_per_s, lim.max_cool_rate_c_per_s
            if rate > 0.7 * up:
                heat_rate = _clamp((up - rate) / (0.3 * up), 0, 1)
            if rate < -0.7 * down:
                cool_rate = _clamp((down + rate) / (0.3 * down), 0, 1)
            # What clips a command that is clipped: the smallest factor on its side (limiting.py).
            if cmd.value < 0:  # heating
                self._clip_cause = (
                    LimitCause.FADE_OUT
                    if heat < min(heat_rate, 1.0)
                    else LimitCause.HEAT_RATE
                    if heat_rate < 1.0
                    else LimitCause.CURRENT
                )
            else:
                self._clip_cause = (
                    LimitCause.FADE_OUT
                    if cool < min(cool_rate, 1.0)
                    else LimitCause.COOL_RATE
                    if cool_rate < 1.0
                    else LimitCause.CURRENT
                )
            heat *= heat_rate
            cool *= cool_rate
            lo, hi = -full * heat, full * cool
            if cmd.mode is DriveMode.CURRENT:
                push = lim.return_current_a
                if t_pred > top:  # demand cooling in proportion to the excess
                    lo = max(lo, min(push, PUSH_A_PER_K * (t_pred - top)))
                    hi = max(hi, lo)
                elif t_pred < bottom:
                    hi = min(hi, -min(push, PUSH_A_PER_K * (bottom - t_pred)))
                    lo = min(lo, hi)
        else:
            heat = _clamp((lim.robot_max_c - lim.guard_c - temp_c) / lim.taper_c, 0.0, 1.0)
            cool = _clamp((temp_c - lim.robot_min_c - lim.guard_c) / lim.taper_c, 0.0, 1.0)
            lo, hi = -full * heat, full * cool
        value = _clamp(cmd.value, lo, hi)
        return cmd if value == cmd.value else DriveCommand(cmd.mode, value)
