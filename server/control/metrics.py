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
trial's recorded samples). With no contact sample the errors are NaN. `stable` here means every
value in the contact windows is finite and the display stayed within a physically possible range
(-50..200 C); the divergence detector refines it.

Pure: imports numpy only (server.control is pure; import-linter contract).
"""

from __future__ import annotations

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
) -> dict[str, float | bool | int]:
    """RMS and max temperature and flux errors over the contact windows (module docstring).

    Keys: rms_temperature_error_c, max_temperature_error_c, rms_flux_error_w, max_flux_error_w,
    contact_windows (count), contact_s (total time in contact), stable.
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
    return {
        "rms_temperature_error_c": _rms(e_t),
        "max_temperature_error_c": _max_abs(e_t),
        "rms_flux_error_w": _rms(e_phi),
        "max_flux_error_w": _max_abs(e_phi),
        "contact_windows": len(windows),
        "contact_s": float(c.sum()) * dt,
        "stable": finite and in_range,
    }
