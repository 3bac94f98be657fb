"""The seed's lumped contact model (eqs. 8-13): each side as two capacities through one resistance.

Master (finger h, display d) and slave (robot finger s, object o), no control law (the seed's
Fig. 5):

    phi_m = (T_h - T_d) / R_m            (8)      phi_s = (T_s - T_o) / R_s            (11)
    c_h dT_h/dt = -phi_m                 (9)      c_s dT_s/dt = -phi_s                 (12)
    c_d dT_d/dt = +phi_m                 (10)     c_o dT_o/dt = +phi_s                 (13)

The seed prints (9) and (12) with a plus sign; the body that gives heat must cool, so the sign is
corrected here (the seed's Fig. 5 curves converge, which only the corrected signs do). Each pair
has the closed-form solution (two capacities through a resistance, the RC analogy of seed eq. 7):

    T_final = (c1 T1 + c2 T2) / (c1 + c2),   tau = R c1 c2 / (c1 + c2),
    T1(t) = T_final + (T1(0) - T_final) exp(-t/tau), likewise T2,

which `pair_closed_form` evaluates and the tests compare the stepped model with. The lumped model
has no transient of contact (its flux starts at dT/R and decays exponentially, not as 1/sqrt(t));
plant.py is the model that has one. The seed gives no values for R and c; `FIG5` takes them from the
materials the seed names: a fingertip pad 15 x 15 x 2 mm of skin (c_h = 1100*3300*4.5e-7 = 1.63
J/K), the display's plate and sensor (0.68 J/K), the finger's contact resistance 3e-3 m^2 K/W over
2.25 cm^2 (13.3 K/W); the robot's plate (0.68 J/K), a 15 x 15 x 10 mm aluminium block (2702*903*
2.25e-6 = 5.49 J/K), 5e-4 m^2 K/W over 2.25 cm^2 (2.2 K/W).

Imports numpy and drivers.sim.network only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from drivers.sim.network import FloatArray, ThermalNetwork, discretize


@dataclass(frozen=True, slots=True)
class LumpedPair:
    """Two capacities c1, c2 [J/K] through a resistance R [K/W] (eqs. 8-10 or 11-13)."""

    resistance_k_per_w: float
    c1_j_per_k: float
    c2_j_per_k: float

    @property
    def final_weight(self) -> float:
        return self.c1_j_per_k / (self.c1_j_per_k + self.c2_j_per_k)

    @property
    def tau_s(self) -> float:
        c1, c2 = self.c1_j_per_k, self.c2_j_per_k
        return self.resistance_k_per_w * c1 * c2 / (c1 + c2)

    def closed_form(
        self, t1_c: float, t2_c: float, time_s: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(T1, T2, phi) at the given times, analytic (module docstring)."""
        t = np.asarray(time_s, dtype=float)
        final = self.final_weight * t1_c + (1.0 - self.final_weight) * t2_c
        decay = np.exp(-t / self.tau_s)
        t1 = final + (t1_c - final) * decay
        t2 = final + (t2_c - final) * decay
        return t1, t2, (t1 - t2) / self.resistance_k_per_w

    def stepped(
        self, t1_c: float, t2_c: float, dt_s: float, steps: int
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The same by stepping eqs. 8-10 as a two-node network (exact ZOH, network.py)."""
        net = ThermalNetwork()
        a = net.add_node("1", self.c1_j_per_k)
        b = net.add_node("2", self.c2_j_per_k)
        net.link(a, b, 1.0 / self.resistance_k_per_w)
        mat_a, mat_b = net.matrices([])
        phi, _ = discretize(mat_a, mat_b, dt_s)
        x = np.array([t1_c, t2_c])
        out = np.empty((steps + 1, 2))
        out[0] = x
        for k in range(steps):
            x = phi @ x
            out[k + 1] = x
        return out[:, 0], out[:, 1], (out[:, 0] - out[:, 1]) / self.resistance_k_per_w


@dataclass(frozen=True, slots=True)
class LumpedTeleoperator:
    """Both sides of the seed's Fig. 5: master (finger, display) and slave (robot, object)."""

    master: LumpedPair
    slave: LumpedPair

    def run(
        self,
        finger_c: float,
        display_c: float,
        robot_c: float,
        object_c: float,
        duration_s: float,
        rate_hz: float = 100.0,
    ) -> dict[str, FloatArray]:
        """Columns t_s, T_finger_c, T_display_c, T_robot_c, T_object_c, phi_master_w,
        phi_slave_w."""
        steps = round(duration_s * rate_hz)
        dt = 1.0 / rate_hz
        th, td, phi_m = self.master.stepped(finger_c, display_c, dt, steps)
        ts, to, phi_s = self.slave.stepped(robot_c, object_c, dt, steps)
        return {
            "t_s": np.arange(steps + 1, dtype=np.float64) * dt,
            "T_finger_c": th,
            "T_display_c": td,
            "T_robot_c": ts,
            "T_object_c": to,
            "phi_master_w": phi_m,
            "phi_slave_w": phi_s,
        }


_AREA_M2 = 15e-3 * 15e-3
FIG5 = LumpedTeleoperator(
    master=LumpedPair(3e-3 / _AREA_M2, 1100.0 * 3300.0 * _AREA_M2 * 2e-3, 0.68),
    slave=LumpedPair(5e-4 / _AREA_M2, 0.68, 2702.0 * 903.0 * _AREA_M2 * 10e-3),
)
"""The Fig. 5 parameters of the module docstring."""
