"""Contact temperature and the analytic flux solutions against the figures of REFERENCES section
1."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.conduction import SkinParams
from drivers.sim.contact import (
    constant_flux_surface_rise,
    contact_temperature,
    step_flux_density,
    step_flux_density_rc,
    surface_temperatures_rc,
)
from drivers.sim.materials import MATERIALS

REQUIRED = [
    "aluminum",
    "copper",
    "stainless_steel",
    "glass",
    "marble",
    "nylon",
    "acrylic",
    "pvc",
    "polyethylene",
    "rubber",
    "pine",
    "oak",
    "cork",
    "polystyrene_foam",
    "skin",
]

# Ideal contact temperature of a 33 C finger (e = 1,100) on objects at 23 C, REFERENCES section 1.
HANDBOOK_TC = {
    "copper": 23.3,
    "aluminum": 23.4,
    "stainless_steel": 24.3,
    "marble": 26.1,
    "glass": 27.0,
    "nylon": 29.2,
    "acrylic": 29.6,
    "oak": 30.0,
    "cork": 32.2,
    "polystyrene_foam": 32.7,
}


def test_catalogue_has_every_required_material_with_a_source() -> None:
    for name in REQUIRED:
        assert MATERIALS[name].source


@pytest.mark.parametrize(("name", "expected"), sorted(HANDBOOK_TC.items()))
def test_contact_temperature_matches_the_handbook_table(name: str, expected: float) -> None:
    skin = SkinParams().with_effusivity(1100.0).material
    assert skin.effusivity == pytest.approx(1100.0)
    assert contact_temperature(skin, 33.0, MATERIALS[name], 23.0) == pytest.approx(
        expected, abs=0.1
    )


def test_contact_temperature_is_symmetric_and_between_the_two() -> None:
    al, skin = MATERIALS["aluminum"], MATERIALS["skin"]
    assert contact_temperature(skin, 34.0, al, 22.0) == pytest.approx(
        contact_temperature(al, 22.0, skin, 34.0)
    )
    assert 22.0 < contact_temperature(skin, 34.0, al, 22.0) < 34.0


def test_rc_solution_limits() -> None:
    # At t -> 0 the flux is dT/Rc; long after (e_eff Rc)^2 it is the perfect-contact flux.
    e_eff = 1000.0
    assert step_flux_density_rc(e_eff, 10.0, 1e-3, [1e-12])[0] == pytest.approx(1e4, rel=1e-4)
    late = step_flux_density_rc(e_eff, 10.0, 1e-3, [1e4])[0]
    assert late == pytest.approx(step_flux_density(e_eff, 10.0, [1e4])[0], rel=1e-3)


def test_rc_surface_temperatures_start_apart_and_meet_at_tc() -> None:
    skin, cu = MATERIALS["skin"], MATERIALS["copper"]
    t1, t2 = surface_temperatures_rc(skin, 33.0, cu, 23.0, 3e-3, [1e-9, 1e7])
    assert t1[0] == pytest.approx(33.0, abs=1e-3)
    assert t2[0] == pytest.approx(23.0, abs=1e-3)
    tc = contact_temperature(skin, 33.0, cu, 23.0)
    assert t1[1] == pytest.approx(tc, abs=0.01) and t2[1] == pytest.approx(tc, abs=0.01)


def test_constant_flux_rise_is_consistent_with_the_step_solution() -> None:
    # Duhamel: a surface held at dT draws q = e dT/sqrt(pi t); its integral is 2 e dT sqrt(t/pi).
    # Conversely a constant q0 raises the surface by 2 q0 sqrt(t/pi)/e. With q0 = e and t = pi:
    assert constant_flux_surface_rise(1000.0, 1000.0, [math.pi])[0] == pytest.approx(2.0)
    assert np.allclose(step_flux_density(500.0, 2.0, [1 / math.pi]), 1000.0)
