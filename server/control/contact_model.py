"""The thermal impedance of a touched object, recursively: surface temperature from the flux.

A homogeneous semi-infinite body of effusivity e [W s^0.5 m^-2 K^-1] at T0, receiving heat flux
phi(t) [W] through area A from t = 0, has the surface temperature (Duhamel's theorem on the
constant-flux solution, Carslaw & Jaeger 1959 section 2.9, eq. 2.9(6); REFERENCES.md section 1:
"Thermal impedance of a semi-infinite body: 1/(e sqrt(s))")

    T(t) = T0 + (1 / (e A)) * integral_0^t phi(tau) / sqrt(pi (t - tau)) dtau
         = T0 + J(t) / e,    J(t) = (1/A) (k * phi)(t),  k(t) = 1/sqrt(pi t)

What a finger touching the object meets is this surface (its own contact resistance in series), so
a display whose surface follows T(t) for the finger's measured flux renders the object exactly
(rendering.py). The kernel 1/sqrt(pi t) is a sum of exponentials fitted once by least squares
(`KERNEL_TAUS_S`, 18 time constants log-spaced 0.3 ms-3,000 s; its step response 2 sqrt(t/pi) is
matched within ~1 % from 2 ms to 300 s), so each tick costs O(18), not O(t/dt): the standard
recursive approximation of a fractional-order integrator (e.g. the "sum of exponentials" of Jiang
et al., Commun. Comput. Phys. 21 (2017) 650). Under a flux held over each tick the update is exact:

    s_k <- s_k exp(-dt/tau_k) + w_k tau_k (1 - exp(-dt/tau_k)) phi / A,      J = sum_k s_k

Pure: standard library and numpy (at construction only).
"""

from __future__ import annotations

import math

import numpy as np

KERNEL_TAUS_S: tuple[float, ...] = tuple(float(x) for x in np.logspace(-3.5, 3.5, 18))
_FIT_T_S = np.logspace(-3.3, 2.5, 400)


def _fit_weights() -> tuple[float, ...]:
    """w_k so that sum_k w_k tau_k (1 - exp(-t/tau_k)) ~ 2 sqrt(t/pi) (the kernel's step
    response), least squares relative to the target."""
    taus = np.asarray(KERNEL_TAUS_S)
    t = _FIT_T_S[:, None]
    basis = taus[None, :] * (1.0 - np.exp(-t / taus[None, :]))
    target = 2.0 * np.sqrt(_FIT_T_S / math.pi)
    w, *_ = np.linalg.lstsq(basis / target[:, None], np.ones_like(target), rcond=None)
    return tuple(float(x) for x in w)


KERNEL_WEIGHTS: tuple[float, ...] = _fit_weights()


class HalfIntegrator:
    """J(t) = (1/A) integral phi(tau)/sqrt(pi (t - tau)) dtau, stepped by a fixed dt [s].

    Units: phi in W, A in m^2, J in K W s^0.5 m^-2 ... i.e. J/e is kelvin for e in SI.
    """

    def __init__(self, dt_s: float, area_m2: float) -> None:
        if not (dt_s > 0 and area_m2 > 0):
            raise ValueError("dt_s and area_m2 must be positive")
        self.dt_s = float(dt_s)
        self._decay = [math.exp(-dt_s / tau) for tau in KERNEL_TAUS_S]
        self._gain = [
            w * tau * (1.0 - d) / area_m2
            for w, tau, d in zip(KERNEL_WEIGHTS, KERNEL_TAUS_S, self._decay, strict=True)
        ]
        self._s = [0.0] * len(KERNEL_TAUS_S)
        self.value = 0.0

    def reset(self) -> None:
        self._s = [0.0] * len(self._s)
        self.value = 0.0

    def step(self, flux_w: float) -> float:
        """Advance by dt with `flux_w` held; returns J after the step."""
        s = self._s
        total = 0.0
        for k, (d, g) in enumerate(zip(self._decay, self._gain, strict=True)):
            v = s[k] * d + g * flux_w
            s[k] = v
            total += v
        self.value = total
        return total


class ObjectEstimate:
    """Online least squares of the slave's contact: T_s = T0 + J/e + Rc q (all three unknown).

    The robot finger's face temperature T_s, its flux phi_s into the object and J (HalfIntegrator
    of phi_s) are linear in theta = (T0, 1/e, Rc) (q = phi_s / A: the contact resistance drop).
    The normal equations are accumulated from the contact on and solved each tick (3 x 3); the
    estimate is usable once `min_samples` ticks and a flux transient have been seen.
    Effusivity is kept inside `E_RANGE` (polystyrene foam ~40 .. copper ~37,000).
    """

    E_RANGE = (20.0, 60_000.0)

    def __init__(self, dt_s: float, area_m2: float, min_samples: int = 30) -> None:
        self.area_m2 = float(area_m2)
        self.min_samples = int(min_samples)
        self._j = HalfIntegrator(dt_s, area_m2)
        self.reset()

    def reset(self) -> None:
        self._j.reset()
        self._n = 0
        self._ata = [[0.0] * 3 for _ in range(3)]
        self._atb = [0.0] * 3
        self.temp0_c = math.nan
        self.effusivity = math.nan
        self.resistance_m2k_per_w = math.nan

    @property
    def ready(self) -> bool:
        return self._n >= self.min_samples and math.isfinite(self.effusivity)

    def update(self, temp_c: float, flux_w: float) -> None:
        """One tick of the slave in contact: its face temperature and flux into the object."""
        j = self._j.value  # J up to this tick's start, paired with this tick's temperature
        self._j.step(flux_w)
        row = (1.0, j, flux_w / self.area_m2)
        ata, atb = self._ata, self._atb
        for a in range(3):
            ra = row[a]
            atb[a] += ra * temp_c
            for b in range(3):
                ata[a][b] += ra * row[b]
        self._n += 1
        if self._n >= self.min_samples:
            self._solve()

    def _solve(self) -> None:
        m = np.asarray(self._ata)
        scale = np.sqrt(np.maximum(np.diag(m), 1e-300))
        mn = m / np.outer(scale, scale)
        try:
            theta = np.linalg.solve(mn + 1e-9 * np.eye(3), np.asarray(self._atb) / scale) / scale
        except np.linalg.LinAlgError:
            return
        t0, inv_e, rc = (float(x) for x in theta)
        lo, hi = self.E_RANGE
        if not (math.isfinite(t0) and math.isfinite(inv_e)):
            return
        inv_e = min(1.0 / lo, max(1.0 / hi, inv_e))
        self.temp0_c, self.effusivity, self.resistance_m2k_per_w = t0, 1.0 / inv_e, rc


def erfcx(x: float) -> float:
    """exp(x^2) erfc(x) for x >= 0, without overflow (asymptotic series beyond x = 5,
    Abramowitz & Stegun 7.1.23; relative error < 1e-7 there)."""
    if x < 5.0:
        return math.exp(x * x) * math.erfc(x)
    inv2 = 1.0 / (2.0 * x * x)
    return (1.0 - inv2 + 3.0 * inv2 * inv2 - 15.0 * inv2**3) / (x * math.sqrt(math.pi))


def object_surface_c(
    time_s: float,
    finger_c: float,
    finger_effusivity: float,
    object_c: float,
    object_effusivity: float,
    resistance_m2k_per_w: float,
) -> float:
    """The object's surface temperature `time_s` after a finger touched it, deg C.

    Two semi-infinite bodies with an interface resistance Rc (Carslaw & Jaeger 1959 section 2.9
    applied through e_eff; drivers/sim/contact.py checks the numerical plant against the same
    solution): q(t) = h dT erfcx(b sqrt t), h = 1/Rc, b = h/e_eff, and the object's surface is
    T_o + (dT - q Rc) e_f/(e_f + e_o). It starts at T_o and tends to the contact temperature
    (e_f T_f + e_o T_o)/(e_f + e_o). This is what a bare finger meets: a display whose surface
    follows it, behind the finger's own contact resistance, draws the finger's bare-touch flux.
    """
    d_t = finger_c - object_c
    e_f, e_o = finger_effusivity, object_effusivity
    if time_s <= 0.0 or d_t == 0.0:
        return object_c
    h = 1.0 / resistance_m2k_per_w
    e_eff = e_f * e_o / (e_f + e_o)
    q = h * d_t * erfcx(h / e_eff * math.sqrt(time_s))
    return object_c + (d_t - q * resistance_m2k_per_w) * e_f / (e_f + e_o)
