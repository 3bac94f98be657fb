"""Transparency metrics of a run: how well the master reproduces what the slave meets.

A transparent thermal teleoperator makes the display's contact face follow the robot finger's and
the flux the finger gives the display equal the flux the robot gives the object (seed section II-C:
"the heat flux in the master part must equal the heat flux in the slave part"). These are measured
over the *contact windows* only (slave in contact: before contact the master is regulated to neutral
and the slave touches nothing, so there is nothing to be transparent to):

    temperature error  e_T(t) = T_display(t) - T_robot(t)                    [C]
    flux error         e_phi(t) = phi_master(t) - phi_slave(t)               [W]
    rms = sqrt(mean(e^2)) over all contact samples; max = max |e|

Inputs are equal-length 1-D sequences sampled at the loop rate (the simulator's CSV columns, or a
trial's recorded samples). With no contact sample the errors are NaN. `stable` means every
value in the contact windows is finite, the display stayed within a physically possible range
(-50..200 C), and the divergence detector (`divergence`) found nothing in any contact window.

Dynamics, per contact window, then over the run:

    lag_s       delay of the display's temperature behind the robot's that maximises the
                cross-correlation of their rates of change (first differences of 50 ms moving
                averages: the transients the seed says matter, not the slow drift; FFT, searched
                over +-MAX_LAG_S); > 0: the display follows. Mean over windows.
    settling_s  time from contact until |e_T| stays inside max(0.25 C, 10 % of its peak) to the
                end of the window; inf if it never does. Worst (largest) over windows.
    divergence  "" or the first reason found in the last 40 % of a window of at least 2 s: the
                display (50 ms moving average) still running away (|slope| > DRIFT_C_PER_S over the
                last 20 %), an oscillation (detrended std > 0.3 C with >= 6 zero crossings), or a
                growing swing / error (last 20 % more than 1.5x / 2x the 20 % before, > 1 C / 2 C).

Pure: imports numpy only (server.control is pure; import-linter contract).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: A display face outside this range means the numbers diverged, not that a finger felt it.
PLAUSIBLE_MIN_C = -50.0
PLAUSIBLE_MAX_C = 200.0


def contact_windows(contact: ArrayLike) -> list[tuple[int, int]]:
    """Index ranges [start, stop) where `contact` is true, in order."""
    c = np.asarray(contact).astype(bool)
    if c.size == 0:
        return []
    edges = np.diff(np.concatenate([[False], c, [False]]).astype(np.int8))
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)
    return [(int(a), int(b)) for a, b in zip(starts, stops, strict=True)]


def _rms(x: NDArray[np.float64]) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def _max_abs(x: NDArray[np.float64]) -> float:
    return float(np.max(np.abs(x))) if x.size else float("nan")


def transparency(
    t_s: Sequence[float] | ArrayLike,
    T_display_c: Sequence[float] | ArrayLike,
    T_robot_c: Sequence[float] | ArrayLike,
    phi_master_w: Sequence[float] | ArrayLike,
    phi_slave_w: Sequence[float] | ArrayLike,
    contact: Sequence[bool] | ArrayLike,
) -> dict[str, float | bool | int | str]:
    """RMS and max temperature and flux errors over the contact windows (module docstring).

    Keys: rms_temperature_error_c, max_temperature_error_c, rms_flux_error_w, max_flux_error_w,
    contact_windows (count), contact_s (total time in contact), lag_s, settling_s, divergence
    ("" or the reason), stable.
    """
    t = np.asarray(t_s, dtype=float)
    td = np.asarray(T_display_c, dtype=float)
    tr = np.asarray(T_robot_c, dtype=float)
    pm = np.asarray(phi_master_w, dtype=float)
    ps = np.asarray(phi_slave_w, dtype=float)
    c = np.asarray(contact).astype(bool)
    n = t.size
    for name, arr in (
        ("T_display_c", td),
        ("T_robot_c", tr),
        ("phi_master_w", pm),
        ("phi_slave_w", ps),
        ("contact", c),
    ):
        if arr.shape != (n,):
            raise ValueError(f"{name} has shape {arr.shape}, expected ({n},) like t_s")
    windows = contact_windows(c)
    e_t = (td - tr)[c]
    e_phi = (pm - ps)[c]
    dt = float(np.median(np.diff(t))) if n > 1 else 0.0
    finite = bool(np.all(np.isfinite(e_t)) and np.all(np.isfinite(e_phi)))
    in_range = bool(
        np.all(np.isfinite(td)) and np.all((td > PLAUSIBLE_MIN_C) & (td < PLAUSIBLE_MAX_C))
    )
    lags = [xcorr_lag(t[a:b], tr[a:b], td[a:b]) for a, b in windows if b - a >= 10]
    finite_lags = [x for x in lags if math.isfinite(x)]
    settles = [settling_time(t[a:b], td[a:b] - tr[a:b]) for a, b in windows]
    reason = ""
    if finite and in_range:
        for a, b in windows:
            reason = divergence(t[a:b], td[a:b], tr[a:b])
            if reason:
                break
    return {
        "rms_temperature_error_c": _rms(e_t),
        "max_temperature_error_c": _max_abs(e_t),
        "rms_flux_error_w": _rms(e_phi),
        "max_flux_error_w": _max_abs(e_phi),
        "contact_windows": len(windows),
        "contact_s": float(c.sum()) * dt,
        "lag_s": float(np.mean(finite_lags)) if finite_lags else float("nan"),
        "settling_s": max(settles) if settles else float("nan"),
        "divergence": reason if (finite and in_range) else "not finite or out of range",
        "stable": finite and in_range and not reason,
    }


MAX_LAG_S = 2.0
DRIFT_C_PER_S = 0.5


def xcorr_lag(t_s: ArrayLike, reference: ArrayLike, follower: ArrayLike) -> float:
    """Delay [s] of `follower` behind `reference` maximising the cross-correlation of their rates.

    Both are smoothed (50 ms moving average) and differenced; c[k] = sum_n f'[n + k] r'[n] by
    zero-padded FFT, k within +-MAX_LAG_S (and less than half the record). NaN if a signal is
    constant or the record is too short.
    """
    t = np.asarray(t_s, dtype=float)
    if t.size < 8:
        return float("nan")
    dt = float(np.median(np.diff(t)))
    w = max(1, min(round(0.05 / dt), t.size // 4))
    kernel = np.ones(w) / w
    r = np.diff(np.convolve(np.asarray(reference, dtype=float), kernel, mode="valid"))
    f = np.diff(np.convolve(np.asarray(follower, dtype=float), kernel, mode="valid"))
    n = r.size
    r = r - r.mean()
    f = f - f.mean()
    if not (np.any(r) and np.any(f)):
        return float("nan")
    max_k = max(1, min(int(MAX_LAG_S / dt), n // 2))
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    c = np.fft.irfft(np.fft.rfft(f, nfft) * np.conj(np.fft.rfft(r, nfft)), nfft)
    lags = np.concatenate([np.arange(0, max_k + 1), np.arange(-max_k, 0)])
    vals = np.concatenate([c[: max_k + 1], c[nfft - max_k :]])
    return float(lags[int(np.argmax(vals))] * dt)


def settling_time(t_s: ArrayLike, error: ArrayLike) -> float:
    """Seconds from the first sample until |error| stays within max(0.25, 0.1 peak) to the end."""
    t = np.asarray(t_s, dtype=float)
    e = np.abs(np.asarray(error, dtype=float))
    if e.size == 0:
        return float("nan")
    band = max(0.25, 0.1 * float(np.max(e)))
    outside = np.flatnonzero(e > band)
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    if last == e.size - 1:
        return float("inf")
    return float(t[last + 1] - t[0])


def divergence(t_s: ArrayLike, display_c: ArrayLike, robot_c: ArrayLike) -> str:
    """The divergence detector (module docstring): "" when the window looks stable."""
    t = np.asarray(t_s, dtype=float)
    td = np.asarray(display_c, dtype=float)
    e = td - np.asarray(robot_c, dtype=float)
    if t.size < 20 or t[-1] - t[0] < 2.0:
        return ""
    dt = float(np.median(np.diff(t)))
    w = max(1, round(0.05 / dt))
    smooth = np.convolve(td, np.ones(w) / w, mode="valid")
    ts = t[w - 1 :]
    m = smooth.size
    a, b = int(0.6 * m), int(0.8 * m)
    seg_a, seg_b = smooth[a:b], smooth[b:]
    if seg_a.size < 4 or seg_b.size < 4:
        return ""
    slope_b = float(np.polyfit(ts[b:] - ts[b], seg_b, 1)[0])
    if abs(slope_b) > DRIFT_C_PER_S:
        return f"drift: display still moving at {slope_b:+.2f} C/s at the end of contact"
    tail_t, tail = ts[a:] - ts[a], smooth[a:]
    resid = tail - np.polyval(np.polyfit(tail_t, tail, 1), tail_t)
    crossings = int(np.count_nonzero(np.diff(np.signbit(resid))))
    if float(np.std(resid)) > 0.3 and crossings >= 6:
        return f"oscillation: {np.std(resid):.2f} C rms, {crossings} crossings"
    ptp_a, ptp_b = float(np.ptp(resid[: b - a])), float(np.ptp(resid[b - a :]))
    if ptp_b > 1.0 and ptp_b > 1.5 * ptp_a:
        return f"growing swing: {ptp_a:.2f} C -> {ptp_b:.2f} C"
    ea, eb = float(np.max(np.abs(e[a:b]))), float(np.max(np.abs(e[b:])))
    if eb > 2.0 and eb > 2.0 * ea:
        return f"growing error: {ea:.2f} C -> {eb:.2f} C"
    return ""
