"""Each control loop's plant, linearised on a station's model with its loads: for margins.

A loop (server/control/fourchannel.py LOOPS) is a PID whose output u becomes one side's current
(i_m = -u for master_temp, +u for master_flux, i_s = -u for slave_temp and slave_flux: the signs
of FourChannel._coupled_currents), measured by one sensor (display / robot face thermocouple, the
master / slave flux sensor with its gain). Its plant P(s) = dy/du is taken from the simulator's
own network (drivers/sim/assembly.py `_build`: the identified stack of a station profile, plus the
loads the simulator models: the operator's finger on the display; the robot finger free or on
each catalogue object), with the Peltier terms linearised about a held current I0 (peltier.py eqs.
1-2):

    d/dI (-alpha I Tf + I^2 R/2) = -alpha Tf + R I0  (into the face plate)
    d/dI ( alpha I Th + I^2 R/2) =  alpha Th + R I0  (into the sink plate)

and alpha I0 on the plates' diagonal (Plant.run_held). I0 > 0 (the loop cooling) and I0 < 0
(heating) give different plants, R I0 against alpha T (~1 vs ~3.8 W/A at 1 A): each direction is
designed for separately. The loop's sampling adds a delay of 1.5 periods (the reading is taken
before the command, held one period: ZOH's half period plus one).

Every P is positive at DC by the sign conventions above (more u, more y), so negative feedback
is the right one; an identified plant of the other sign is the inverted drive excitation.py
refuses before any fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.sim.assembly import _O, INPUTS, PlantConfig, _build, _Layout, _outputs
from drivers.sim.materials import MATERIALS, Material
from drivers.sim.peltier import KELVIN
from server.tuning.sidemodel import FloatArray

#: Loops, with (side, sign from PID output to current, measured output row of assembly.OUTPUTS).
LOOP_SPECS: dict[str, tuple[str, float, str]] = {
    "master_temp": ("master", -1.0, "T_display_c"),
    "master_flux": ("master", 1.0, "flux_sensor_master_w"),
    "slave_temp": ("slave", -1.0, "T_robot_c"),
    "slave_flux": ("slave", -1.0, "flux_sensor_slave_w"),
}
#: The operating point the Peltier terms are linearised at: face ~30 C, sink plate ~27 C.
FACE_C, PLATE_C = 30.0, 27.0
#: The held current of each direction, A (a loop holding a contact draws ~0.5-2 A).
DIRECTION_A = {"cooling": 1.0, "heating": -1.0}
OBJECTS: tuple[str, ...] = tuple(m for m in MATERIALS if m != "skin")


@dataclass(frozen=True)
class LoopPlant:
    """dx/dt = A x + b u, y = c x: one loop's plant for one load and one direction."""

    loop: str
    load: str
    direction: str
    a: FloatArray
    b: FloatArray
    c: FloatArray

    def freq(self, w_rad_s: FloatArray) -> FloatArray:
        """P(jw) at the given angular frequencies (complex array)."""
        lam, vec = np.linalg.eig(self.a)  # modal form: one solve, then any number of w
        left = self.c @ vec
        right = np.linalg.solve(vec, self.b)
        w = np.asarray(w_rad_s, dtype=float)
        return np.asarray((left * right)[None, :] / (1j * w[:, None] - lam[None, :])).sum(axis=1)

    def dc_gain(self) -> float:
        return float(-self.c @ np.linalg.solve(self.a, self.b))


def network(
    cfg: PlantConfig, material: Material, contact: bool
) -> tuple[FloatArray, FloatArray, FloatArray, _Layout]:
    """(A, B, output matrix, layout) of the simulator's whole network touching `material`."""
    net, lay = _build(cfg, material, contact)
    a, b = net.matrices(INPUTS)
    return a, b, _outputs(lay, cfg, contact), lay


def current_input(
    cfg: PlantConfig, a: FloatArray, lay: _Layout, side: str, i0_a: float
) -> tuple[FloatArray, FloatArray]:
    """(A with alpha I0 on the plates' diagonal, b of dI) for one side (module docstring)."""
    mod = cfg.module
    al, r = mod.seebeck_v_per_k, mod.resistance_ohm
    face, hot = (lay.face_m, lay.hot_m) if side == "master" else (lay.face_s, lay.hot_s)
    cap = lay.capacities_j_per_k
    a = a.copy()
    a[face, face] -= al * i0_a / cap[face]
    a[hot, hot] += al * i0_a / cap[hot]
    b = np.zeros(a.shape[0])
    b[face] = (-al * (FACE_C + KELVIN) + r * i0_a) / cap[face]
    b[hot] = (al * (PLATE_C + KELVIN) + r * i0_a) / cap[hot]
    return a, b


def output_row(cfg: PlantConfig, out: FloatArray, name: str) -> FloatArray:
    """The measured output's row; a flux sensor reads (1 + gain_error) x the true flux."""
    row = out[_O[name]].copy()
    if name.startswith("flux"):
        row *= 1.0 + cfg.flux_sensor.gain_error
    return row


def loads_of(loop: str) -> list[tuple[str, Material, bool]]:
    """(load name, object material, contact) the loop meets: the master's loops see the finger
    (the slave's state does not reach the master's plant), slave_temp both free (neutral
    regulation before contact) and on every object, slave_flux on every object."""
    alu = MATERIALS["aluminum"]
    if loop.startswith("master"):
        return [("finger", alu, False)]
    objs = [(name, MATERIALS[name], True) for name in OBJECTS]
    if loop == "slave_temp":
        return [("free", alu, False), *objs]
    return objs


def loop_plants(cfg: PlantConfig, loop: str, direction: str) -> list[LoopPlant]:
    """Every load's plant of one loop in one direction (`DIRECTION_A`)."""
    side, sign, name = LOOP_SPECS[loop]
    out: list[LoopPlant] = []
    for load, material, contact in loads_of(loop):
        a, _b, rows, lay = network(cfg, material, contact)
        a_i, b_i = current_input(cfg, a, lay, side, DIRECTION_A[direction])
        out.append(LoopPlant(loop, load, direction, a_i, sign * b_i, output_row(cfg, rows, name)))
    return out
