"""Material catalogue: thermal properties near 300 K, each with its source.

Effusivity e = sqrt(k rho c) [W s^0.5 m^-2 K^-1] sets the contact temperature and the
heat-extraction rate a finger feels (Carslaw & Jaeger 1959); diffusivity a = k/(rho c) [m^2/s]
sets how deep a contact probes in time t (~sqrt(a t)).

Sources (abbreviated in the `source` field):
- Incropera: F. P. Incropera, D. P. DeWitt et al., Fundamentals of Heat and Mass Transfer,
  6th ed., Wiley 2007, Tables A.1 (metals) and A.3 (non-metallic solids), at 300 K.
- Callister: W. D. Callister, Materials Science and Engineering, 7th ed., Wiley 2007, Table 19.1.
- Crawford: R. J. Crawford, Plastics Engineering, 3rd ed., Butterworth-Heinemann 1998, Table 1.8.
- Burns 2016: skin thermal properties as compiled for thermal displays; e 1,100-1,780
  (Table 3). The default 1,100 is the value thermal displays use (Jones & Ho 2008).

`group` is the class used when identification accuracy is reported by group.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Material:
    """A homogeneous material: conductivity W/(m K), density kg/m^3, specific heat J/(kg K)."""

    name: str
    conductivity: float
    density: float
    specific_heat: float
    group: str
    source: str

    def __post_init__(self) -> None:
        for label in ("conductivity", "density", "specific_heat"):
            value = getattr(self, label)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{self.name}: {label} must be a positive number, got {value!r}")

    @property
    def effusivity(self) -> float:
        """sqrt(k rho c), W s^0.5 m^-2 K^-1."""
        return math.sqrt(self.conductivity * self.density * self.specific_heat)

    @property
    def diffusivity(self) -> float:
        """k / (rho c), m^2/s."""
        return self.conductivity / (self.density * self.specific_heat)

    @property
    def volumetric_heat_capacity(self) -> float:
        """rho c, J/(m^3 K)."""
        return self.density * self.specific_heat


def _m(name: str, k: float, rho: float, c: float, group: str, source: str) -> Material:
    return Material(name, k, rho, c, group, source)


MATERIALS: dict[str, Material] = {
    m.name: m
    for m in (
        _m("copper", 401.0, 8933.0, 385.0, "metal", "Incropera Table A.1, pure Cu at 300 K"),
        _m("aluminum", 237.0, 2702.0, 903.0, "metal", "Incropera Table A.1, pure Al at 300 K"),
        _m(
            "stainless_steel",
            14.9,
            7900.0,
            477.0,
            "metal",
            "Incropera Table A.1, AISI 304 at 300 K",
        ),
        _m("marble", 2.8, 2680.0, 830.0, "stone_glass", "Incropera Table A.3, marble (Halston)"),
        _m("granite", 2.79, 2630.0, 775.0, "stone_glass", "Incropera Table A.3, granite (Barre)"),
        _m("glass", 1.4, 2500.0, 750.0, "stone_glass", "Incropera Table A.3, plate (soda lime)"),
        _m("polyethylene", 0.46, 950.0, 1850.0, "polymer", "Callister Table 19.1, HDPE"),
        _m("nylon", 0.24, 1140.0, 1670.0, "polymer", "Crawford Table 1.8, nylon 6,6"),
        _m("acrylic", 0.19, 1180.0, 1470.0, "polymer", "Crawford Table 1.8, PMMA"),
        _m("pvc", 0.16, 1400.0, 900.0, "polymer", "Crawford Table 1.8, rigid PVC"),
        _m("rubber", 0.13, 1100.0, 2010.0, "polymer", "Incropera Table A.3, rubber (soft)"),
        _m("oak", 0.17, 545.0, 2385.0, "wood", "Incropera Table A.3, oak across the grain"),
        _m("pine", 0.15, 640.0, 2805.0, "wood", "Incropera Table A.3, yellow pine across grain"),
        _m("cork", 0.039, 120.0, 1800.0, "foam", "Incropera Table A.3, cork board"),
        _m(
            "polystyrene_foam",
            0.032,
            32.0,
            1350.0,
            "foam",
            "Crawford Table 1.8 (k, rho); c from Incropera Table A.3 (extruded polystyrene)",
        ),
        _m(
            "skin",
            0.37,
            1100.0,
            3300.0,
            "tissue",
            "Burns 2016 Table 3 range e 1,100-1,780; displays use ~1,100 (Jones & Ho 2008)",
        ),
    )
}
"""Catalogue by name. `skin` is the operator's fingertip, not an object."""


def get_material(name: str) -> Material:
    """Look a material up by name, with an error that lists the known names."""
    try:
        return MATERIALS[name]
    except KeyError:
        known = ", ".join(sorted(MATERIALS))
        raise KeyError(f"unknown material {name!r}; known: {known}") from None
