"""Contact of two semi-infinite bodies: the analytic solutions the numerical models are checked
against.

Two homogeneous semi-infinite bodies at uniform temperatures T1 and T2 brought into contact at t = 0
(Carslaw & Jaeger, *Conduction of Heat in Solids*, 2nd ed., Oxford 1959, section 2.15):

- perfect contact: the interface jumps at once to, and stays at,
      Tc = (e1 T1 + e2 T2) / (e1 + e2)                       e = sqrt(k rho c)  [W s^0.5 m^-2 K^-1]
  and the heat flux density across it is
      q(t) = e_eff (T1 - T2) / sqrt(pi t),   e_eff = e1 e2 / (e1 + e2)         [W/m^2]
  (one body whose surface is stepped by dT is the limit e2 -> inf: q = e1 dT / sqrt(pi t));
- an interface (contact) resistance Rc [m^2 K/W], h = 1/Rc (Carslaw & Jaeger section 2.9, the
  "radiation" boundary condition, eq. 2.9(8) applied to the two-body problem through e_eff):
      q(t) = h dT exp(b^2 t) erfc(b sqrt t),   b = h / e_eff  [s^-0.5]
  which starts at h dT and approaches the perfect-contact q(t) after a few (e_eff Rc)^2 seconds;
  the two surfaces' temperatures are then T1 - q-weighted drops (see `surface_temperatures_rc`);
- constant flux density q0 into one body from t = 0: its surface rises by 2 q0 sqrt(t/pi) / e.

Sign: flux is positive from body 1 into body 2 (from the warmer to the cooler when T1 > T2).
Temperatures in deg C (only differences enter), time in s.

Imports: math, scipy.special, and the material catalogue only.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import erfcx

from drivers.sim.materials import Material


def contact_temperature(mat1: Material, t1_c: float, mat2: Material, t2_c: float) -> float:
    """Interface temperature of two semi-infinite bodies in perfect contact, deg C.

    Tc = (e1 T1 + e2 T2) / (e1 + e2) (Carslaw & Jaeger 1959, section 2.15).
    """
    e1, e2 = mat1.effusivity, mat2.effusivity
    return (e1 * t1_c + e2 * t2_c) / (e1 + e2)


def effective_effusivity(e1: float, e2: float) -> float:
    """e1 e2 / (e1 + e2): the effusivity that sets the flux between two contacting bodies."""
    return e1 * e2 / (e1 + e2)


def step_flux_density(
    effusivity: float, delta_t_k: float, time_s: ArrayLike
) -> NDArray[np.float64]:
    """Surface flux density [W/m^2] into a semi-infinite body after its surface is stepped by dT.

    q(t) = e dT / sqrt(pi t) (Carslaw & Jaeger 1959, section 2.5). Also the flux between two bodies
    in perfect contact with e = e_eff and dT = T1 - T2.
    """
    t = np.asarray(time_s, dtype=float)
    return effusivity * delta_t_k / np.sqrt(math.pi * t)


def step_flux_density_rc(
    effusivity_eff: float, delta_t_k: float, resistance_m2k_per_w: float, time_s: ArrayLike
) -> NDArray[np.float64]:
    """Flux density [W/m^2] between two semi-infinite bodies with an interface resistance Rc.

    q(t) = h dT exp(b^2 t) erfc(b sqrt t), h = 1/Rc, b = h/e_eff (Carslaw & Jaeger 1959, 2.9).
    exp(x^2) erfc(x) is evaluated as the scaled function erfcx(x), which does not overflow.
    """
    t = np.asarray(time_s, dtype=float)
    h = 1.0 / resistance_m2k_per_w
    b = h / effusivity_eff
    return h * delta_t_k * erfcx(b * np.sqrt(t))


def surface_temperatures_rc(
    mat1: Material,
    t1_c: float,
    mat2: Material,
    t2_c: float,
    resistance_m2k_per_w: float,
    time_s: ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Surface temperatures (body 1, body 2) [deg C] of the contact with an interface resistance.

    By superposition each body sees the same flux history q(t) (`step_flux_density_rc`); the surface
    of a semi-infinite body driven by that flux moves by dT_i * (1 - h Rc-weighted term). In closed
    form the jump across the resistance is q(t) Rc and the remainder splits in the ratio of the
    effusivities:
        T1s = T1 - (dT - q Rc) e2/(e1+e2),     T2s = T2 + (dT - q Rc) e1/(e1+e2).
    At t = 0 both surfaces are at their initial temperatures; as t -> inf both approach Tc.
    """
    e1, e2 = mat1.effusivity, mat2.effusivity
    d_t = t1_c - t2_c
    q = step_flux_density_rc(effective_effusivity(e1, e2), d_t, resistance_m2k_per_w, time_s)
    across_bodies = d_t - q * resistance_m2k_per_w
    return t1_c - across_bodies * e2 / (e1 + e2), t2_c + across_bodies * e1 / (e1 + e2)


def constant_flux_surface_rise(
    effusivity: float, flux_density_w_per_m2: float, time_s: ArrayLike
) -> NDArray[np.float64]:
    """Surface temperature rise [K] of a semi-infinite body under a constant flux density q0.

    dT_s(t) = 2 q0 sqrt(t/pi) / e (Carslaw & Jaeger 1959, section 2.9, eq. 2.9(6) at x = 0).
    """
    t = np.asarray(time_s, dtype=float)
    return 2.0 * flux_density_w_per_m2 * np.sqrt(t / math.pi) / effusivity
