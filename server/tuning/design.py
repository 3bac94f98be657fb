"""PI gains for one loop from its plants (loops.py), for a stated gain and phase margin.

The controller is pid.py's with kd = 0 (the shipped gains are PI; the derivative on a
thermocouple's noise buys little): C(s) = kp (1 + 1 / (Ti s)), ki = kp / Ti. The open loop of
each plant P (every load, both directions) is L = C P e^{-1.5 s/rate} (loops.py: the sampling).

Robust design (the MIGO idea, Astrom, Panagopoulos & Hagglund 1998, "Design of PI controllers
based on non-convex optimization", Automatica 34:585 - maximise the integral gain, the
load-disturbance criterion, under robustness constraints - with margins as the constraints):
for each Ti of a log grid, the largest kp for which, at every frequency and for every plant,

    |L| <= 1 / gm  where  arg L <= -180 deg           (gain margin >= gm)
    |L| <  1       where  arg L <= -180 deg + pm      (phase margin >= pm at every crossing)

(both are bounds on kp since arg L does not depend on kp); then the Ti with the largest ki.
`margins` reports the classical margins of the chosen gains per plant (gain margin at the phase
crossovers, phase margin at the gain crossovers), the worst load named.

Defaults gm = 2 (6 dB: the loop survives its gains doubled, bench/gain_sweep.py's criterion) and
pm = 45 deg; the crossover at most wc h = 0.3 (`WC_H_MAX`). Pure: numpy and scipy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from server.tuning.loops import LoopPlant
from server.tuning.sidemodel import FloatArray

TI_GRID_S = np.logspace(-2.0, 1.5, 29)


def freq_grid(rate_hz: float, n: int = 400) -> FloatArray:
    return np.logspace(-3.0, math.log10(math.pi * rate_hz), n)


@dataclass
class Responses:
    """Plants' frequency responses with the sampling delay, on one grid."""

    w: FloatArray
    plants: list[LoopPlant]
    g: FloatArray  # (n_plants, n_w) complex

    @classmethod
    def of(cls, plants: list[LoopPlant], rate_hz: float) -> Responses:
        w = freq_grid(rate_hz)
        delay = np.exp(-1j * w * 1.5 / rate_hz)
        return cls(w, plants, np.array([p.freq(w) * delay for p in plants]))

    def subset(self, keep: list[bool]) -> Responses:
        idx = [k for k, flag in enumerate(keep) if flag]
        return Responses(self.w, [self.plants[k] for k in idx], self.g[idx])


@dataclass
class Design:
    kp: float
    ki: float
    gain_margin: float
    phase_margin_deg: float
    crossover_hz: float
    worst_load: str
    per_load: dict[str, dict[str, float]] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        return {
            "kp": self.kp,
            "ki": self.ki,
            "gain_margin": self.gain_margin,
            "phase_margin_deg": self.phase_margin_deg,
            "crossover_hz": self.crossover_hz,
            "worst_load": self.worst_load,
        }


def _c1(w: FloatArray, ti_s: float) -> FloatArray:
    return 1.0 + 1.0 / (1j * w * ti_s)


def _phase_deg(x: FloatArray) -> FloatArray:
    return np.degrees(np.unwrap(np.angle(x), axis=-1))


def _plant_margins(
    mag1: FloatArray, ph: FloatArray, w: FloatArray, kps: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Gain margin, phase margin (deg) and crossover (rad/s) of kp * L1 for each kp.

    The gain margin counts only phase crossovers (arg L = -180) where |L| < 1: a crossing at
    low frequency with |L| > 1 (the slow sink's lag on top of the integrator) is a conditional
    stability the gain cannot reach by going up. The phase margin is the smallest at any gain
    crossover (|L| = 1); no crossover (|L| < 1 everywhere) is an infinite margin."""
    x = ph + 180.0
    idx = np.flatnonzero(np.diff(np.sign(x)) != 0)
    f = x[idx] / (x[idx] - x[idx + 1])
    m180 = mag1[idx] + f * (mag1[idx + 1] - mag1[idx])  # |L1| at the phase crossovers
    gm = np.full(kps.size, np.inf)
    for m in m180:
        lm = kps * m
        gm = np.where((lm < 1.0) & (1.0 / np.maximum(lm, 1e-300) < gm), 1.0 / lm, gm)
    y = np.log(kps)[:, None] + np.log(np.maximum(mag1, 1e-300))[None, :]
    cross = np.diff(np.sign(y), axis=1) != 0  # (n_kp, n_w - 1)
    y0, y1 = y[:, :-1], y[:, 1:]
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(cross, y0 / (y0 - y1), 0.0)
    p_at = ph[None, :-1] + frac * (ph[None, 1:] - ph[None, :-1])
    pm_all = np.where(cross, 180.0 + p_at, np.inf)
    k_min = np.argmin(pm_all, axis=1)
    pm = pm_all[np.arange(kps.size), k_min]
    wc = np.where(np.isfinite(pm), w[k_min] + frac[np.arange(kps.size), k_min] * (
        w[np.minimum(k_min + 1, w.size - 1)] - w[k_min]), np.nan)  # fmt: skip
    return gm, pm, wc


KP_GRID = np.logspace(-4.0, 4.0, 129)
#: Highest crossover, as wc times the period: 0.3 (Astrom & Wittenmark, Computer-Controlled
#: Systems, 3rd ed., sec. 8.2: wc h ~0.15-0.5 for a sampled loop designed as a continuous one).
WC_H_MAX = 0.3


def margins(
    resp: Responses, kp: float, ki: float
) -> tuple[float, float, float, str, dict[str, dict[str, float]]]:
    """(gain margin, phase margin deg, crossover Hz, worst load, per load) of kp + ki/s."""
    ti = kp / ki if ki > 0 else math.inf
    c1 = 1.0 + (1.0 / (1j * resp.w * ti) if math.isfinite(ti) else 0.0)
    per: dict[str, dict[str, float]] = {}
    worst, worst_score = "", math.inf
    gm_w, pm_w, fc_w = math.inf, math.inf, math.nan
    for plant, g in zip(resp.plants, resp.g, strict=True):
        l1 = g * c1
        gm, pm, wc = _plant_margins(np.abs(l1), _phase_deg(l1), resp.w, np.array([kp]))
        key = f"{plant.load}/{plant.direction}"
        fc = float(wc[0]) / (2 * math.pi)
        per[key] = {"gain_margin": float(gm[0]), "phase_margin_deg": float(pm[0]),
                    "crossover_hz": fc}  # fmt: skip
        score = min(float(gm[0]) / 2.0, float(pm[0]) / 45.0)
        if score < worst_score:
            worst, worst_score, fc_w = key, score, fc
        gm_w, pm_w = min(gm_w, float(gm[0])), min(pm_w, float(pm[0]))
    return gm_w, pm_w, fc_w, worst, per


def design_pi(
    plants: list[LoopPlant] | Responses, rate_hz: float, gm: float = 2.0, pm_deg: float = 45.0
) -> Design:
    """The PI of the largest ki meeting gm and pm_deg on every plant (module docstring)."""
    resp = plants if isinstance(plants, Responses) else Responses.of(plants, rate_hz)
    best = (0.0, 0.0)
    for ti in TI_GRID_S:
        ok = np.ones(KP_GRID.size, dtype=bool)
        for g in resp.g:
            l1 = g * _c1(resp.w, float(ti))
            mag1 = np.abs(l1)
            gm_k, pm_k, _ = _plant_margins(mag1, _phase_deg(l1), resp.w, KP_GRID)
            ok &= (gm_k >= gm) & (pm_k >= pm_deg)
            # no gain crossover above wc h = WC_H_MAX: the delay model of the sampling holds
            ok &= KP_GRID * float(np.max(mag1[resp.w > WC_H_MAX * rate_hz])) < 1.0
        # the largest acceptable kp (the acceptable set need not be one interval: the slow
        # sink's lag makes a low crossover poorly damped, a higher one is fine)
        good = np.flatnonzero(ok)
        top = int(good[-1]) if good.size else -1
        if top >= 0 and KP_GRID[top] / ti > best[1]:
            best = (float(KP_GRID[top]), float(KP_GRID[top] / ti))
    kp, ki = best
    gm_a, pm_a, fc, worst, per = margins(resp, kp, ki)
    return Design(kp, ki, gm_a, pm_a, fc, worst, per)


def step_response(
    plant: LoopPlant, kp: float, ki: float, step: float, duration_s: float, n: int = 101
) -> dict[str, list[float]]:
    """Closed-loop response of y and u to a setpoint step (linear, continuous, no delay, no
    saturation): t_s, y (measured variable, deviation), u (PID output, A)."""
    a, b, c = plant.a, plant.b, plant.c
    m = a.shape[0]
    acl = np.zeros((m + 1, m + 1))
    acl[:m, :m] = a - kp * np.outer(b, c)
    acl[:m, m] = ki * b
    acl[m, :m] = -c
    bcl = np.concatenate([kp * b, [1.0]])
    dt = duration_s / (n - 1)
    aug = np.zeros((m + 2, m + 2))
    aug[: m + 1, : m + 1] = acl
    aug[: m + 1, m + 1] = bcl * step
    e = expm(aug * dt)
    phi, gam = e[: m + 1, : m + 1], e[: m + 1, m + 1]
    x = np.zeros(m + 1)
    ys, us = [], []
    for _ in range(n):
        y = float(c @ x[:m])
        ys.append(y)
        us.append(kp * (step - y) + ki * float(x[m]))
        x = phi @ x + gam
    return {"t_s": [k * dt for k in range(n)], "y": ys, "u_a": us}


def step_figures(resp: dict[str, list[float]], step: float) -> dict[str, float]:
    """Overshoot (fraction of the step), 10-90 % rise time and 5 % settling time, s."""
    t = np.asarray(resp["t_s"])
    y = np.asarray(resp["y"]) / step
    over = max(0.0, float(np.max(y)) - 1.0)
    try:
        rise = (
            float(t[np.argmax(y >= 0.9)] - t[np.argmax(y >= 0.1)]) if np.any(y >= 0.9) else math.inf
        )
    except ValueError:
        rise = math.inf
    outside = np.flatnonzero(np.abs(y - 1.0) > 0.05)
    settle = (
        0.0
        if outside.size == 0
        else (math.inf if outside[-1] == y.size - 1 else float(t[outside[-1] + 1]))
    )
    return {"overshoot": over, "rise_s": rise, "settling_s": settle}
