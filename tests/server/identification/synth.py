"""Analytic contact transients for the identification tests (no simulator involved).

A semi-infinite object (effusivity e, initial temperature T0) behind a series resistance R, whose
surface receives q(t) = q_rc(t) + c, where q_rc is the interface-resistance solution for a face
held at Tf, q_rc = h (Tf - T0) exp(b^2 t) erfc(b sqrt t), h = 1/R, b = h/e (Carslaw & Jaeger 1959,
sec. 2.9), and c a constant extra flux (a finger that is pumped while it touches). By linearity the
face temperature is exactly T_face = Tf + R c + 2 c sqrt(t/pi) / e (constant-flux surface rise,
Carslaw & Jaeger sec. 2.9): an analytic reference with a face that moves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import erfcx

AREA_M2 = 15e-3 * 15e-3


@dataclass
class Contact:
    time_s: np.ndarray
    face_temp_c: np.ndarray
    flux_w: np.ndarray
    contact: np.ndarray
    contact_time_s: float


def analytic_contact(
    e: float,
    object_c: float,
    face_c: float,
    r_m2k_w: float,
    extra_flux_w_m2: float = 0.0,
    rate_hz: float = 1000.0,
    pre_s: float = 1.0,
    post_s: float = 1.2,
    noise_c: float = 0.0,
    noise_w: float = 0.0,
    seed: int = 0,
    contact_time_s: float = 0.0,
) -> Contact:
    dt = 1.0 / rate_hz
    t = contact_time_s + np.arange(-round(pre_s * rate_hz), round(post_s * rate_hz) + 1) * dt
    tau = np.maximum(t - contact_time_s, 0.0)
    on = t > contact_time_s
    h = 1.0 / r_m2k_w
    b = h / e
    q = np.where(on, h * (face_c - object_c) * erfcx(b * np.sqrt(tau)) + extra_flux_w_m2, 0.0)
    face = np.where(
        on,
        face_c + r_m2k_w * extra_flux_w_m2 + 2 * extra_flux_w_m2 * np.sqrt(tau / math.pi) / e,
        face_c,
    )
    rng = np.random.default_rng(seed)
    face = face + rng.normal(0.0, noise_c, t.size) if noise_c else face
    flux_w = q * AREA_M2 + (rng.normal(0.0, noise_w, t.size) if noise_w else 0.0)
    return Contact(t, face, flux_w, on, contact_time_s)
