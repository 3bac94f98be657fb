"""1-D conduction against Carslaw & Jaeger's semi-infinite solutions and measured fingertip
cooling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.conduction import (
    BLOOD_HEAT_CAPACITY_J_PER_M3K,
    Body,
    SkinParams,
    add_body,
    add_skin,
    graded_widths,
    skin_steady_profile,
    widths_for,
)
from drivers.sim.contact import (
    constant_flux_surface_rise,
    contact_temperature,
    effective_effusivity,
    step_flux_density,
    step_flux_density_rc,
    surface_temperatures_rc,
)
from drivers.sim.materials import MATERIALS
from drivers.sim.network import ThermalNetwork, discretize

SKIN = MATERIALS["skin"]


def _deep(name: str) -> float:
    """A depth the 5 s transient never reaches: 8 sqrt(a * 5 s)."""
    return 8.0 * math.sqrt(MATERIALS[name].diffusivity * 5.0)


def _run(net: ThermalNetwork, x0: np.ndarray, u: np.ndarray, dt: float, steps: int) -> np.ndarray:
    a, b = net.matrices([f"u{k}" for k in range(len(u))])
    phi, gamma = discretize(a, b, dt)
    out = np.empty((steps, net.size))
    x = x0
    for k in range(steps):
        x = phi @ x + gamma @ u
        out[k] = x
    return out


def test_graded_widths_cover_the_depth_monotonically() -> None:
    w = graded_widths(1e-5, 1.4, 0.03)
    assert w.sum() == pytest.approx(0.03, rel=1e-12)
    assert w[0] == 1e-5
    assert np.all(np.diff(w) > 0)


@pytest.mark.parametrize("name", ["copper", "aluminum", "glass", "nylon", "oak", "cork", "skin"])
def test_surface_flux_after_a_surface_step_matches_e_dt_over_sqrt_pi_t(name: str) -> None:
    mat = MATERIALS[name]
    net = ThermalNetwork()
    body = add_body(net, "b", mat, widths_for(mat, _deep(name)), 1.0)
    net.link_input(body.surface_node, "u0", body.surface_conductance_w_per_k)
    dt, d_t = 1e-3, 10.0
    states = _run(net, np.zeros(net.size), np.array([d_t]), dt, 5000)
    t = np.arange(1, 5001) * dt
    flux = body.surface_conductance_w_per_k * (d_t - states[:, body.surface_node])
    window = t >= 0.05 - 1e-9
    expected = step_flux_density(mat.effusivity, d_t, t[window])  # Carslaw & Jaeger 2.5
    assert np.max(np.abs(flux[window] / expected - 1.0)) < 0.03


@pytest.mark.parametrize("name", ["aluminum", "nylon", "skin"])
def test_surface_rise_under_constant_flux_matches_2_q_sqrt_t_over_pi_e(name: str) -> None:
    # Carslaw & Jaeger 2.9: a constant flux density q0 into a semi-infinite body raises its surface
    # by 2 q0 sqrt(t / pi) / e. The surface is extrapolated from the first cell through its half.
    mat = MATERIALS[name]
    net = ThermalNetwork()
    body = add_body(net, "b", mat, widths_for(mat, _deep(name)), 1.0)
    net.heat_input(body.surface_node, "u0")
    q0 = 1000.0
    states = _run(net, np.zeros(net.size), np.array([q0]), 1e-3, 5000)
    t = np.arange(1, 5001) * 1e-3
    surface = states[:, body.surface_node] + q0 * body.surface_resistance_k_per_w
    window = t >= 0.05 - 1e-9
    expected = constant_flux_surface_rise(mat.effusivity, q0, t[window])
    assert np.max(np.abs(surface[window] / expected - 1.0)) < 0.03


def _two_bodies(name1: str, name2: str, rc: float) -> tuple[ThermalNetwork, Body, Body, float]:
    m1, m2 = MATERIALS[name1], MATERIALS[name2]
    net = ThermalNetwork()
    b1 = add_body(net, "a", m1, widths_for(m1, _deep(name1)), 1.0)
    b2 = add_body(net, "b", m2, widths_for(m2, _deep(name2)), 1.0)
    g = 1.0 / (rc + b1.surface_resistance_k_per_w + b2.surface_resistance_k_per_w)
    net.link(b1.surface_node, b2.surface_node, g)
    return net, b1, b2, g


@pytest.mark.parametrize(
    ("name1", "name2"), [("skin", "aluminum"), ("skin", "nylon"), ("pine", "glass")]
)
def test_two_bodies_in_perfect_contact_settle_at_contact_temperature(
    name1: str, name2: str
) -> None:
    net, b1, b2, g = _two_bodies(name1, name2, rc=0.0)
    x0 = np.empty(net.size)
    x0[list(b1.nodes)], x0[list(b2.nodes)] = 34.0, 22.0
    states = _run(net, x0, np.zeros(0), 1e-3, 5000)
    t = np.arange(1, 5001) * 1e-3
    flux = g * (states[:, b1.surface_node] - states[:, b2.surface_node])
    interface = states[:, b1.surface_node] - flux * b1.surface_resistance_k_per_w
    window = t >= 0.05 - 1e-9
    tc = contact_temperature(MATERIALS[name1], 34.0, MATERIALS[name2], 22.0)
    assert np.max(np.abs(interface[window] - tc)) < 0.01 * 12.0
    e_eff = effective_effusivity(MATERIALS[name1].effusivity, MATERIALS[name2].effusivity)
    expected = step_flux_density(e_eff, 12.0, t[window])
    assert np.max(np.abs(flux[window] / expected - 1.0)) < 0.03


def test_contact_resistance_flux_matches_the_erfc_solution() -> None:
    # Skin on copper through Rc = 3e-3 m^2 K/W: q = h dT exp(b^2 t) erfc(b sqrt t), b = h / e_eff.
    net, b1, b2, g = _two_bodies("skin", "copper", rc=3e-3)
    x0 = np.empty(net.size)
    x0[list(b1.nodes)], x0[list(b2.nodes)] = 33.0, 23.0
    states = _run(net, x0, np.zeros(0), 1e-3, 5000)
    t = np.arange(1, 5001) * 1e-3
    flux = g * (states[:, b1.surface_node] - states[:, b2.surface_node])
    e_eff = effective_effusivity(SKIN.effusivity, MATERIALS["copper"].effusivity)
    expected = step_flux_density_rc(e_eff, 10.0, 3e-3, t)
    assert np.max(np.abs(flux / expected - 1.0)) < 0.03


def test_skin_steady_profile_is_the_pennes_solution() -> None:
    # 1-D Pennes at steady state with T(0) = Ts, T(L) = Tcore:
    # T(x) = Tcore + (Ts - Tcore) sinh(m (L - x)) / sinh(m L), m = sqrt(w rho_b c_b / k).
    skin = SkinParams()
    net = ThermalNetwork()
    body = add_skin(net, 1.0, skin, "core")
    profile = skin_steady_profile(body, skin, 30.0)
    m = math.sqrt(skin.perfusion_per_s * BLOOD_HEAT_CAPACITY_J_PER_M3K / SKIN.conductivity)
    length = skin.depth_m
    centres = np.cumsum(body.widths_m) - body.widths_m / 2
    expected = 37.0 + (30.0 - 37.0) * np.sinh(m * (length - centres)) / math.sinh(m * length)
    assert np.max(np.abs(profile - expected)) < 0.01


def _finger_drop(name: str, rc: float, perfusion: bool) -> float:
    """Fall of the skin's surface temperature in 10 s, finger at 33 C on an object at 23 C."""
    skin = SkinParams() if perfusion else SkinParams(perfusion_per_s=0.0, depth_m=0.05)
    mat = MATERIALS[name]
    net = ThermalNetwork()
    finger = add_skin(net, 1.0, skin, "u0")
    body = add_body(net, "o", mat, widths_for(mat, 0.05), 1.0)
    g = 1.0 / (rc + finger.surface_resistance_k_per_w + body.surface_resistance_k_per_w)
    net.link(finger.surface_node, body.surface_node, g)
    x0 = np.empty(net.size)
    x0[list(finger.nodes)] = skin_steady_profile(finger, skin, 33.0)
    x0[list(body.nodes)] = 23.0
    x = _run(net, x0, np.array([37.0]), 0.01, 1000)[-1]
    flux = g * (x[finger.surface_node] - x[body.surface_node])
    return 33.0 - (x[finger.surface_node] - flux * finger.surface_resistance_k_per_w)


def test_finger_without_perfusion_matches_the_analytic_drop_with_contact_resistance() -> None:
    for name in ("copper", "nylon"):
        t_skin, _ = surface_temperatures_rc(SKIN, 33.0, MATERIALS[name], 23.0, 3e-3, [10.0])
        assert _finger_drop(name, 3e-3, perfusion=False) == pytest.approx(33.0 - t_skin[0], abs=0.1)


def test_fingertip_cools_about_5_c_in_10_s_on_copper_and_less_on_plastic() -> None:
    # Ho & Jones 2006 (via Jones, Scholarpedia 4(5):7955): up to ~5 C in 10 s on room-temperature
    # copper, < 2 C on plastic; the ideal (Rc = 0) semi-infinite contact would give 9.7 C.
    copper = _finger_drop("copper", 3e-3, perfusion=True)
    acrylic = _finger_drop("acrylic", 3e-3, perfusion=True)
    ideal = 33.0 - contact_temperature(SKIN, 33.0, MATERIALS["copper"], 23.0)
    assert ideal == pytest.approx(9.7, abs=0.1)
    assert 4.0 < copper < 6.0
    assert acrylic < 2.0
