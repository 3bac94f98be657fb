"""Relay auto-tuning (Astrom & Hagglund 1984), the fallback where no model fits.

A relay of amplitude d on one side's temperature loop, with hysteresis eps, makes the loop
oscillate at (about) its ultimate frequency; the oscillation's amplitude a and period Tu give the
ultimate gain by the describing function of a relay with hysteresis,
N(a) = 4 d / (pi a) e^{-j asin(eps/a)} (Astrom & Hagglund, "Automatic tuning of simple regulators
with specifications on phase and amplitude margins", Automatica 20:645, 1984):

    Ku = 4 d / (pi a),   wu = 2 pi / Tu   (the plant's Nyquist curve passes -1/Ku at wu, at
                                           -180 + asin(eps/a) deg)

and the PI gains by Tyreus-Luyben (Luyben, "Process Modeling, Simulation and Control for Chemical
Engineers", 2nd ed., 1990, table 13.2): kp = Ku / 3.2, Ti = 2.2 Tu. The gain margin stated is
the one at the measured point, 1 / |C(j wu) / Ku| (~3.2: the PI's lag moves the true crossover a
little lower); one point does not give a phase margin, so none is stated.

The run (what TEC autotuners get wrong, and what this one does instead):
- never-ending runs: the relay stops after `max_duration_s` of plant time (and, on a real-time
  board, of wall time plus a margin) with `Refused("timeout")` naming how many switches it saw;
- noise: the measurement is a moving average (`filter_s`), the hysteresis is at least 4 sigma of
  the filtered noise (sigma measured during the rest), the extremes are those of the filtered
  signal between switches and a, Tu are means over `periods` full cycles that agree within 20 %
  (`Refused("irregular")` if they never do); when the swing is under 3 eps (a noisy sensor) the
  relay amplitude is raised (up to `max_amplitude_a`) so that the point measured stays near
  -180 deg: a 10x noisier sensor moves the gains by tens of percent, not by 10x;
- wrong direction: the relay heats first; if the face runs more than `band_c` away from the
  setpoint while the relay pushes back (before two switches), the drive is inverted:
  `Refused("wrong_direction")`, drives off.
Heating and cooling half-periods are reported separately (an asymmetric plant shows there).
Every command passes the safety supervisor. Pure apart from the board.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from drivers.base import Board, DriveCommand, Side
from server.control.supervisor import Supervisor
from server.tuning.errors import InvalidArgument, Refused
from server.tuning.excitation import noise_c
from server.tuning.ticks import Ticks

#: Tyreus-Luyben PI (module docstring).
TL_KP_DIV, TL_TI_MUL = 3.2, 2.2


@dataclass(frozen=True, slots=True)
class RelayPlan:
    """Which side's temperature loop, relay amplitude A, limits; see the module docstring."""

    side: Side = Side.MASTER
    amplitude_a: float = 0.5
    max_amplitude_a: float = 2.0
    hysteresis_c: float | None = None  # default: max(4 sigma filtered, 0.02 C)
    rate_hz: float = 100.0
    rest_s: float = 1.0
    filter_s: float = 0.05
    periods: int = 4
    max_duration_s: float = 120.0
    band_c: float = 4.0
    timeout_margin_s: float = 30.0

    def validate(self, max_current_a: float) -> None:
        if not 0.02 <= self.amplitude_a <= max_current_a:
            raise InvalidArgument(
                f"relay amplitude {self.amplitude_a:g} A must be in 0.02..{max_current_a:g} A",
                "amplitude_a",
            )
        if not self.amplitude_a <= self.max_amplitude_a <= max_current_a:
            raise InvalidArgument(
                f"max relay amplitude {self.max_amplitude_a:g} A must be in "
                f"{self.amplitude_a:g}..{max_current_a:g} A",
                "max_amplitude_a",
            )
        if not 5.0 <= self.max_duration_s <= 1200.0:
            raise InvalidArgument("max_duration_s must be 5..1200 s", "max_duration_s")
        if self.periods < 2:
            raise InvalidArgument("periods must be >= 2", "periods")


@dataclass
class RelayResult:
    ku: float
    tu_s: float
    amplitude_c: float
    hysteresis_c: float
    noise_c: float
    kp: float
    ki: float
    gain_margin: float
    heating_half_s: float
    cooling_half_s: float
    switches: int
    duration_s: float
    periods_s: list[float] = field(default_factory=list)
    relay_a: float = math.nan
    amplitude_raised: int = 0

    def as_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


def _consistent(x: list[float]) -> bool:
    m = float(np.mean(x))
    return m > 0 and float(np.std(x)) <= 0.2 * m


def run_relay(
    board: Board,
    plan: RelayPlan,
    *,
    supervisor: Supervisor | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    realtime: bool | None = None,
) -> RelayResult:
    """Run the relay experiment on a connected board; drives off at the end; Refused when the
    response is not usable (module docstring)."""
    sup = supervisor or Supervisor(rate_hz=plan.rate_hz)
    plan.validate(sup.limits.max_current_a)
    dt = 1.0 / plan.rate_hz
    n_max = round(plan.max_duration_s * plan.rate_hz)
    k_rest = max(8, round(plan.rest_s * plan.rate_hz))
    w = max(1, round(plan.filter_s * plan.rate_hz))
    side = plan.side
    other = Side.SLAVE if side is Side.MASTER else Side.MASTER
    raw: list[float] = []
    filt: list[float] = []
    setpoint = eps = sigma = math.nan
    u = 1.0  # +1 heats (the PID output of a temperature loop; current = -u d)
    switches: list[tuple[float, float]] = []  # (time, new u)
    extremes: list[float] = []
    ext = math.nan
    d = plan.amplitude_a
    raised = 0
    budget_s = plan.max_duration_s + plan.timeout_margin_s
    ticks = Ticks(board, plan.rate_hz, budget_s, clock=clock, sleep=sleep, realtime=realtime)
    ticks.begin()
    try:
        for k in range(n_max):
            now = ticks.at(k)
            if now is None:  # the wall-time budget is spent: a timeout (below)
                break
            readings = board.read(now)
            if sup.check(now, readings).value != "ok":
                raise Refused("safety_trip", f"the supervisor tripped ({', '.join(sup.faults)})")
            raw.append(readings[side].face_temp_c)
            filt.append(float(np.mean(raw[-w:])))
            y = filt[-1]
            t = k * dt
            if k < k_rest:
                cmd = {side: DriveCommand.off(), other: DriveCommand.off()}
                board.command(sup.filter(now, readings, cmd))
                continue
            if k == k_rest:
                sigma = noise_c(raw[:k_rest])
                setpoint = float(np.mean(raw[:k_rest]))
                filt_sigma = sigma / math.sqrt(w)
                eps = (
                    plan.hysteresis_c
                    if plan.hysteresis_c is not None
                    else max(4.0 * filt_sigma, 0.02)
                )
            e = setpoint - y
            if abs(e) > plan.band_c:
                if len(switches) < 2 and e * u > 0:
                    heat = "heated" if u > 0 else "cooled"
                    moved = "cooled" if e > 0 else "warmed"
                    raise Refused(
                        "wrong_direction",
                        f"{side}: the relay {heat} and the face {moved} by {abs(e):.2f} C: "
                        "the drive is inverted (H-bridge or module wired backwards). Fix the "
                        "polarity; no gains were proposed.",
                    )
                raise Refused(
                    "out_of_band",
                    f"{side}: the face left the setpoint by {abs(e):.2f} C (> {plan.band_c:g}"
                    " C); lower the relay amplitude",
                )
            new_u = u_before = u
            if u > 0 and e < -eps:
                new_u = -1.0
            elif u < 0 and e > eps:
                new_u = 1.0
            if new_u != u:
                if switches:
                    extremes.append(ext)
                switches.append((t, new_u))
                ext = y
                u = new_u
            else:
                ext = y if math.isnan(ext) else (max(ext, y) if u < 0 else min(ext, y))
            # a full cycle: two switches in the same direction; judge the last `periods` cycles
            ups = [ts for ts, s in switches if s > 0]
            if len(ups) >= plan.periods + 2 and len(extremes) >= 2 * plan.periods + 1:
                periods = [float(x) for x in np.diff(ups[-plan.periods - 1 :])]
                hi = [x for x in extremes[-2 * plan.periods :] if x > setpoint]
                lo = [x for x in extremes[-2 * plan.periods :] if x <= setpoint]
                amp = 0.5 * (float(np.mean(hi)) - float(np.mean(lo))) if hi and lo else 0.0
                if amp < 3.0 * eps and d < plan.max_amplitude_a and new_u != u_before:
                    # a noisy sensor's hysteresis is a large part of the swing: the relay's
                    # point would sit far from -180 deg. A larger relay makes eps/a small.
                    d = min(plan.max_amplitude_a, d * max(1.5, 1.2 * 3.0 * eps / max(amp, 1e-9)))
                    switches, extremes, raised = switches[-1:], [], raised + 1
                elif (
                    hi
                    and lo
                    and _consistent(periods)
                    and _consistent([h - setpoint for h in hi])
                    and _consistent([setpoint - v for v in lo])
                ):
                    return _result(plan, d, switches, periods, hi, lo, eps, sigma, t, raised)
            cur = -u * d
            cmd = {side: DriveCommand.current(cur), other: DriveCommand.off()}
            board.command(sup.filter(now, readings, cmd))
    finally:
        board.safe_off()
    n_sw = len(switches)
    if n_sw >= 2 * plan.periods:
        raise Refused(
            "irregular",
            f"{side}: {n_sw} switches in {plan.max_duration_s:g} s but periods/amplitudes never "
            "agreed within 20 % (noise or a disturbance); raise the amplitude or the hysteresis",
        )
    raise Refused(
        "timeout",
        f"{side}: {n_sw} relay switches in {plan.max_duration_s:g} s, no sustained oscillation "
        f"(hysteresis {eps:.3f} C, amplitude {plan.amplitude_a:g} A): the relay cannot move "
        "the face across its hysteresis; raise the amplitude",
    )


def _result(
    plan: RelayPlan,
    d: float,
    switches: list[tuple[float, float]],
    periods: list[float],
    hi: list[float],
    lo: list[float],
    eps: float,
    sigma: float,
    t_end: float,
    raised: int,
) -> RelayResult:
    a = 0.5 * (float(np.mean(hi)) - float(np.mean(lo)))
    ku = 4.0 * d / (math.pi * a)
    tu = float(np.mean(periods))
    kp = ku / TL_KP_DIV
    ti = TL_TI_MUL * tu
    wu = 2.0 * math.pi / tu
    gm = ku / (kp * math.sqrt(1.0 + 1.0 / (wu * ti) ** 2))
    heat: list[float] = []
    cool: list[float] = []
    recent = switches[-2 * plan.periods - 1 :]
    for (t0, s0), (t1, _s1) in itertools.pairwise(recent):
        (heat if s0 > 0 else cool).append(t1 - t0)
    return RelayResult(
        ku=ku,
        tu_s=tu,
        amplitude_c=a,
        hysteresis_c=eps,
        noise_c=sigma,
        kp=kp,
        ki=kp / ti,
        gain_margin=gm,
        heating_half_s=float(np.mean(heat)) if heat else math.nan,
        cooling_half_s=float(np.mean(cool)) if cool else math.nan,
        switches=len(switches),
        duration_s=t_end,
        periods_s=periods,
        relay_a=d,
        amplitude_raised=raised,
    )
