"""A minimal lumped two-sided plant, for the controller and supervisor tests only.

Not the project's simulator (drivers/sim/plant.py): a deliberately small, independent model so the
control tests do not depend on that one's details. Nodes and equations (explicit Euler, dt <= 1 ms):

Master: finger skin node T_f (capacity C_f, perfused towards a 37 C core through G_core) | contact
resistance R_cm (seed eq. 8: phi_m = (T_f - T_d)/R_cm) | display face node T_d (C_face) | Peltier
| hot plate T_p (C_plate) | sink at ambient through G_sink.
Slave: robot face T_s (C_face) | Peltier | plate | sink; in contact, R_cs to the object's surface
node T_o (seed eq. 11: phi_s = (T_s - T_o)/R_cs), which is tied to the object's bulk temperature
through G_o = e A / sqrt(t0) with capacity C_o = e A sqrt(t0), t0 = 1 s: a one-node stand-in for
the semi-infinite impedance 1/(e sqrt(s)) at the 1 s time scale (REFERENCES.md section 1).

Peltier (standard balance, Mechanical Engineers' Handbook vol. 4 p. 422), face = "cold" side for
positive current: Q_face_out = a I T_face_K - I^2 R/2 - K (T_p - T_face), Q_plate_in = a I T_p_K
+ I^2 R/2 - K (T_p - T_face); a, R, K of the seed's Table I module with N = 31 couples
(a = 0.01252 V/K, R = 1.002 ohm, K = 0.0585 W/K).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from drivers.base import ChannelReading, DriveCommand, DriveMode, Side
from drivers.sim.materials import MATERIALS, Material

ALPHA_V_PER_K = 0.01252
R_OHM = 1.002
K_W_PER_K = 0.0585
AREA_M2 = 15e-3 * 15e-3
KELVIN = 273.15


@dataclass
class _Side:
    face_c: float
    plate_c: float
    current_a: float = 0.0


class LumpedPlant:
    def __init__(
        self,
        *,
        ambient_c: float = 25.0,
        finger_c: float = 34.0,
        display_c: float = 32.0,
        robot_c: float = 32.0,
        noise_c: float = 0.0,
        seed: int = 0,
        c_face_j_per_k: float = 0.6,
        c_plate_j_per_k: float = 3.0,
        g_sink_w_per_k: float = 2.0,
    ) -> None:
        self.time_s = 0.0
        self.ambient_c = ambient_c
        self.finger_c = finger_c
        self.core_c = 37.0
        self.c_finger = 1.5
        self.g_core = 0.08
        self.r_cm = 1.5e-3 / AREA_M2  # skin contact ~1.5e-3 m^2 K/W
        self.r_cs = 3e-4 / AREA_M2
        self.c_face = c_face_j_per_k
        self.c_plate = c_plate_j_per_k
        self.g_sink = g_sink_w_per_k
        self.master = _Side(display_c, ambient_c)
        self.slave = _Side(robot_c, ambient_c)
        self.material: Material | None = None
        self.object_bulk_c = 0.0
        self.object_surface_c = 0.0
        self.noise_c = noise_c
        self._rng = random.Random(seed)
        self.fault: str | None = None  # "nan" | "frozen" | "stale" | "offset" on the master sensor
        self.offset_c = -5.0
        self._frozen: ChannelReading | None = None
        self._seq = 0

    def touch(self, material: str | Material, object_c: float) -> None:
        self.material = MATERIALS[material] if isinstance(material, str) else material
        self.object_bulk_c = object_c
        self.object_surface_c = object_c

    def release(self) -> None:
        self.material = None

    @property
    def phi_master_w(self) -> float:
        return (self.finger_c - self.master.face_c) / self.r_cm

    @property
    def phi_slave_w(self) -> float:
        if self.material is None:
            return 0.0
        return (self.slave.face_c - self.object_surface_c) / self.r_cs

    @staticmethod
    def _current(cmd: DriveCommand) -> float:
        if cmd.mode is DriveMode.CURRENT:
            return max(-2.87, min(2.87, cmd.value))
        if cmd.mode is DriveMode.VOLTAGE:
            return max(-2.87, min(2.87, cmd.value / R_OHM))
        return 0.0

    def command(self, master: DriveCommand, slave: DriveCommand) -> None:
        self.master.current_a = self._current(master)
        self.slave.current_a = self._current(slave)

    def _peltier(self, side: _Side, load_w: float, dt: float) -> None:
        i = side.current_a
        dt_k = side.plate_c - side.face_c
        q_face_out = (
            ALPHA_V_PER_K * i * (side.face_c + KELVIN) - i * i * R_OHM / 2 - K_W_PER_K * dt_k
        )
        q_plate_in = (
            ALPHA_V_PER_K * i * (side.plate_c + KELVIN) + i * i * R_OHM / 2 - K_W_PER_K * dt_k
        )
        q_sink = self.g_sink * (side.plate_c - self.ambient_c)
        side.face_c += dt * (load_w - q_face_out) / self.c_face
        side.plate_c += dt * (q_plate_in - q_sink) / self.c_plate

    def step(self, dt_s: float) -> None:
        n = max(1, math.ceil(dt_s / 1e-3))
        h = dt_s / n
        for _ in range(n):
            phi_m = self.phi_master_w
            phi_s = self.phi_slave_w
            self.finger_c += (
                h * (self.g_core * (self.core_c - self.finger_c) - phi_m) / self.c_finger
            )
            self._peltier(self.master, phi_m, h)
            self._peltier(self.slave, -phi_s, h)
            if self.material is not None:
                e_a = self.material.effusivity * AREA_M2
                self.object_surface_c += (
                    h * (phi_s - e_a * (self.object_surface_c - self.object_bulk_c)) / e_a
                )
            self.time_s += h

    def sense(self) -> tuple[ChannelReading, ChannelReading]:
        self._seq += 1
        noise = self._rng.gauss
        sd = self.noise_c

        def reading(side: Side, s: _Side, flux: float, contact: bool) -> ChannelReading:
            return ChannelReading(
                side=side,
                board_time_s=self.time_s,
                face_temp_c=s.face_c + (noise(0.0, sd) if sd else 0.0),
                plate_temp_c=s.plate_c,
                flux_w=flux + (noise(0.0, 10 * sd) if sd else 0.0),
                current_a=s.current_a,
                voltage_v=ALPHA_V_PER_K * (s.plate_c - s.face_c) + s.current_a * R_OHM,
                contact=contact,
                received_s=self.time_s,
                seq=self._seq,
            )

        m = reading(Side.MASTER, self.master, self.phi_master_w, True)
        s = reading(Side.SLAVE, self.slave, self.phi_slave_w, self.material is not None)
        if self.fault == "nan":
            m = _replace(m, face_temp_c=math.nan)
        elif self.fault == "frozen":
            if self._frozen is None:
                self._frozen = m
            m = _replace(self._frozen, board_time_s=self.time_s, seq=self._seq)
        elif self.fault == "stale":
            if self._frozen is None:
                self._frozen = m
            m = self._frozen
        elif self.fault == "offset":
            m = _replace(m, face_temp_c=m.face_temp_c + self.offset_c)
        return m, s


def _replace(r: ChannelReading, **changes: object) -> ChannelReading:
    from dataclasses import replace

    return replace(r, **changes)  # type: ignore[arg-type]
