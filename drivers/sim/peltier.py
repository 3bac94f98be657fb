"""The Peltier module of the seed's Table I: its parameters, limits and energy balance.

Parameters (seed eqs. 16-17, Table I). Table I gives *material* properties of one Bi2Te3 leg:
Seebeck alpha_leg = 2.02e-4 V/K, resistivity rho = 1.01e-3 ohm cm, conductivity lambda = 1.51e-2
W/(cm K), leg section A = 1 mm^2, leg length L = 1.6 mm, and N = 31. N counts *couples* (one p and
one n leg each), so the module has 2N = 62 legs in series electrically and in parallel thermally:

    alpha = 2 N alpha_leg            = 0.01252 V/K
    R     = N (rho_n L/A + rho_p L/A) = 2 N rho L / A   = 1.002 ohm        (eq. 16)
    K     = N (lam_n A/L + lam_p A/L) = 2 N lam A / L   = 0.0585 W/K       (eq. 17)

Reading N as legs would halve all three; real modules give 4.03-4.09e-4 V/K per couple (datasheets
of the Melcor CP1.0-127-06L, the TM 31-1.4-8.5 and the TEC1-3105T, a 31-couple 15 x 15 mm module),
i.e. ~0.0125 V/K for 31 couples, which confirms couples. (62 legs of 1 mm^2 on 15 x 15 mm is a
typical 28 % fill.)

Energy balance (standard thermoelectric model, e.g. Mechanical Engineers' Handbook, 3rd ed., vol. 4,
Wiley 2006, ch. 12 "Thermoelectric coolers", p. 422), with Tc the contact-face (nominally cold)
plate and Th the heat-sink plate, absolute temperatures, I > 0 cooling the face:

    Qc = alpha I Tc - I^2 R / 2 - K (Th - Tc)      heat absorbed from the face          (1)
    Qh = alpha I Th + I^2 R / 2 - K (Th - Tc)      heat rejected into the sink          (2)
    V  = alpha (Th - Tc) + I R                     terminal voltage                     (3)
    Z  = alpha^2 / (K R)                           figure of merit, 1/K                 (4)

The seed's eqs. 14-15 are garbled as printed: eq. 14 (phi = alpha I (Th - Tc) - K I^2) mixes the
Peltier term with the temperature difference and gives Joule heat a conductance for a coefficient,
and eq. 15 (dTmax = alpha^2 I_hot^2 / (2 K R)) squares a current where a temperature belongs. They
are not used here. Maximum cooling current and temperature difference follow from (1) with Qc = 0:
dQc/dI = 0 gives Imax = alpha Tc / R, and then Th - Tc = Z Tc^2 / 2, whose root for a given Th is

    Tc = (sqrt(1 + 2 Z Th) - 1) / Z,   dTmax = Th - Tc,   Imax = alpha Tc / R               (5)

At Th = 300 K: Z = 2.68e-3 1/K, dTmax = 70.5 K, Imax = 2.87 A, Vmax = alpha dTmax + Imax R = 3.76 V.
(Evaluating Z Th^2 / 2 with the hot side temperature overestimates dTmax by ~70 %.) Datasheets of
such modules give 65-67 K: the ceramic plates' and solder joints' resistances, absent here.

Thermal masses (plant.py uses them): each alumina ceramic plate 15 x 15 x 0.6 mm with half the legs
and solder, ~0.3 J/K, plus the contact plate; the plant's defaults are in PlantConfig.

Imports math and dataclasses only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: 0 deg C in kelvin.
KELVIN = 273.15


@dataclass(frozen=True, slots=True)
class PeltierModule:
    """Whole-module parameters: alpha [V/K], R [ohm], K [W/K]; properties constant (seed II-D)."""

    seebeck_v_per_k: float
    resistance_ohm: float
    conductance_w_per_k: float
    name: str = "peltier"

    @classmethod
    def from_legs(
        cls,
        *,
        couples: int,
        seebeck_leg_v_per_k: float,
        resistivity_ohm_m: float,
        conductivity_w_per_m_k: float,
        leg_area_m2: float,
        leg_length_m: float,
        name: str = "peltier",
    ) -> PeltierModule:
        """Seed eqs. 16-17 for `couples` identical p/n couples (2 * couples legs)."""
        legs = 2 * couples
        return cls(
            seebeck_v_per_k=legs * seebeck_leg_v_per_k,
            resistance_ohm=legs * resistivity_ohm_m * leg_length_m / leg_area_m2,
            conductance_w_per_k=legs * conductivity_w_per_m_k * leg_area_m2 / leg_length_m,
            name=name,
        )

    @classmethod
    def from_table_i(cls) -> PeltierModule:
        """The seed's Table I module (MELCOR, 15 x 15 x 3.2 mm, N = 31 couples)."""
        return cls.from_legs(
            couples=31,
            seebeck_leg_v_per_k=2.02e-4,
            resistivity_ohm_m=1.01e-3 * 1e-2,  # 1.01e-3 ohm cm
            conductivity_w_per_m_k=1.51e-2 * 1e2,  # 1.51e-2 W/(cm K)
            leg_area_m2=1e-6,  # 1 mm^2
            leg_length_m=1.6e-3,  # 1.6 mm
            name="seed Table I (31 couples)",
        )

    @property
    def figure_of_merit_per_k(self) -> float:
        """Z = alpha^2 / (K R), eq. (4)."""
        return self.seebeck_v_per_k**2 / (self.conductance_w_per_k * self.resistance_ohm)

    def _cold_at_max(self, hot_temp_k: float) -> float:
        z = self.figure_of_merit_per_k
        return (math.sqrt(1.0 + 2.0 * z * hot_temp_k) - 1.0) / z

    def delta_t_max(self, hot_temp_k: float) -> float:
        """Largest Th - Tc with no load, K, at a hot-side temperature in kelvin (eq. 5)."""
        return hot_temp_k - self._cold_at_max(hot_temp_k)

    def current_max(self, hot_temp_k: float) -> float:
        """Current of maximum cooling at dTmax, A (eq. 5)."""
        return self.seebeck_v_per_k * self._cold_at_max(hot_temp_k) / self.resistance_ohm

    def voltage_max(self, hot_temp_k: float) -> float:
        """Terminal voltage at Imax and dTmax, V (eq. 3)."""
        return self.voltage(self.current_max(hot_temp_k), self.delta_t_max(hot_temp_k))

    def cooling_max_w(self, hot_temp_k: float) -> float:
        """Qc at Imax with Th = Tc (no temperature difference), W (eq. 1)."""
        i = self.current_max(hot_temp_k)
        return self.seebeck_v_per_k * i * hot_temp_k - 0.5 * i * i * self.resistance_ohm

    def cold_heat_w(self, current_a: float, cold_temp_k: float, hot_temp_k: float) -> float:
        """Qc, heat absorbed from the contact face, W (eq. 1)."""
        return (
            self.seebeck_v_per_k * current_a * cold_temp_k
            - 0.5 * current_a * current_a * self.resistance_ohm
            - self.conductance_w_per_k * (hot_temp_k - cold_temp_k)
        )

    def hot_heat_w(self, current_a: float, cold_temp_k: float, hot_temp_k: float) -> float:
        """Qh, heat rejected at the sink plate, W (eq. 2)."""
        return (
            self.seebeck_v_per_k * current_a * hot_temp_k
            + 0.5 * current_a * current_a * self.resistance_ohm
            - self.conductance_w_per_k * (hot_temp_k - cold_temp_k)
        )

    def voltage(self, current_a: float, hot_minus_cold_k: float) -> float:
        """Terminal voltage, V (eq. 3)."""
        return self.seebeck_v_per_k * hot_minus_cold_k + current_a * self.resistance_ohm

    def current_for_voltage(self, voltage_v: float, hot_minus_cold_k: float) -> float:
        """Current a voltage drive produces against the Seebeck back-EMF, A (eq. 3 inverted)."""
        return (voltage_v - self.seebeck_v_per_k * hot_minus_cold_k) / self.resistance_ohm
