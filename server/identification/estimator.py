"""Effusivity and initial surface temperature of a touched object, from the slave's contact
transient.

The physics. Once the robot finger touches an object, the object is (for the first second, and for
everything but thin metal) a semi-infinite solid at an unknown uniform temperature T0. Duhamel's
theorem gives its surface temperature from the flux q_o(t) into it exactly (Carslaw & Jaeger 1959,
sec. 2.9; the constant-flux case is T = T0 + 2 q0 sqrt(t/pi) / e):

    T_surface(t) = T0 + w A[q_o](t),   A[q](t) = (1/sqrt(pi)) int_0^t q(tau)/sqrt(t - tau) dtau,
    w = 1/e.                                                                                   (1)

The slave's thermocouple sits in the flux sensor's copper layer (seed sec. II-E), a series
resistance R from the object's surface (the interface; seed eq. 11, phi_s = (T_s - T_o)/R_s), and
the thermopile measures the flux m(t) *into* that layer from the Peltier face, so the layer's heat
storage c (J/m^2 K) sits between what is measured and what enters the object:

    y(t) = T0 + R q_o(t) + w A[q_o](t),      c dy/dt = m(t) - q_o(t).                        (2)

(2) is the 1-D contact model: driven by the measured m(t), it predicts the face temperature y(t)
for given (T0, R, w); nothing about the finger's drive enters, so it holds in open loop, in every
coupling scheme and at every loop rate. With c = 0 it is the interface-resistance problem whose
constant-face solution is q(t) = h dT exp(b^2 t) erfc(b sqrt t), h = 1/R, b = h/e (REFERENCES
sec. 1); with w = 0 it is an RC circuit. The tests check both limits against their closed forms.

The fit. y is linear in T0 and, for given (R, w), computed by a forward recursion over the binned
samples (trapezoidal in (2b), piecewise-linear q_o in (2a), exact Duhamel weights). Output-error
least squares with Gaussian priors on T0 and R (R from the station calibration): T0 is profiled out
in closed form, (R, log w) found by a coarse vectorised grid and then Levenberg-Marquardt, within
the caller's `budget.Budget` (evaluations and deadline: it stops at its best point so far).
The uncertainty is the Laplace (Gauss-Newton) one, inflated by the residual chi^2 when the fit is
worse than the noise. For a finger held at constant temperature on a low-effusivity object only
e dT is seen: the posterior then honestly widens (the classifier spreads its probabilities).

Units: SI, temperatures in C, flux density in W/m^2 (the board's `flux_w` divided by the sensor
area), resistance in m^2 K/W, effusivity in W s^0.5 m^-2 K^-1. Imports numpy, scipy.linalg,
threadpoolctl (one BLAS thread per fit) and, within the package, budget.py, profile.py and
errors.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg.lapack import dtrtrs as _dtrtrs
from threadpoolctl import ThreadpoolController

from server.identification.budget import Budget, unlimited
from server.identification.errors import InvalidArgument
from server.identification.profile import (
    PROFILE_ABOVE,
    PROFILE_COARSE_EVALUATIONS,
    profile_log_e,
)

FloatArray = NDArray[np.float64]


class IdentificationError(InvalidArgument):
    """The contact data cannot support an estimate (too short, non-finite, no contact...)."""


#: Heat capacity per area of the flux sensor's copper layer, J/(m^2 K): 100 um of copper,
#: rho c = 8933 * 385 J/(m^3 K) (Incropera Table A.1). The CAPTEC sensor of the seed (sec. II-E)
#: carries its thermocouple in that layer.
COPPER_LAYER_J_PER_M2K = 8933.0 * 385.0 * 100e-6


@dataclass(frozen=True, slots=True)
class SensorModel:
    """What the estimator must know of the slave's sensing chain (fitted by `calibration`).

    `area_m2`: contact area the flux sensor reports over (15 x 15 mm in the seed, sec. II-E).
    `flux_gain`: multiplies the reported flux (a sensitivity error of the sensor).
    `layer_capacity_j_m2k`: heat capacity per area between thermopile and object (eq. 2b).
    `r_series_m2k_w`, `r_series_sd_m2k_w`: prior mean and spread of the resistance between the
    thermocouple's layer and the object's surface (the interface: 1e-4..3e-3 m^2 K/W, REFERENCES 1).
    The prior is log-normal (`r_log_prior`): a resistance is positive and spreads by factors, and
    a Gaussian one leaves R -> 0 open, where a face held at one temperature is "explained" as a
    perfect sink at that temperature (any flux, no temperature change).
    `temp_prior_c`, `temp_prior_sd_c`: prior on the object's initial temperature (broad).
    `noise_floor_c`: model error added in quadrature to the measured noise, per binned point.
    `switch_delay_s`: how long after the touch the contact switch reports it (its debounce).
    `rel_floor`: relative error of e the model itself carries, added in quadrature to the fit's.
    1 %: on noise-free simulator contacts the fit is typically within 0.3-0.8 %; with it the
    reported uncertainty is calibrated on the bench's held-out contacts (median |log(e_hat/e)| /
    sd = 0.57-0.64, a Gaussian's 0.67; with 3 % it was 0.41-0.43, twice too cautious).
    """

    area_m2: float = 15e-3 * 15e-3
    flux_gain: float = 1.0
    layer_capacity_j_m2k: float = COPPER_LAYER_J_PER_M2K
    r_series_m2k_w: float = 1e-3
    r_series_sd_m2k_w: float = 1e-3
    temp_prior_c: float = 25.0
    temp_prior_sd_c: float = 12.0
    noise_floor_c: float = 1e-3
    switch_delay_s: float = 2e-3
    rel_floor: float = 0.01

    @property
    def r_log_prior(self) -> tuple[float, float]:
        """(median log R, sd of log R) of the R prior: centred on `r_series_m2k_w`, with the
        log-normal's spread for that mean and sd, sqrt(log(1 + (sd/mean)^2))."""
        mean = max(self.r_series_m2k_w, 1e-6)
        return math.log(mean), math.sqrt(math.log1p((self.r_series_sd_m2k_w / mean) ** 2))

    def __post_init__(self) -> None:
        for name in ("area_m2", "flux_gain", "r_series_sd_m2k_w", "temp_prior_sd_c"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"SensorModel.{name} must be a positive number, got {value!r}")
        for name in (
            "layer_capacity_j_m2k",
            "noise_floor_c",
            "switch_delay_s",
            "r_series_m2k_w",
            "rel_floor",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"SensorModel.{name} must be >= 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class Window:
    """Which part of the transient to fit, in seconds after contact.

    Skipping the first tens of ms keeps out the switch's timing jitter and the unresolved start.
    `bin_s` averages raw samples into bins, so a 1 kHz and a 100 Hz loop give the fit about the
    same number of points (and the fit costs the same).
    """

    skip_s: float = 0.03
    end_s: float = 1.0
    bin_s: float = 0.01

    def __post_init__(self) -> None:
        if not (0 <= self.skip_s < self.end_s and self.bin_s > 0):
            raise ValueError(f"bad window {self!r}: need 0 <= skip_s < end_s and bin_s > 0")


@dataclass(frozen=True, slots=True)
class Noise:
    """Per-sample noise of the face temperature (C) and flux density (W/m^2)."""

    temp_c: float
    flux_w_m2: float

    @classmethod
    def from_precontact(
        cls, face_temp_c: ArrayLike, flux_w: ArrayLike, model: SensorModel
    ) -> Noise:
        """Estimate from samples before contact: std of first differences / sqrt 2 (drift-proof)."""
        temp = np.asarray(face_temp_c, dtype=float)
        flux = np.asarray(flux_w, dtype=float) * model.flux_gain / model.area_m2
        if temp.size < 5:
            return cls(temp_c=0.02, flux_w_m2=5.0)
        return cls(
            temp_c=max(float(np.std(np.diff(temp)) / math.sqrt(2.0)), 1e-4),
            flux_w_m2=float(np.std(np.diff(flux)) / math.sqrt(2.0)),
        )


@dataclass(frozen=True, slots=True)
class EffusivityEstimate:
    """The posterior of one contact. `w` = 1/e, approximately Gaussian: `w_mean`, `w_sd`."""

    w_mean: float
    w_sd: float
    temp_c: float  # object's initial surface temperature
    temp_sd_c: float
    r_series_m2k_w: float
    rms_residual_c: float
    chi2_per_dof: float
    n_points: int
    after_s: float  # end of the data used, s after contact
    #: For a broad posterior (sd(log e) > PROFILE_ABOVE), its profile: log e on a grid and
    #: chi^2 minimised over R and T0 there, less its minimum (see `profile_log_e`). None else.
    profile_log_e: FloatArray | None = None
    profile_dchi2: FloatArray | None = None
    #: Forward-model evaluations this fit spent (`budget.Budget`'s unit), and whether its budget
    #: stopped it before it converged (LM's best point so far, or a profile left coarser).
    evaluations: int = 0
    cut: bool = False

    @property
    def effusivity(self) -> float:
        """Point estimate 1/w, W s^0.5 m^-2 K^-1."""
        return 1.0 / self.w_mean if self.w_mean > 0 else math.inf

    @property
    def effusivity_interval(self) -> tuple[float, float]:
        """Approximate 68 % interval of e, from the +-1 sd interval of log w."""
        if not self.w_mean > 0:
            return (math.inf, math.inf)
        f = math.exp(self.relative_uncertainty)
        return (self.effusivity / f, self.effusivity * f)

    @property
    def relative_uncertainty(self) -> float:
        """sd(e)/e to first order, = sd(w)/w."""
        return self.w_sd / self.w_mean if self.w_mean > 0 else math.inf


def duhamel_matrix(tau_s: FloatArray) -> FloatArray:
    """Matrix W with A[q](tau_n) = (W @ q)_n, nodes tau_0 = 0 < tau_1 < ... (s after contact).

    q is piecewise linear between the nodes; each segment is integrated exactly against the kernel
    1/sqrt(pi (t - tau)). With s = t - tau on a segment [ta, tb]:
    int dtau/sqrt(s) = 2 (sqrt sa - sqrt sb), int sqrt(s) dtau = 2/3 (sa^1.5 - sb^1.5).
    Row 0 is zero (A[q](0) = 0). The matrix is lower triangular.
    """
    tau = np.asarray(tau_s, dtype=float)
    if tau.ndim != 1 or tau.size < 2 or tau[0] != 0 or np.any(np.diff(tau) <= 0):
        raise IdentificationError("nodes must start at 0 and increase strictly")
    t = tau[:, None]
    ta = tau[:-1][None, :]
    tb = tau[1:][None, :]
    active = tb <= t + 1e-15
    sa = np.where(active, t - ta, 0.0)
    sb = np.where(active, np.maximum(t - tb, 0.0), 0.0)
    i0 = 2.0 * (np.sqrt(sa) - np.sqrt(sb))
    j1 = (2.0 / 3.0) * (sa**1.5 - sb**1.5)
    h = tb - ta
    w = np.zeros((tau.size, tau.size))
    w[:, :-1] += (j1 - sb * i0) / h  # each segment's weight on its left node
    w[:, 1:] += (sa * i0 - j1) / h  # and on its right node
    return w / math.sqrt(math.pi)


def model_nodes(
    end_s: float, first_s: float = 5e-4, ratio: float = 1.2, max_s: float = 0.01
) -> FloatArray:
    """The model's own time grid: 0, then steps growing from `first_s` to `max_s` (s).

    The transient right after contact is fast (the interface time constant (e R)^2 is ~10 ms
    for wood on a 2e-4 m^2 K/W interface), so the model is resolved there more finely than any
    loop samples it; the data are compared with the model at their own times (`ContactData`).
    """
    nodes = [0.0]
    h = first_s
    while nodes[-1] < end_s - 1e-12:
        nodes.append(min(nodes[-1] + h, end_s))
        h = min(h * ratio, max_s)
    return np.asarray(nodes)


@dataclass(frozen=True, slots=True)
class ContactData:
    """One contact ready for the fit.

    The model runs on `tau_s` (node 0 = the contact instant) driven by the measured flux
    interpolated there (`flux_w_m2`; node 0 extrapolated from just before contact). The data are
    the face temperatures averaged into bins (`bin_temp_c`, `bin_counts`, at `bin_tau_s`); `to_bins`
    averages the model, interpolated at each raw sample's time, exactly the same way.
    """

    tau_s: FloatArray
    temp0_c: float
    flux_w_m2: FloatArray
    duhamel: FloatArray
    bin_tau_s: FloatArray
    bin_temp_c: FloatArray
    bin_counts: FloatArray
    bin_offset_c: FloatArray  # the pre-contact trend, for data before the touch (else 0)
    to_bins: FloatArray
    diff_op: FloatArray  # D: divided difference between consecutive nodes (row 0 zero)
    mean_op: FloatArray  # M: two-point mean (row 0 zero)
    diff_duhamel: FloatArray  # D @ duhamel


def bin_contact(
    time_s: ArrayLike,
    face_temp_c: ArrayLike,
    flux_w: ArrayLike,
    contact_time_s: float,
    window: Window,
    model: SensorModel,
    history_end_s: float | None = None,
) -> ContactData:
    """Prepare one contact: samples after `contact_time_s` up to `window.end_s`; the 0.1 s before
    it (if given) fix the face temperature and flux at the contact instant (linear extrapolation).

    `history_end_s` (<= contact_time_s) ends that history earlier: the samples between it and the
    contact become data predicted by the history's trend, so contacts tried at different instants
    after `history_end_s` are scored on the same samples (`online` uses it to time the touch).
    """
    t = np.asarray(time_s, dtype=float)
    temp = np.asarray(face_temp_c, dtype=float)
    flux = np.asarray(flux_w, dtype=float)
    if not (t.shape == temp.shape == flux.shape) or t.ndim != 1:
        raise IdentificationError("time, temperature and flux must be 1-D arrays of one length")
    q = flux * model.flux_gain / model.area_m2
    hist_end = contact_time_s if history_end_s is None else min(history_end_s, contact_time_s)
    after = (t > contact_time_s) & (t <= contact_time_s + window.end_s + 1e-12)
    before = (t <= hist_end) & (t > hist_end - 0.1)
    gap = (t > hist_end) & (t <= contact_time_s)
    if not np.all(np.isfinite(temp[after | before]) & np.isfinite(q[after | before])):
        raise IdentificationError("non-finite samples around contact")
    tau = t[after] - contact_time_s
    if tau.size < 3:
        raise IdentificationError("fewer than 3 samples after contact")
    if np.any(np.diff(tau) <= 0):
        raise IdentificationError("sample times must increase strictly")
    gap_tau = t[gap] - contact_time_s
    if int(before.sum()) >= 3:
        tb = t[before] - contact_time_s
        trend_y = np.polyfit(tb, temp[before], 1)
        y0 = float(np.polyval(trend_y, 0.0))
        m0 = float(np.polyval(np.polyfit(tb, q[before], 1), 0.0))
        gap_pred = np.polyval(trend_y, gap_tau)
    else:  # no history: take the first sample after contact (less accurate)
        y0, m0 = float(temp[after][0]), float(q[after][0])
        gap_tau, gap_pred = gap_tau[:0], gap_tau[:0]
    if model.layer_capacity_j_m2k <= 0:
        # Without a layer the measured flux jumps at contact: its right limit is the first sample.
        m0 = float(q[after][0])
    nodes = model_nodes(float(tau[-1]))
    flux_nodes = np.interp(nodes, np.concatenate(([0.0], tau)), np.concatenate(([m0], q[after])))
    idx = np.floor(tau / window.bin_s - 1e-9).astype(int)
    _, inverse, counts = np.unique(idx, return_inverse=True, return_counts=True)
    # Linear-interpolation weights of each raw sample on the model nodes, averaged per bin.
    k = np.clip(np.searchsorted(nodes, tau, side="right") - 1, 0, nodes.size - 2)
    frac = (tau - nodes[k]) / (nodes[k + 1] - nodes[k])
    to_bins = np.zeros((counts.size, nodes.size))
    np.add.at(to_bins, (inverse, k), 1.0 - frac)
    np.add.at(to_bins, (inverse, k + 1), frac)
    to_bins /= counts[:, None]
    n = nodes.size
    h = np.diff(nodes)
    k = np.arange(1, n)
    diff_op = np.zeros((n, n))
    diff_op[k, k] = 1.0 / h
    diff_op[k, k - 1] = -1.0 / h
    mean_op = np.zeros((n, n))
    mean_op[k, k] = 0.5
    mean_op[k, k - 1] = 0.5
    duhamel = duhamel_matrix(nodes)
    ng = gap_tau.size
    return ContactData(
        tau_s=nodes,
        temp0_c=y0,
        flux_w_m2=flux_nodes,
        duhamel=duhamel,
        bin_tau_s=np.concatenate((gap_tau, np.bincount(inverse, weights=tau) / counts)),
        bin_temp_c=np.concatenate(
            (temp[gap][:ng] if ng else gap_tau, np.bincount(inverse, weights=temp[after]) / counts)
        ),
        bin_counts=np.concatenate((np.ones(ng), counts.astype(float))),
        bin_offset_c=np.concatenate((gap_pred, np.zeros(counts.size))),
        to_bins=np.vstack((np.zeros((ng, nodes.size)), to_bins)),
        diff_op=diff_op,
        mean_op=mean_op,
        diff_duhamel=diff_op @ duhamel,
    )


def forward(
    data: ContactData, r_m2k_w: FloatArray, w: FloatArray, layer_capacity_j_m2k: float
) -> tuple[FloatArray, FloatArray]:
    """Model (2) at the model nodes for P parameter pairs: y = T0 * coef + const, each P x nodes.

    With y = T0 + (R I + w A) q (2a, A the Duhamel matrix) and the trapezoidal rule for (2b) on
    each step, c (y_k - y_(k-1))/h_k + (q_k + q_(k-1))/2 = (m_k + m_(k-1))/2, T0 cancels from the
    differences and the object flux q solves one lower-triangular system per pair,
        [c D (R I + w A) + M] q = M m   (rows k >= 1),     R q_0 = y_0 - T0   (row 0),
    D the divided difference and M the two-point mean. q, hence y, is affine in T0.

    Cost: the matrix is c w (D A) plus a bidiagonal part, so a pair costs one scaled copy of D A
    and one LAPACK triangular solve (`_solve_pairs`); from `BATCH_PAIRS` pairs on, one forward
    substitution runs over all pairs at once (`_solve_batched`, the profile's and the grid's
    dozens of pairs): both solve the same system, to rounding.
    """
    r = np.atleast_1d(np.asarray(r_m2k_w, dtype=float))
    ww = np.atleast_1d(np.asarray(w, dtype=float))
    p = max(r.size, ww.size)
    if r.size != p:  # (broadcast_to is a tenth of a one-pair evaluation's cost: only if needed)
        r = np.full(p, r[0])
    if ww.size != p:
        ww = np.full(p, ww[0])
    m, a = data.flux_w_m2, data.duhamel
    n = m.size
    c = layer_capacity_j_m2k
    if c <= 0:
        q = np.broadcast_to(m, (p, n))
        return np.ones((p, n)), r[:, None] * q + ww[:, None] * (q @ a.T)
    rhs = np.zeros((n, 2))
    rhs[1:, 0] = 0.5 * (m[1:] + m[:-1])  # M m
    rhs[0, 0] = data.temp0_c
    rhs[0, 1] = -1.0
    inv_h = 1.0 / np.diff(data.tau_s)
    solve = _solve_batched if p >= BATCH_PAIRS else _solve_pairs
    q = solve(data.diff_duhamel, inv_h, rhs, r, ww, c)  # (n, p, 2)
    y = r[None, :, None] * q + ww[None, :, None] * (a @ q.reshape(n, 2 * p)).reshape(n, p, 2)
    return 1.0 + y[:, :, 1].T, np.ascontiguousarray(y[:, :, 0].T)


#: From this many parameter pairs on, `forward` substitutes over all pairs at once.
BATCH_PAIRS = 32


def _solve_pairs(
    da: FloatArray, inv_h: FloatArray, rhs: FloatArray, r: FloatArray, w: FloatArray, c: float
) -> FloatArray:
    """q (n, p, 2) for each pair by LAPACK's triangular solve (dtrtrs, no checks)."""
    n = rhs.shape[0]
    k = np.arange(1, n)
    out = np.empty((n, r.size, 2))
    cda = c * da
    for i in range(r.size):
        lower = w[i] * cda
        lower[k, k] += c * r[i] * inv_h + 0.5
        lower[k, k - 1] += 0.5 - c * r[i] * inv_h
        lower[0, :] = 0.0
        lower[0, 0] = r[i]
        q, info = _dtrtrs(lower.T, rhs, lower=0, trans=1)  # L^T, F-ordered: no copy
        if info != 0:  # a zero pivot: R = 0 (the search box excludes it)
            q = np.full_like(rhs, np.nan)
        out[:, i, :] = q
    return out


def _solve_batched(
    da: FloatArray, inv_h: FloatArray, rhs: FloatArray, r: FloatArray, w: FloatArray, c: float
) -> FloatArray:
    """q (n, p, 2) by one forward substitution over all pairs: row k of pair i is
    c w_i (D A)[k, :k+1] q + (c R_i/h_k + 1/2) q_k + (1/2 - c R_i/h_k) q_(k-1) = rhs_k."""
    n, p = rhs.shape[0], r.size
    q = np.empty((n, p, 2))
    q[0] = rhs[0][None, :] / r[:, None]
    flat = q.reshape(n, 2 * p)
    cw = c * w
    cr_h = np.outer(inv_h, c * r)  # (n-1, p)
    inv_diag = (1.0 / (np.outer(np.diag(da)[1:], cw) + cr_h + 0.5))[:, :, None]
    sub = (0.5 - cr_h)[:, :, None]
    cw2 = np.repeat(cw, 2)
    for k in range(1, n):
        coupled = cw2 * (da[k, :k] @ flat[:k])
        q[k] = (rhs[k] - coupled.reshape(p, 2) - sub[k - 1] * q[k - 1]) * inv_diag[k - 1]
    return q


class FitProblem:
    """Weighted output-error residuals with T0 profiled out; parameters (R, log w).

    Every model evaluation is counted in `budget` (default: unlimited); the callers ask it before
    they start one (`Budget.allows`)."""

    def __init__(
        self,
        data: ContactData,
        model: SensorModel,
        window: Window,
        noise: Noise,
        budget: Budget | None = None,
    ):
        self.data, self.model = data, model
        self.budget = budget if budget is not None else unlimited()
        tau = data.bin_tau_s
        self.fit = (tau >= window.skip_s) | ((tau <= 0) & (window.skip_s <= 0))
        if int(self.fit.sum()) < 4:
            raise IdentificationError("fewer than 4 binned points inside the fit window")
        nk = data.bin_counts[self.fit]
        var = (
            noise.temp_c**2 + (model.r_series_m2k_w * noise.flux_w_m2) ** 2
        ) / nk + model.noise_floor_c**2
        self.inv_sd = 1.0 / np.sqrt(var)
        self.y = data.bin_temp_c[self.fit] - data.bin_offset_c[self.fit]
        self.to_bins = data.to_bins[self.fit]

    def predict(self, r: FloatArray, logw: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(coefficient of T0, constant part) of the model at the fitted bins, P x bins."""
        self.budget.spend(max(np.size(r), np.size(logw)))
        y_t, y_c = forward(self.data, r, np.exp(logw), self.model.layer_capacity_j_m2k)
        return y_t @ self.to_bins.T, y_c @ self.to_bins.T

    def profile(self, r: FloatArray, logw: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(T0 per pair, weighted residual vectors per pair incl. prior rows)."""
        mdl = self.model
        y_t, y_c = self.predict(r, logw)
        a = y_t * self.inv_sd
        b = (self.y - y_c) * self.inv_sd
        prec_t = 1.0 / mdl.temp_prior_sd_c**2
        t0 = (np.sum(a * b, axis=1) + mdl.temp_prior_c * prec_t) / (np.sum(a * a, axis=1) + prec_t)
        return t0, self._stack(b - a * t0[:, None], t0, r)

    def full(self, r: float, logw: float, t0: float) -> FloatArray:
        """Residuals with T0 as a parameter (for the Laplace covariance of all three)."""
        y_t, y_c = self.predict(np.array([r]), np.array([logw]))
        t = np.array([t0])
        return self._stack((self.y - y_c - y_t * t0) * self.inv_sd, t, np.array([r]))[0]

    def _stack(self, resid: FloatArray, t0: FloatArray, r: FloatArray) -> FloatArray:
        mdl = self.model
        mu, sd = mdl.r_log_prior
        p, nb = resid.shape
        out = np.empty((p, nb + 2))
        out[:, :nb] = resid
        out[:, nb] = (t0 - mdl.temp_prior_c) / mdl.temp_prior_sd_c
        out[:, nb + 1] = (np.log(np.maximum(r, 1e-12)) - mu) / sd
        return out


#: BLAS thread control: the fit's matrices are ~100 x 100, where OpenBLAS's threads only contend
#: (10 ms instead of 50 us per triangular solve on a loaded 2-core machine).
_BLAS = ThreadpoolController()

#: Coarse grid for the first guess: e from 20 to 60,000, R across the interface range.
_GRID_E = np.geomspace(20.0, 6e4, 12)
_GRID_R = np.array([1.5e-4, 5e-4, 1.5e-3, 4e-3])


#: Search box of (log R, log w): R 1e-5..0.05 m^2 K/W, e 1..1e6.
_LO = np.array([math.log(1e-5), -math.log(1e6)])
_HI = np.array([math.log(0.05), 0.0])


#: What a fit spends after its search, evaluations: the residuals at the optimum, the Laplace
#: Jacobian (the point and three steps) and the prediction (`_estimate`).
CLOSING_EVALUATIONS = 6
#: The least a fit spends: the coarse grid (48 pairs: one evaluation), LM's first point, closing.
FIT_MIN_EVALUATIONS = 2 + CLOSING_EVALUATIONS


def _levenberg_marquardt(
    prob: FitProblem, x0: FloatArray, reserve: int = 0, max_iter: int = 40
) -> tuple[FloatArray, bool]:
    """Minimise the profiled residuals over (log R, log w); the three evaluations a step needs
    (the point and its two forward differences) go through one vectorised `profile` call.

    Each evaluation starts only while `prob.budget` allows it with `reserve` evaluations left
    over (the fit's closing); else the search stops at its best point so far. Returns (x, cut):
    cut is True when the budget stopped it."""
    budget = prob.budget

    def evaluate(points: FloatArray) -> FloatArray:
        return prob.profile(np.exp(points[:, 0]), points[:, 1])[1]

    x = np.clip(x0, _LO, _HI)
    step = 1e-4
    res = evaluate(x[None, :])[0]
    cost = float(res @ res)
    lam = 1e-2
    done = False
    for _ in range(max_iter):
        if not budget.allows(1 + reserve):
            return x, True
        pts = x + np.array([[step, 0.0], [0.0, step]])
        jac = ((evaluate(pts) - res) / step).T
        jtj = jac.T @ jac
        grad = jac.T @ res
        improved = False
        for _ in range(8):
            try:
                delta = -np.linalg.solve(jtj + lam * np.diag(np.diag(jtj) + 1e-12), grad)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            trial = np.clip(x + delta, _LO, _HI)
            if float(np.max(np.abs(trial - x))) < 1e-5:
                # Converged (or pinned at the box): a step of < 1e-5 in log R and log e changes
                # e by < 0.001 %, far inside its 1 % model floor; trying it costs evaluations
                # (up to 8 failed ones at the minimum) and cannot change the answer.
                done = True
                break
            if not budget.allows(1 + reserve):
                return x, True
            res_t = evaluate(trial[None, :])[0]
            cost_t = float(res_t @ res_t)
            if cost_t < cost:
                done = (
                    cost - cost_t < 1e-9 * max(cost, 1.0) or float(np.max(np.abs(trial - x))) < 1e-5
                )
                x, res, cost = trial, res_t, cost_t
                lam = max(lam / 3.0, 1e-7)
                improved = True
                break
            lam *= 4.0
        if not improved or done:
            break
    return x, False


def estimate(
    time_s: ArrayLike,
    face_temp_c: ArrayLike,
    flux_w: ArrayLike,
    contact_time_s: float,
    model: SensorModel | None = None,
    window: Window | None = None,
    noise: Noise | None = None,
    start: tuple[float, float] | None = None,
    history_end_s: float | None = None,
    with_profile: bool = False,
    budget: Budget | None = None,
) -> EffusivityEstimate:
    """Posterior of w = 1/e, T0 and R from one contact (samples should start >= 0.1 s before it).

    `flux_w` is the slave's reported flux (W, drivers.base sign: into the object); `noise` per
    sample, e.g. `Noise.from_precontact` (default 0.02 C, 5 W/m^2); `start` an optional first
    guess (R, e), e.g. the previous estimate of the same contact, which skips the grid;
    `history_end_s` see `bin_contact`; `with_profile` adds the profile likelihood when the
    posterior is broad (PROFILE_ABOVE; ~50-150 ms more).

    `budget` (`budget.Budget`) caps the fit's model evaluations and carries the caller's
    deadline: the search stops when it says so, keeping what the closing (and, with
    `with_profile`, the profile's coarse grid) needs; the estimate is then marked `cut`. The
    closing is always made: start a fit only when `FIT_MIN_EVALUATIONS` (plus
    `PROFILE_COARSE_EVALUATIONS` with a profile) remain.
    """
    with _BLAS.limit(limits=1, user_api="blas"):
        return _estimate(
            time_s,
            face_temp_c,
            flux_w,
            contact_time_s,
            model,
            window,
            noise,
            start,
            history_end_s,
            with_profile,
            budget,
        )


def _estimate(
    time_s: ArrayLike,
    face_temp_c: ArrayLike,
    flux_w: ArrayLike,
    contact_time_s: float,
    model: SensorModel | None,
    window: Window | None,
    noise: Noise | None,
    start: tuple[float, float] | None,
    history_end_s: float | None,
    with_profile: bool = False,
    budget: Budget | None = None,
) -> EffusivityEstimate:
    model = model or SensorModel()
    window = window or Window()
    noise = noise or Noise(0.02, 5.0)
    data = bin_contact(time_s, face_temp_c, flux_w, contact_time_s, window, model, history_end_s)
    prob = FitProblem(data, model, window, noise, budget)
    spent0 = prob.budget.evaluations
    if start is None:
        rr, ee = np.meshgrid(_GRID_R, _GRID_E)
        _, res = prob.profile(rr.ravel(), -np.log(ee.ravel()))
        best = int(np.argmin(np.sum(res**2, axis=1)))
        x0 = np.array([math.log(rr.ravel()[best]), -math.log(ee.ravel()[best])])
    else:
        x0 = np.array([math.log(max(start[0], 1e-5)), -math.log(start[1])])
    reserve = CLOSING_EVALUATIONS + (PROFILE_COARSE_EVALUATIONS if with_profile else 0)
    x, cut = _levenberg_marquardt(prob, x0, reserve)
    r_hat, logw = math.exp(x[0]), float(x[1])
    t0, res = prob.profile(np.array([r_hat]), np.array([logw]))
    n_fit = int(prob.fit.sum())
    chi2 = float(np.sum(res[0, :n_fit] ** 2)) / max(n_fit - 3, 1)
    # Laplace covariance of (R [mK/W*1e3], log w, T0) from a finite-difference Jacobian.
    x_hat = np.array([r_hat, logw, float(t0[0])])
    steps = np.array([max(1e-3 * r_hat, 1e-7), 1e-3, 1e-3])
    base = prob.full(*x_hat)
    jac = np.empty((base.size, 3))
    for j in range(3):
        xj = x_hat.copy()
        xj[j] += steps[j]
        jac[:, j] = (prob.full(*xj) - base) / steps[j]
    try:
        cov = np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        cov = np.full((3, 3), np.inf)
    inflate = max(chi2, 1.0)

    def sd(i: int) -> float:
        v = cov[i, i]
        return math.sqrt(v * inflate) if math.isfinite(v) and v >= 0 else math.inf

    w_mean = math.exp(logw)
    y_t, y_c = prob.predict(np.array([r_hat]), np.array([logw]))
    pred = y_t[0] * t0[0] + y_c[0]
    grid = dchi2 = None
    if with_profile and not sd(1) <= PROFILE_ABOVE:
        # The count is reserved up front (the coarse stage cannot stop half-way for it); the
        # clock is asked before each of its evaluations too, so a deadline costs at most one.
        profile = None
        if prob.budget.allows(PROFILE_COARSE_EVALUATIONS):
            profile = profile_log_e(
                prob.profile,
                r_hat,
                (float(_LO[0]), float(_HI[0])),
                prob.budget.allows,
            )
        if profile is not None:
            grid, dchi2, complete = profile
            dchi2 = dchi2 / inflate  # the same allowance for a fit worse than the noise
            cut = cut or not complete
        else:
            cut = True
    return EffusivityEstimate(
        w_mean=w_mean,
        w_sd=w_mean * min(math.hypot(sd(1), model.rel_floor), 50.0),
        temp_c=float(t0[0]),
        temp_sd_c=sd(2),
        r_series_m2k_w=r_hat,
        rms_residual_c=float(np.sqrt(np.mean((prob.y - pred) ** 2))),
        chi2_per_dof=chi2,
        n_points=n_fit,
        after_s=float(data.bin_tau_s[-1]),
        profile_log_e=grid,
        profile_dchi2=dchi2,
        evaluations=prob.budget.evaluations - spent0,
        cut=cut,
    )
