"""One side's stack, finger off and nothing touched: the gray-box model `identify-plant` fits.

The simulator's stack (drivers/sim/assembly.py, plant.py) with its load removed: four nodes,
the flux sensor's copper layer s (its thermocouple is the face reading), the Peltier's face plate
f, its sink-side plate h (the plate thermocouple) and the heat sink k; the layer loses heat to the
air by free convection when nothing touches it. Energy balances (network.py eq. 1 with the
Peltier terms of peltier.py eqs. 1-2, I > 0 cooling the face, temperatures in K in alpha I T):

    C_s dTs/dt = g_conv (Ta - Ts) - g_s (Ts - Tf)
    C_f dTf/dt = g_s (Ts - Tf) - K (Tf - Th) - alpha I Tf + I^2 R / 2
    C_h dTh/dt = K (Tf - Th) - g_hk (Th - Tk) + alpha I Th + I^2 R / 2
    C_k dTk/dt = g_hk (Th - Tk) - g_ka (Tk - Ta)

and the readings: face = Ts, plate = Th, flux = sign * gain * g_s (Ts - Tf) (sign +1 on the
master: finger -> display; -1 on the slave: robot -> object, drivers/base.py) and the terminal
voltage V = alpha (Th - Tf) + I R (peltier.py eq. 3). With the current held over a sample the
model is linear in the state (the alpha I T terms on the diagonal, as Plant.run_held), so each
sample is one exact ZOH step (network.py eq. 2, Van Loan 1978) with the matrix of its current
level; parameter sets are simulated in a batch (one time loop for a whole Jacobian).

Parameter names are drivers/sim/station.py's PLANT_KEYS, so a fit is a station profile as is.
Pure: numpy and scipy only.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

FloatArray = NDArray[np.float64]

KELVIN = 273.15

#: The physical parameters, in vector order (station.py PLANT_KEYS).
PARAMS: tuple[str, ...] = (
    "seebeck_v_per_k",
    "resistance_ohm",
    "conductance_w_per_k",
    "face_plate_capacity_j_per_k",
    "sink_plate_capacity_j_per_k",
    "plate_to_sink_w_per_k",
    "sink_capacity_j_per_k",
    "sink_to_ambient_w_per_k",
    "sensor_capacity_j_per_k",
    "sensor_conductance_w_per_k",
    "flux_gain",
    "convection_w_per_k",
)
#: Nuisance parameters after them: ambient, then the initial Ts, Tf, Th, Tk, all deg C.
#: and the command latency, s: a new level reaches the module `latency_s` into the step (a serial
#: link's ~1 ms; 0 on the simulator), the previous level held until then.
NUISANCE: tuple[str, ...] = (
    "ambient_c", "sensor0_c", "face0_c", "plate0_c", "sink0_c", "latency_s",
)  # fmt: skip
OUTPUTS: tuple[str, ...] = ("face_temp_c", "plate_temp_c", "flux_w", "voltage_v")

_P = {name: k for k, name in enumerate(PARAMS)}


def _step_matrix(theta: FloatArray, current_a: float, dt_s: float) -> FloatArray:
    """[Phi | Gamma] (4 x 6) of one held-current step; inputs u = (Ta, 1)."""
    al, r, kk, cf, ch, ghk, ck, gka, cs, gs, _gain, gc = theta[:12]
    i = current_a
    a = np.array(
        [
            [-(gc + gs) / cs, gs / cs, 0.0, 0.0],
            [gs / cf, -(gs + kk + al * i) / cf, kk / cf, 0.0],
            [0.0, kk / ch, -(kk + ghk - al * i) / ch, ghk / ch],
            [0.0, 0.0, ghk / ck, -(ghk + gka) / ck],
        ]
    )
    joule = 0.5 * i * i * r
    b = np.array(
        [
            [gc / cs, 0.0],
            [0.0, (joule - al * i * KELVIN) / cf],
            [0.0, (joule + al * i * KELVIN) / ch],
            [gka / ck, 0.0],
        ]
    )
    aug = np.zeros((6, 6))
    aug[:4, :4] = a
    aug[:4, 4:] = b
    return expm(aug * dt_s)[:4, :]


def simulate(
    thetas: FloatArray,
    levels_a: Sequence[float],
    level_of_step: NDArray[np.intp],
    current_a: FloatArray,
    dt_s: float,
    flux_sign: float,
) -> FloatArray:
    """Readings (P, N, 4) for P parameter rows (PARAMS + NUISANCE) over N samples.

    Sample k's state comes from step k-1 with the current level `level_of_step[k]` (the current
    a reading reports is the one held since the previous reading); `current_a[k]` enters the
    voltage of sample k.
    """
    th = np.atleast_2d(np.asarray(thetas, dtype=float))
    n_p = th.shape[0]
    n = current_a.shape[0]
    n_l = len(levels_a)
    # step k-1 -> k: the previous level for latency_s, then the new one (pairs in the data only)
    prev = np.concatenate([level_of_step[:1], level_of_step[:-1]])
    pair_of_step = prev * n_l + level_of_step
    pairs = np.unique(pair_of_step)
    mats = np.empty((n_p, n_l * n_l, 4, 6))
    for p in range(n_p):
        lat = float(np.clip(th[p, 17], 0.0, dt_s)) if th.shape[1] > 17 else 0.0
        full = {j: _step_matrix(th[p], levels_a[j], dt_s) for j in range(n_l)}
        for pair in pairs:
            a, b = divmod(int(pair), n_l)
            if a == b or lat <= 0.0:
                mats[p, pair] = full[b]
                continue
            m1 = _step_matrix(th[p], levels_a[a], lat)
            m2 = _step_matrix(th[p], levels_a[b], dt_s - lat)
            phi = m2[:, :4] @ m1[:, :4]
            mats[p, pair] = np.hstack([phi, m2[:, :4] @ m1[:, 4:] + m2[:, 4:]])
    u = np.stack([th[:, 12], np.ones(n_p)], axis=1)  # (P, 2)
    x = th[:, 13:17].copy()  # (P, 4)
    states = np.empty((n, n_p, 4))
    states[0] = x
    rows = np.arange(n_p)
    for k in range(1, n):
        m = mats[rows, pair_of_step[k]]  # (P, 4, 6)
        x = np.einsum("pij,pj->pi", m[:, :, :4], x) + np.einsum("pij,pj->pi", m[:, :, 4:], u)
        states[k] = x
    states = states.transpose(1, 0, 2)  # (P, N, 4)
    al = th[:, _P["seebeck_v_per_k"]][:, None]
    r = th[:, _P["resistance_ohm"]][:, None]
    gs = th[:, _P["sensor_conductance_w_per_k"]][:, None]
    gain = th[:, _P["flux_gain"]][:, None]
    ts, tf, thp = states[:, :, 0], states[:, :, 1], states[:, :, 2]
    out = np.empty((n_p, n, 4))
    out[:, :, 0] = ts
    out[:, :, 1] = thp
    out[:, :, 2] = flux_sign * gain * gs * (ts - tf)
    out[:, :, 3] = al * (thp - tf) + current_a[None, :] * r
    return out


def current_levels(
    current_a: FloatArray, resolution_a: float = 0.01
) -> tuple[list[float], NDArray[np.intp]]:
    """The distinct held currents (rounded to `resolution_a`) and each sample's level index."""
    q = np.round(np.asarray(current_a, dtype=float) / resolution_a).astype(np.int64)
    uniq, index = np.unique(q, return_inverse=True)
    return [float(v) * resolution_a for v in uniq], index.astype(np.intp)
