"""Impedance rendering (server/control/rendering.py, contact_model.py): the contact model against
the analytic solution, the online object estimate, and the rendering in the closed loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.contact import surface_temperatures_rc
from drivers.sim.materials import MATERIALS
from server.control.contact_model import HalfIntegrator, ObjectEstimate, object_surface_c
from server.control.offline import Scenario, run_scenario
from server.control.rendering import ImpedanceRendering

SKIN = MATERIALS["skin"]


@pytest.mark.parametrize("name", ["copper", "aluminum", "glass", "pine", "cork"])
def test_object_surface_matches_the_analytic_contact(name: str) -> None:
    mat = MATERIALS[name]
    t = np.array([0.01, 0.1, 0.5, 2.0, 30.0])
    _, expected = surface_temperatures_rc(SKIN, 34.0, mat, 22.0, 3e-3, t)
    got = [object_surface_c(x, 34.0, SKIN.effusivity, 22.0, mat.effusivity, 3e-3) for x in t]
    assert np.allclose(got, expected, atol=1e-6)


def test_half_integrator_of_a_constant_flux() -> None:
    h = HalfIntegrator(1e-3, 2.0)
    for k in range(1, 5001):
        h.step(3.0)
        if k in (10, 100, 1000, 5000):
            expected = 3.0 / 2.0 * 2.0 * math.sqrt(k * 1e-3 / math.pi)
            assert h.value == pytest.approx(expected, rel=0.01)


def test_object_estimate_recovers_a_synthetic_contact() -> None:
    dt, area = 1e-3, 2.25e-4
    est = ObjectEstimate(dt, area)
    j = HalfIntegrator(dt, area)
    t0, e, rc = 22.0, 2400.0, 5e-4
    for k in range(1500):
        flux = 4.0 * math.exp(-k * dt / 0.3) + 1.0  # any flux history will do
        temp = t0 + j.value / e + rc * flux / area
        j.step(flux)
        est.update(temp, flux)
    assert est.ready
    assert est.temp0_c == pytest.approx(t0, abs=1e-3)
    assert est.effusivity == pytest.approx(e, rel=1e-3)
    assert est.resistance_m2k_per_w == pytest.approx(rc, rel=1e-3)


def test_set_object_refuses_nonsense() -> None:
    ctl = ImpedanceRendering(rate_hz=500.0)
    with pytest.raises(ValueError, match="effusivity"):
        ctl.set_object(22.0, -5.0)
    with pytest.raises(ValueError):
        ctl.set_object(math.nan, 1000.0)


def _q2(coupling: str, material: str) -> tuple[float, float, bool]:
    res = run_scenario(
        Scenario(coupling=coupling, material=material, contact_at_s=0.5, duration_s=3.0)
    )
    c = res.columns
    t = c["t_s"]
    k0, k2, kb = (int(np.searchsorted(t, x)) for x in (0.5, 2.5, 0.4))
    phi = c["phi_master_true_w"]
    q2 = float(np.sum(phi[k0:k2] - np.mean(phi[kb:k0])) * 1e-3)
    return q2, float(np.min(c["T_display_c"][k0:])), bool(res.summary()["stable"])


def test_model_mediated_rendering_gives_the_finger_more_than_temperature_coupling() -> None:
    q_tt, _, _ = _q2("temperature-temperature", "aluminum")
    q, lowest, stable = _q2("impedance-model", "aluminum")
    assert stable
    assert q > 1.2 * q_tt
    # never colder than the object (22 C) by more than the 0.5 K the issue allows
    assert lowest > 22.0 - 0.5
