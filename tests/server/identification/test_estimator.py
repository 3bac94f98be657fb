"""The estimator against analytic semi-infinite contacts (Carslaw & Jaeger), not its own output."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.identification.estimator import (
    IdentificationError,
    Noise,
    SensorModel,
    Window,
    bin_contact,
    duhamel_matrix,
    estimate,
    forward,
)
from tests.server.identification.synth import analytic_contact

#: The analytic contacts have no sensor layer between thermocouple and interface.
BARE = SensorModel(layer_capacity_j_m2k=0.0)


def test_duhamel_of_constant_flux_is_the_constant_flux_surface_rise() -> None:
    tau = np.linspace(0.0, 1.0, 101)
    a = duhamel_matrix(tau) @ np.full(tau.size, 3.0)
    np.testing.assert_allclose(a, 2 * 3.0 * np.sqrt(tau / math.pi), rtol=1e-12, atol=1e-15)


def test_duhamel_of_a_ramp_is_exact() -> None:
    # q = t: (1/sqrt pi) int_0^t tau / sqrt(t - tau) dtau = 4 t^1.5 / (3 sqrt pi); piecewise
    # linear q is integrated exactly, so this holds to rounding on any grid.
    tau = np.concatenate(([0.0], np.geomspace(1e-4, 1.0, 60)))
    np.testing.assert_allclose(
        duhamel_matrix(tau) @ tau, 4 * tau**1.5 / (3 * math.sqrt(math.pi)), rtol=1e-10, atol=1e-15
    )


def test_duhamel_rejects_bad_nodes() -> None:
    with pytest.raises(IdentificationError):
        duhamel_matrix(np.array([0.1, 0.2]))
    with pytest.raises(IdentificationError):
        duhamel_matrix(np.array([0.0, 0.2, 0.1]))


def test_forward_model_without_object_storage_is_an_rc_circuit() -> None:
    """w -> 0 (an ideal sink at T0): c dy/dt = m - (y - T0)/R, y(t) = T0 + R m0 + (y0 - T0 - R m0)
    exp(-t/(R c)) for a constant measured flux m0."""
    t = np.arange(-0.2, 1.0, 1e-3) + 1e-3
    m0, y0, t0, r, c = 4000.0, 30.0, 20.0, 1e-3, 344.0
    model = SensorModel(layer_capacity_j_m2k=c)
    flux_w = np.full(t.size, m0 * model.area_m2)
    temp = np.full(t.size, y0)  # only node 0 (the pre-contact value) enters the model
    data = bin_contact(t, temp, flux_w, 0.0, Window(), model)
    y_t, y_c = forward(data, np.array([r]), np.array([1e-12]), c)
    y = t0 * y_t[0] + y_c[0]
    tau = data.tau_s
    ref = t0 + r * m0 + (y0 - t0 - r * m0) * np.exp(-tau / (r * c))
    np.testing.assert_allclose(y, ref, atol=2e-3)


@pytest.mark.parametrize("rate_hz", [100.0, 1000.0])
@pytest.mark.parametrize(("e", "r"), [(570.0, 1e-3), (2500.0, 5e-4), (24000.0, 1e-3)])
def test_constant_face_with_known_resistance_recovers_effusivity(
    rate_hz: float, e: float, r: float
) -> None:
    """Face held at 33 C on a 23 C object: the erfc shape carries e once R is known."""
    c = analytic_contact(e, 23.0, 33.0, r, rate_hz=rate_hz)
    model = SensorModel(layer_capacity_j_m2k=0.0, r_series_m2k_w=r, r_series_sd_m2k_w=0.02 * r)
    est = estimate(c.time_s, c.face_temp_c, c.flux_w, 0.0, model, noise=Noise(1e-3, 1.0))
    assert est.effusivity == pytest.approx(e, rel=0.05)
    assert est.temp_c == pytest.approx(23.0, abs=0.3)


def test_moving_face_identifies_without_knowing_the_resistance() -> None:
    """A pumped finger (face moves as sqrt t) separates T0 from e; R comes out of the data."""
    c = analytic_contact(
        570.0, 18.0, 31.0, 2e-3, extra_flux_w_m2=-6000.0, noise_c=0.01, noise_w=0.002, seed=3
    )
    model = BARE  # default, wide prior on R
    noise = Noise(0.01, 0.002 / model.area_m2)
    est = estimate(c.time_s, c.face_temp_c, c.flux_w, 0.0, model, noise=noise)
    assert est.effusivity == pytest.approx(570.0, rel=0.15)
    assert est.temp_c == pytest.approx(18.0, abs=1.0)
    assert est.r_series_m2k_w == pytest.approx(2e-3, rel=0.2)
    lo, hi = est.effusivity_interval
    assert lo < 570.0 * 1.15 and hi > 570.0 / 1.15


def test_unidentifiable_contact_reports_a_wide_uncertainty() -> None:
    """Face held constant on foam, R unknown: only e*dT is seen, so e must come out uncertain."""
    c = analytic_contact(37.0, 20.0, 32.0, 1e-3, noise_c=0.01, noise_w=0.002, seed=1)
    model = SensorModel(layer_capacity_j_m2k=0.0, r_series_sd_m2k_w=1.5e-3)
    est = estimate(c.time_s, c.face_temp_c, c.flux_w, 0.0, model, noise=Noise(0.01, 9.0))
    assert est.relative_uncertainty > 0.3


def test_noise_from_precontact_matches_the_injected_noise() -> None:
    rng = np.random.default_rng(0)
    temp = 30.0 + 0.001 * np.arange(2000) + rng.normal(0, 0.02, 2000)  # drift + noise
    flux = rng.normal(0, 0.003, 2000)
    n = Noise.from_precontact(temp, flux, SensorModel())
    assert n.temp_c == pytest.approx(0.02, rel=0.1)
    assert n.flux_w_m2 == pytest.approx(0.003 / SensorModel().area_m2, rel=0.1)


def test_bad_input_is_refused_clearly() -> None:
    with pytest.raises(IdentificationError, match="fewer than 3"):
        estimate([-0.001, 0.001], [30.0, 30.0], [0.0, 0.1], 0.0)
    t = np.linspace(-0.1, 1.0, 200)
    temp = np.full(t.size, 30.0)
    temp[150] = math.nan
    with pytest.raises(IdentificationError, match="non-finite"):
        estimate(t, temp, np.ones(t.size), 0.0)
    with pytest.raises(IdentificationError, match="one length"):
        estimate(t, temp[:-1], np.ones(t.size), 0.0)
    with pytest.raises(ValueError, match="area_m2"):
        SensorModel(area_m2=0.0)
    with pytest.raises(ValueError, match="window"):
        Window(skip_s=1.0, end_s=0.5)
