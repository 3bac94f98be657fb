"""A safe, bounded excitation of both sides' Peltier current, recorded for the plant fit.

What runs (finger off the display, nothing touching the robot finger; refused otherwise):

1. rest `rest_s` with the drives off (the zero-current level, the noise, the initial state);
2. a polarity probe: +amplitude (cooling, drivers/base.py) for `probe_s`; the face must cool and
   the plate warm by more than 6 noise sigma, else the run stops with `Refused("wrong_direction")`
   (an H-bridge or module wired backwards would make every loop's feedback positive) or
   `Refused("no_response")`;
3. a random multi-level sequence (levels -1, -1/2, 0, 1/2, 1 x amplitude, holds log-uniform in
   `min_hold_s..max_hold_s`: the fast hot-plate mode (~60 ms) and the slow sink (~60 s) are both
   excited), independent on the two sides. A side whose face leaves `start +- band_c` is pushed
   back at full amplitude until it has returned (a bounded excursion whatever the plant); the
   probe of step 2 stops driving a side once its face has moved by `band_c`.

Every command passes the safety supervisor (server/control/supervisor.py, default limits: the
display's 15-43 C, 2.8 A ...; a 0.25 s stale limit, see run_excitation); a trip stops the run
(`Refused("safety_trip")`), drives off.
The run is bounded in time: `duration_s` of plant time, and on a real-time board at most
`duration_s + timeout_margin_s` of wall time (a starved host is a timeout, not a hang).
The fit uses the *reported* current (what the board drove, after any clipping), not the
commanded one.

Pure apart from the board: the clock and the sleep are arguments.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from drivers.base import Board, DriveCommand, Side
from server.control.limits import SafetyLimits
from server.control.supervisor import Supervisor
from server.tuning.errors import InvalidArgument, Refused
from server.tuning.sidemodel import FloatArray
from server.tuning.ticks import Ticks

LEVELS = (-1.0, -0.5, 0.0, 0.5, 1.0)


@dataclass(frozen=True, slots=True)
class ExcitationPlan:
    """Amplitude A, durations s, band C, rate Hz."""

    amplitude_a: float = 0.8
    duration_s: float = 60.0
    rate_hz: float = 100.0
    rest_s: float = 1.0
    probe_s: float = 1.5
    band_c: float = 5.0
    min_hold_s: float = 0.05
    max_hold_s: float = 4.0
    seed: int = 0
    timeout_margin_s: float = 30.0

    def validate(self, max_current_a: float) -> None:
        if not 0.05 <= self.amplitude_a <= max_current_a:
            raise InvalidArgument(
                f"amplitude {self.amplitude_a:g} A must be in 0.05..{max_current_a:g} A "
                "(the supervisor's max_current_a)",
                "amplitude_a",
            )
        if not 10.0 <= self.duration_s <= 600.0:
            raise InvalidArgument(f"duration {self.duration_s:g} s must be 10..600 s", "duration_s")
        if not 20.0 <= self.rate_hz <= 1000.0:
            raise InvalidArgument(f"rate {self.rate_hz:g} Hz must be 20..1000 Hz", "rate_hz")
        if not 1.0 <= self.band_c <= 10.0:
            raise InvalidArgument(f"band {self.band_c:g} C must be 1..10 C", "band_c")

    def schedule(self, side: Side) -> FloatArray:
        """The level (in units of amplitude) of each tick, before the band override."""
        n = round(self.duration_s * self.rate_hz)
        rng = np.random.default_rng(self.seed * 2 + (side is Side.SLAVE))
        out = np.zeros(n)
        k = round(self.rest_s * self.rate_hz)
        k_probe = k + round(self.probe_s * self.rate_hz)
        out[k:k_probe] = 1.0
        k = k_probe
        lo, hi = math.log(self.min_hold_s), math.log(self.max_hold_s)
        last = 1.0
        while k < n:
            hold = max(1, round(math.exp(rng.uniform(lo, hi)) * self.rate_hz))
            level = last
            while level == last:
                level = float(rng.choice(LEVELS))
            out[k : k + hold] = level
            last = level
            k += hold
        return out


@dataclass
class SideRecord:
    """One side's readings at each tick (arrays of the same length)."""

    face_c: list[float] = field(default_factory=list)
    plate_c: list[float] = field(default_factory=list)
    flux_w: list[float] = field(default_factory=list)
    current_a: list[float] = field(default_factory=list)
    voltage_v: list[float] = field(default_factory=list)
    command_a: list[float] = field(default_factory=list)

    def arrays(self) -> dict[str, FloatArray]:
        return {k: np.asarray(v, dtype=float) for k, v in self.__dict__.items()}


@dataclass
class Recording:
    """What `run_excitation` measured: time base and both sides; `probe` the polarity check."""

    rate_hz: float
    t_s: list[float] = field(default_factory=list)
    sides: dict[Side, SideRecord] = field(
        default_factory=lambda: {Side.MASTER: SideRecord(), Side.SLAVE: SideRecord()}
    )
    probe: dict[str, dict[str, float]] = field(default_factory=dict)
    wall_s: float = 0.0


def noise_c(values: list[float]) -> float:
    """Robust white-noise sigma of a slowly moving signal: MAD of second differences."""
    d2 = np.diff(np.asarray(values, dtype=float), 2)
    if d2.size < 4:
        return 0.0
    mad = float(np.median(np.abs(d2 - np.median(d2))))
    return 1.4826 * mad / math.sqrt(6.0)


def check_polarity(
    rec: Recording, k_rest: int, k_end: int, ends: dict[Side, int] | None = None
) -> dict[str, dict[str, float]]:
    """Face and plate change over the probe, per side, against the rest's noise; raises Refused
    naming the side when the drive goes the wrong way or does nothing. A side whose probe was
    cut short (its face left the band: `ends[side]`, the tick it was cut) is judged there."""
    out: dict[str, dict[str, float]] = {}
    for side, r in rec.sides.items():
        k_last = ends.get(side, k_end) if ends else k_end
        rest_face = r.face_c[max(0, k_rest - 20) : k_rest]
        sigma = max(noise_c(r.face_c[:k_rest]), 0.005)
        d_face = float(np.mean(r.face_c[k_last - 5 : k_last]) - np.mean(rest_face))
        d_plate = float(
            np.mean(r.plate_c[k_last - 5 : k_last]) - np.mean(r.plate_c[k_rest - 20 : k_rest])
        )
        out[side.value] = {"face_change_c": d_face, "plate_change_c": d_plate, "noise_c": sigma}
        threshold = 6.0 * sigma
        if d_face > threshold and d_plate < -threshold:
            raise Refused(
                "wrong_direction",
                f"{side}: a cooling current (+) warmed the face by {d_face:+.2f} C and cooled the "
                f"plate by {d_plate:+.2f} C: the drive is inverted (H-bridge or module wired "
                "backwards, or the current sign swapped in the firmware). Fix the polarity; "
                "no gains were proposed.",
            )
        if not (d_face < -threshold and d_plate > threshold):
            raise Refused(
                "no_response",
                f"{side}: a cooling current moved the face by {d_face:+.3f} C and the plate by "
                f"{d_plate:+.3f} C (noise {sigma:.3f} C): no clear response; is the module "
                "connected and the drive enabled?",
            )
    return out


def run_excitation(
    board: Board,
    plan: ExcitationPlan,
    *,
    supervisor: Supervisor | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    realtime: bool | None = None,
) -> Recording:
    """Run the plan on a connected board carrying both sides; the drives are off at the end.

    `realtime` defaults to False for a `SimBoard` (plant time k / rate, as fast as it computes)
    and True otherwise (ticks paced on `clock`). Raises Refused (module docstring).
    """
    # A late host (a loaded machine) leaves a reading unrefreshed for a tick or two: at <= 0.8 A
    # inside the band that is a gap in the data, not a danger, so the stale limit is 0.25 s
    # here instead of the loop's 50 ms (~0.3 C at the excitation's fastest slew, ~1 C/s);
    # a serial board is opened with the same `stale_after_s` (identify-plant does).
    sup = supervisor or Supervisor(SafetyLimits(stale_s=0.25), rate_hz=plan.rate_hz)
    plan.validate(sup.limits.max_current_a)
    sched = {side: plan.schedule(side) for side in (Side.MASTER, Side.SLAVE)}
    n = len(sched[Side.MASTER])
    dt = 1.0 / plan.rate_hz
    k_rest = round(plan.rest_s * plan.rate_hz)
    k_probe = k_rest + round(plan.probe_s * plan.rate_hz)
    rec = Recording(rate_hz=plan.rate_hz)
    budget_s = plan.duration_s + plan.timeout_margin_s
    ticks = Ticks(board, plan.rate_hz, budget_s, clock=clock, sleep=sleep, realtime=realtime)
    ticks.begin()
    center: dict[Side, float] = {}
    pushing: dict[Side, float] = {Side.MASTER: 0.0, Side.SLAVE: 0.0}
    #: a side whose probe already moved its face by `band_c` (its direction is plain): off
    #: for the rest of the probe, so the probe too stays inside the band (a weak or slow plant
    #: moved 7 C in a 1.5 s probe at 0.8 A before)
    probed: dict[Side, bool] = {Side.MASTER: False, Side.SLAVE: False}
    probe_ends: dict[Side, int] = {}
    try:
        for k in range(n):
            now = ticks.at(k)
            if now is None:
                raise Refused(
                    "timeout",
                    f"the excitation took over {budget_s:g} s of wall time ({k} of {n} ticks): "
                    "the host cannot keep the rate",
                )
            readings = board.read(now)
            state = sup.check(now, readings)
            if state.value != "ok":
                raise Refused(
                    "safety_trip",
                    f"the supervisor tripped at {k * dt:.2f} s ({', '.join(sup.faults)}); "
                    "drives off, nothing identified",
                )
            if k == 0:
                for side in (Side.MASTER, Side.SLAVE):
                    r = readings[side]
                    if r.contact:
                        what = (
                            "a finger is on the display"
                            if side is Side.MASTER
                            else ("the robot finger touches something")
                        )
                        raise Refused(
                            "contact", f"{what}: identification runs with both faces free"
                        )
                    center[side] = r.face_temp_c
            cmds: dict[Side, DriveCommand] = {}
            for side in (Side.MASTER, Side.SLAVE):
                r = readings[side]
                s = rec.sides[side]
                s.face_c.append(r.face_temp_c)
                s.plate_c.append(r.plate_temp_c)
                s.flux_w.append(r.flux_w)
                s.current_a.append(r.current_a)
                s.voltage_v.append(r.voltage_v)
                level = float(sched[side][k])
                if k_rest <= k < k_probe:
                    if not probed[side] and abs(r.face_temp_c - center[side]) > plan.band_c:
                        probed[side] = True
                        probe_ends[side] = k + 1  # judged on the samples up to this one
                    if probed[side]:
                        level = 0.0
                if k >= k_probe:
                    off = r.face_temp_c - center[side]
                    if abs(off) > plan.band_c:
                        pushing[side] = 1.0 if off > 0 else -1.0  # cool when too warm
                    elif pushing[side] and off * pushing[side] <= 0:
                        pushing[side] = 0.0
                    if pushing[side]:
                        level = pushing[side]
                current = level * plan.amplitude_a
                s.command_a.append(current)
                cmds[side] = DriveCommand.current(current) if current else DriveCommand.off()
            rec.t_s.append(k * dt)
            if k == k_probe:
                rec.probe = check_polarity(rec, k_rest, k_probe, probe_ends)
            board.command(sup.filter(now, readings, cmds))
    finally:
        board.safe_off()
        rec.wall_s = ticks.wall_s()
    return rec
