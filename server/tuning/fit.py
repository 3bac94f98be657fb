"""Least-squares fit of one side's stack model (sidemodel.py) to an excitation recording.

Unknowns: the twelve physical parameters as z = ln(theta / theta_start) (positive by
construction; z's standard error is the relative one), started from the datasheet/nominal values
(`PlantConfig()`: Table I module, the stack's defaults), five nuisance temperatures (ambient
and the initial state, started from the first readings) and the command latency (0..0.9 tick:
a serial link applies a new level ~1 ms into the step, sidemodel.py). Residuals: every reading
(face, plate, flux, voltage) minus the model's, each divided by that channel's noise sigma,
estimated from the recording itself (MAD of second differences, floored at the converter's
resolution: 0.005 C, 1e-4 W, 1 mV). `scipy.optimize.least_squares` (trust-region reflective,
bounds z in +-ln 4) with the Jacobian by forward differences computed as one batch
(sidemodel.simulate).

Uncertainty: the Gauss-Newton covariance s^2 (J^T J)^-1 at the optimum (s^2 the weighted residual
variance) - the Cramer-Rao bound for white Gaussian noise of the estimated sigmas. `stderr_rel`
is its square root per parameter. `usable` is False, with the reasons, when the weighted rms
residual exceeds 2 (the model does not explain the data to twice the noise) or a parameter the
loops depend on (module, face plate, sensor layer) has a relative standard error above 10 %.

Pure: numpy and scipy only (and drivers.sim for the start values).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from drivers.sim.assembly import PlantConfig
from drivers.sim.station import plant_values
from server.tuning.sidemodel import NUISANCE, OUTPUTS, PARAMS, FloatArray, current_levels, simulate

#: Resolution floors of the noise estimate per output (face C, plate C, flux W, voltage V).
NOISE_FLOOR = (0.005, 0.005, 1e-4, 1e-3)
#: Parameters the loops' dynamics depend on: a poor estimate of one of these makes the model
#: unusable for tuning (the sink's slow pole and the convection only shift the bias).
CRITICAL = (
    "seebeck_v_per_k",
    "resistance_ohm",
    "conductance_w_per_k",
    "face_plate_capacity_j_per_k",
    "sensor_capacity_j_per_k",
    "sensor_conductance_w_per_k",
    "flux_gain",
)
MAX_RMS = 2.0
MAX_CRITICAL_STDERR = 0.10
Z_BOUND = math.log(4.0)


def noise_sigma(y: FloatArray, floor: float) -> float:
    d2 = np.diff(np.asarray(y, dtype=float), 2)
    if d2.size < 4:
        return floor
    mad = float(np.median(np.abs(d2 - np.median(d2))))
    return max(floor, 1.4826 * mad / math.sqrt(6.0))


@dataclass
class SideFit:
    """One side's estimates (`values`, PARAMS names), their relative standard errors, the fit's
    quality and, when not `usable`, why."""

    side: str
    values: dict[str, float]
    stderr_rel: dict[str, float]
    nuisance: dict[str, float]
    noise: dict[str, float]
    rms_weighted: dict[str, float]
    usable: bool
    reasons: list[str] = field(default_factory=list)
    iterations: int = 0

    def as_dict(self) -> dict[str, object]:
        return {
            "values": self.values,
            "stderr_rel": self.stderr_rel,
            "nuisance": self.nuisance,
            "noise": self.noise,
            "rms_weighted": self.rms_weighted,
            "usable": self.usable,
            "reasons": self.reasons,
            "iterations": self.iterations,
        }


def fit_side(
    side: str,
    data: dict[str, FloatArray],
    rate_hz: float,
    *,
    start: dict[str, float] | None = None,
    decimate: int = 1,
) -> SideFit:
    """Fit one side (`data`: SideRecord.arrays()); `start` defaults to PlantConfig()'s values."""
    theta0 = dict(plant_values(PlantConfig()))
    if start:
        theta0.update(start)
    base = np.array([theta0[p] for p in PARAMS])
    sign = 1.0 if side == "master" else -1.0
    step = max(1, int(decimate))
    cur = np.asarray(data["current_a"], dtype=float)[::step]
    meas = np.stack(
        [
            np.asarray(data["face_c"], dtype=float)[::step],
            np.asarray(data["plate_c"], dtype=float)[::step],
            np.asarray(data["flux_w"], dtype=float)[::step],
            np.asarray(data["voltage_v"], dtype=float)[::step],
        ],
        axis=1,
    )
    dt = step / rate_hz
    # The current a reading reports was held since the previous reading; with decimation the
    # current of the step into sample k is the one reported at the last tick before it.
    full = np.asarray(data["current_a"], dtype=float)
    held = full[np.minimum(np.arange(len(cur)) * step, len(full) - 1)]
    levels, level_of = current_levels(held)
    sigma = np.array([noise_sigma(meas[:, j], NOISE_FLOOR[j]) for j in range(4)])
    f0, p0 = float(meas[0, 0]), float(meas[0, 1])
    nuis0 = np.array([p0, f0, f0, p0, p0, 0.0])
    n_z = len(PARAMS)

    def thetas(v: FloatArray) -> FloatArray:
        return np.concatenate([base * np.exp(v[:n_z]), v[n_z:]])

    def residual_of(sim: FloatArray) -> FloatArray:
        return ((sim - meas[None]) / sigma[None, None, :]).reshape(sim.shape[0], -1)

    def fun(v: FloatArray) -> FloatArray:
        sim = simulate(thetas(v)[None], levels, level_of, cur, dt, sign)
        return residual_of(sim)[0]

    def jac(v: FloatArray) -> FloatArray:
        h = np.where(np.arange(v.size) < n_z, 1e-5, 1e-4)
        h[-1] = 1e-2 * dt  # latency_s
        rows = [thetas(v)]
        for j in range(v.size):
            w = v.copy()
            w[j] += h[j]
            rows.append(thetas(w))
        res = residual_of(simulate(np.array(rows), levels, level_of, cur, dt, sign))
        return ((res[1:] - res[0][None]) / h[:, None]).T

    v0 = np.concatenate([np.zeros(n_z), nuis0])
    lo = np.concatenate([np.full(n_z, -Z_BOUND), nuis0 - 30.0])
    hi = np.concatenate([np.full(n_z, Z_BOUND), nuis0 + 30.0])
    lo[-1], hi[-1] = 0.0, 0.9 * dt  # the command latency, s
    sol = least_squares(fun, v0, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac",
                        max_nfev=60, xtol=1e-10, ftol=1e-10)  # fmt: skip
    r = sol.fun.reshape(-1, 4)
    rms = np.sqrt(np.mean(r * r, axis=0))
    dof = max(1, r.size - sol.x.size)
    s2 = float(np.sum(r * r)) / dof
    jtj = sol.jac.T @ sol.jac
    try:
        cov = np.linalg.pinv(jtj) * s2
        stderr = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        stderr = np.full(sol.x.size, math.inf)
    theta = thetas(sol.x)
    values = {p: float(theta[i]) for i, p in enumerate(PARAMS)}
    err = {p: float(stderr[i]) for i, p in enumerate(PARAMS)}
    reasons = []
    total = float(math.sqrt(np.mean(r * r)))
    if total > MAX_RMS:
        reasons.append(
            f"rms residual {total:.2f} x noise (> {MAX_RMS:g}): the stack model does not "
            "explain this side's response"
        )
    for p in CRITICAL:
        if not err[p] <= MAX_CRITICAL_STDERR:
            reasons.append(f"{p} is poorly determined (+-{100 * err[p]:.0f} %)")
    at_bound = [p for i, p in enumerate(PARAMS) if abs(abs(sol.x[i]) - Z_BOUND) < 1e-6]
    for p in at_bound:
        reasons.append(f"{p} hit the search bound (x4 or /4 of its start value)")
    return SideFit(
        side=side,
        values=values,
        stderr_rel=err,
        nuisance={name: float(theta[len(PARAMS) + i]) for i, name in enumerate(NUISANCE)},
        noise={name: float(sigma[j]) for j, name in enumerate(OUTPUTS)},
        rms_weighted={name: float(rms[j]) for j, name in enumerate(OUTPUTS)},
        usable=not reasons,
        reasons=reasons,
        iterations=int(sol.nfev),
    )
