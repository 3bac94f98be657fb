"""The two sides of the thermal teleoperator assembled into one plant, stepped by dt.

Master (seed Fig. 3), from the operator inward:
    skin cells over a 37 C perfused core (conduction.py) --Rc_finger-- flux-sensor copper layer
    --R_sensor (thermopile)-- display Peltier face plate ==Peltier (peltier.py)== sink-side plate
    --grease-- heat sink --fins-- ambient
Slave (seed Fig. 4), from the robot outward:
    ambient --fins-- heat sink --grease-- sink-side plate ==Peltier== robot face plate
    --R_sensor-- flux-sensor copper layer --Rc_object-- object cells (conduction.py), back insulated
Out of contact the robot's sensor layer and the object's surface lose heat to the ambient by natural
convection (h ~ 10 W/(m^2 K), Incropera Table 1.1: 2-25 for free convection in air).

Every node obeys the network balance of network.py; the Peltier terms of peltier.py eqs. (1)-(2)
enter as heat inputs, P_face = -alpha I Tc + I^2 R/2 into the face plate and
P_sink = alpha I Th + I^2 R/2 into the sink plate, with the conductance K as a link between the
plates. The alpha I T terms use the temperatures at the start of each step (their relative change in
1 ms is ~1e-4, far below the sensors' resolution); everything else is stepped exactly.

Quantities (the seed's eqs. 8 and 11 give the signs):
- phi_master_w: heat from the finger into the display, across the finger's contact resistance;
- phi_slave_w: heat from the robot finger into the object, zero out of contact;
- T_finger_c / T_object_c: the true skin and object *surface* temperatures (extrapolated from the
  first cell through its half width);
- T_display_c / T_robot_c: the true temperatures of the flux sensors' copper layers, where the
  integrated thermocouples sit; `sense()` adds the sensors' noise and resolution;
- the heat-flux sensors measure the flux through their thermopile (between the copper layer and the
  Peltier face), which lags the interface flux by the layer's heat storage, as the real sensor does.

Imports numpy and drivers (base, sim) only.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from drivers.base import ChannelReading, Side
from drivers.sim.assembly import (  # noqa: F401  (INPUTS, OUTPUTS, PlantConfig: public here too)
    _O,
    COPPER,
    INPUTS,
    OUTPUTS,
    PlantConfig,
    PlantTruth,
    _build,
    _Layout,
    _outputs,
)
from drivers.sim.conduction import (
    skin_steady_profile,
)
from drivers.sim.materials import Material
from drivers.sim.network import FloatArray, discretize
from drivers.sim.peltier import KELVIN
from drivers.sim.sensors import NormalStream

_Caches = tuple[
    dict[tuple[str, float, float], "_Layout"], dict[tuple[int, bool, float], FloatArray]
]
#: Networks and discretisations per PlantConfig (read-only once built), shared by every Plant of
#: an equal config so that preparing the catalogue (SimBoard.connect) is paid once per process;
#: the few most recent configs only (a parameter sweep must not grow memory).
_SHARED: dict[PlantConfig, _Caches] = {}
_SHARED_MAX = 4


def _shared_caches(config: PlantConfig) -> _Caches:
    try:
        hash(config)
    except TypeError:  # a config with an unhashable part: caches of its own
        return ({}, {})
    caches = _SHARED.pop(config, None)
    if caches is None:
        caches = ({}, {})
        while len(_SHARED) >= _SHARED_MAX:
            del _SHARED[next(iter(_SHARED))]  # the least recently used
    _SHARED[config] = caches  # most recent last
    return caches


def _material_key(material: Material) -> tuple[str, float, float]:
    """What the caches know an object by: its name and the two properties conduction uses."""
    return (material.name, material.effusivity, material.diffusivity)


class Plant:
    """Both sides of the teleoperator; see the module docstring. Not thread-safe.

    `step(dt_s, i_master_a, i_slave_a)` advances by dt with the currents held (positive cools
    the contact face). Discretisations are cached per (dt, contact), so use a few fixed steps.
    """

    def __init__(self, config: PlantConfig | None = None, seed: int | None = 0) -> None:
        self.config = config or PlantConfig()
        self.time_s = 0.0
        self._noise = NormalStream(seed)
        self._i_m = 0.0
        self._i_s = 0.0
        self._contact = False
        self._contact_changed_s = -1e9
        self._material = self.config.material
        self._layouts, self._disc = _shared_caches(self.config)
        #: discretisations this plant computed itself (not found in the caches): each is an
        #: `expm`, 1-80 ms, that a real-time tick should never pay (drivers/sim/prepare.py)
        self.discretizations = 0
        cfg = self.config
        self._set_material(self._material)
        lay = self._lay
        x = np.empty(lay.n)
        if lay.skin is not None:
            x[list(lay.skin.nodes)] = skin_steady_profile(lay.skin, cfg.skin, cfg.finger_temp_c)
        x[[lay.sensor_m, lay.face_m]] = cfg.display_temp_c
        x[[lay.sensor_s, lay.face_s]] = cfg.robot_temp_c
        x[[lay.hot_m, lay.sink_m, lay.hot_s, lay.sink_s]] = cfg.ambient_c
        x[list(lay.obj.nodes)] = cfg.object_temp_c
        inputs = np.array([cfg.skin.core_temp_c, cfg.ambient_c, 0.0, 0.0, 0.0, 0.0])
        self._v = np.concatenate([x, inputs])
        self._w = self._v.copy()
        self._inputs_on = False
        self._y: list[float] | None = None  # truth_values() of the current state, once computed
        self._m = self._matrix(1e-3)
        self._m_dt, self._m_contact, self._m_lay = 1e-3, self._contact, self._lay

    # -- structure -------------------------------------------------------------------------
    def _layout_for(self, material: Material) -> _Layout:
        """The network of the plant touching `material` (built once per material, cached)."""
        key = _material_key(material)
        lay = self._layouts.get(key)
        if lay is None:
            for contact in (False, True):
                net, lay_c = _build(self.config, material, contact)
                a, b = net.matrices(INPUTS)
                if lay is None:
                    lay = lay_c
                lay.a[contact], lay.b[contact] = a, b
                lay.out[contact] = _outputs(lay, self.config, contact)
            assert lay is not None
            self._layouts[key] = lay
        return lay

    def _set_material(self, material: Material) -> None:
        lay = self._layout_for(material)
        self._lay = lay
        self._material = material
        mod = self.config.module
        self._alpha = mod.seebeck_v_per_k
        self._half_r = 0.5 * mod.resistance_ohm
        self._ix = (lay.face_m, lay.hot_m, lay.face_s, lay.hot_s)

    def _matrix(self, dt_s: float, contact: bool | None = None) -> FloatArray:
        contact = self._contact if contact is None else contact
        return self._disc_for(self._lay, contact, dt_s)

    def prepare(self, materials: Iterable[Material], dt_s: float) -> None:
        """Build, ahead of time, what touching each of `materials` and stepping by `dt_s` need
        (the network and both contact states' discretisations, ~1-2 ms each on this machine,
        up to tens of ms when it is loaded), so a later `touch`/`release` inside a real-time
        tick only switches to cached matrices. The physics is the same: the very matrices a
        first `touch` would have computed."""
        for material in materials:
            lay = self._layout_for(material)
            for contact in (False, True):
                self._disc_for(lay, contact, dt_s)

    def knows(self, material: Material, dt_s: float) -> bool:
        """Whether touching `material` and stepping by `dt_s` needs no computation."""
        lay = self._layouts.get(_material_key(material))
        return lay is not None and all((id(lay), c, dt_s) in self._disc for c in (False, True))

    def install(
        self,
        key: tuple[str, float, float],
        lay: _Layout,
        discs: dict[bool, FloatArray],
        dt_s: float,
    ) -> None:
        """Adopt a layout and its discretisations computed elsewhere (drivers/sim/prepare.py,
        from this very config); a layout already built here is kept, with its matrices."""
        if key in self._layouts:
            return
        self._layouts[key] = lay
        for contact, m in discs.items():
            self._disc[(id(lay), contact, dt_s)] = m

    def _disc_for(self, lay: _Layout, contact: bool, dt_s: float) -> FloatArray:
        key = (id(lay), contact, dt_s)
        m = self._disc.get(key)
        if m is None:
            self.discretizations += 1
            phi, gamma = discretize(lay.a[contact], lay.b[contact], dt_s)
            m = np.ascontiguousarray(np.hstack([phi, gamma]))
            # Entries below 1e-30 are physically nothing, but their products with the state can
            # underflow into subnormal numbers, which multiply ~100x slower on x86.
            m[np.abs(m) < 1e-30] = 0.0
            self._disc[key] = m
        return m

    @property
    def size(self) -> int:
        """Number of thermal nodes."""
        return self._lay.n

    @property
    def contact(self) -> bool:
        return self._contact

    @property
    def material(self) -> Material:
        return self._material

    # -- dynamics --------------------------------------------------------------------------
    def step(self, dt_s: float, i_master_a: float, i_slave_a: float) -> None:
        """Advance by dt_s with both currents held (A, positive cools the contact face)."""
        if (
            dt_s != self._m_dt
            or self._contact is not self._m_contact
            or self._lay is not self._m_lay
        ):
            self._m = self._matrix(dt_s)
            self._m_dt, self._m_contact, self._m_lay = dt_s, self._contact, self._lay
        v = self._v
        n = self._lay.n
        if i_master_a or i_slave_a:
            fm, hm, fs, hs = self._ix
            a, hr = self._alpha, self._half_r
            jm = hr * i_master_a * i_master_a
            js = hr * i_slave_a * i_slave_a
            v[n + 2 :] = (
                jm - a * i_master_a * (v.item(fm) + KELVIN),
                jm + a * i_master_a * (v.item(hm) + KELVIN),
                js - a * i_slave_a * (v.item(fs) + KELVIN),
                js + a * i_slave_a * (v.item(hs) + KELVIN),
            )
            self._inputs_on = True
        elif self._inputs_on:  # drive just turned off: clear the Peltier inputs of both buffers
            v[n + 2 :] = 0.0
            self._w[n + 2 :] = 0.0
            self._inputs_on = False
        # Double buffer: the product lands in the other vector's state part (no copy); the
        # constant inputs (core, ambient) are the same in both buffers.
        other = self._w
        np.dot(self._m, v, out=other[:n])
        self._v, self._w = other, v
        self._i_m = i_master_a
        self._i_s = i_slave_a
        self.time_s += dt_s
        self._y = None

    def run_held(
        self, dt_s: float, steps: int, i_master_a: float = 0.0, i_slave_a: float = 0.0
    ) -> FloatArray:
        """OUTPUTS at the start of each of `steps` steps of dt_s, currents held: in closed form.

        With the currents held the plant is linear and time-invariant, the Peltier alpha I T terms
        included (as diagonal terms: exact here, where `step` takes them from the start of each
        step). A = C^-1 S with S symmetric (a network of conductances), so
        C^1/2 A C^-1/2 = Q diag(lambda) Q^T and

            x(t) = x_ss + C^-1/2 Q exp(lambda t) Q^T C^1/2 (x(0) - x_ss),

        evaluated at all sample times at once in numpy: the open-loop path of the simulator
        (coupling "none", sweeps), 3-4x faster than stepping per tick. The plant is left at
        the end, as after `steps` calls of `step`. Returns an array (steps, len(OUTPUTS)).
        """
        lay, contact = self._lay, self._contact
        n = lay.n
        cap = lay.capacities_j_per_k
        a = lay.a[contact].copy()
        fm, hm, fs, hs = self._ix
        al, hr = self._alpha, self._half_r
        a[fm, fm] -= al * i_master_a / cap[fm]
        a[hm, hm] += al * i_master_a / cap[hm]
        a[fs, fs] -= al * i_slave_a / cap[fs]
        a[hs, hs] += al * i_slave_a / cap[hs]
        u = self._v[n:].copy()
        jm, js = hr * i_master_a**2, hr * i_slave_a**2
        u[2:] = (
            jm - al * i_master_a * KELVIN,
            jm + al * i_master_a * KELVIN,
            js - al * i_slave_a * KELVIN,
            js + al * i_slave_a * KELVIN,
        )
        forcing = lay.b[contact] @ u
        x_ss = np.linalg.solve(a, -forcing)
        root = np.sqrt(cap)
        sym = root[:, None] * a / root[None, :]
        lam, q = np.linalg.eigh(0.5 * (sym + sym.T))
        to_state = q / root[:, None]  # C^-1/2 Q
        y0 = (q.T * root[None, :]) @ (self._v[:n] - x_ss)
        out = lay.out[contact]
        weights = (out @ to_state) * y0[None, :]  # (n_out, n)
        y_ss = out @ x_ss
        result = np.empty((steps, out.shape[0]))
        # exp(lambda (k0 + j) dt) = exp(lambda j dt) exp(lambda k0 dt): one table of exponentials
        # for a chunk, the chunk's offset folded into the weights, so each chunk is one product.
        # Both factors are flushed to 0 below 1e-150 so that no product is a (slow) subnormal.
        chunk = min(steps, 10_000)
        base = np.exp(np.maximum(np.outer(np.arange(chunk) * dt_s, lam), -700.0))
        base[base < 1e-150] = 0.0
        for k0 in range(0, steps, chunk):
            k1 = min(steps, k0 + chunk)
            offset = np.exp(np.maximum(lam * (k0 * dt_s), -700.0))
            offset[offset < 1e-150] = 0.0
            w = weights * offset[None, :]
            w[np.abs(w) < 1e-150] = 0.0
            result[k0:k1] = base[: k1 - k0] @ w.T + y_ss
        self._v[:n] = x_ss + to_state @ (np.exp(lam * steps * dt_s) * y0)
        self._i_m, self._i_s = i_master_a, i_slave_a
        self.time_s += steps * dt_s
        self._y = None
        return result

    def touch(self, material: Material, object_temp_c: float) -> None:
        """The slave makes contact with a fresh object of `material` at a uniform temperature."""
        if material.name == "skin":
            raise ValueError("skin is the operator's finger, not an object")
        old = self._lay
        self._set_material(material)
        lay = self._lay
        if lay is not old:
            v = np.empty(lay.n + len(INPUTS))
            keep = (
                "sensor_m",
                "face_m",
                "hot_m",
                "sink_m",
                "sensor_s",
                "face_s",
                "hot_s",
                "sink_s",
            )
            for name in keep:
                v[getattr(lay, name)] = self._v[getattr(old, name)]
            if lay.skin is not None and old.skin is not None:
                v[list(lay.skin.nodes)] = self._v[list(old.skin.nodes)]
            v[lay.n :] = self._v[old.n :]
            self._v = v
            self._w = v.copy()
        self._v[list(lay.obj.nodes)] = object_temp_c
        if not self._contact:
            self._contact_changed_s = self.time_s
        self._contact = True
        self._y = None

    def release(self) -> None:
        """The slave breaks contact (the object stays where it is, cooling in the air)."""
        if self._contact:
            self._contact_changed_s = self.time_s
        self._contact = False
        self._y = None

    # -- observation ------------------------------------------------------------------------
    def state(self) -> FloatArray:
        """A copy of the node temperatures, deg C."""
        return self._v[: self._lay.n].copy()

    def truth_vector(self) -> FloatArray:
        """OUTPUTS at the current state, as one array (cheap: one matrix-vector product)."""
        return self._lay.out[self._contact] @ self._v[: self._lay.n]

    def truth_values(self) -> list[float]:
        """OUTPUTS at the current state as floats, computed once per state (a tick's read, its
        fault check and its recorded sample share one product). Do not modify the list."""
        y = self._y
        if y is None:
            y = self._y = (self._lay.out[self._contact] @ self._v[: self._lay.n]).tolist()
        return y

    def output_matrix(self, contact: bool | None = None) -> FloatArray:
        """The matrix that maps `state()` to OUTPUTS (for the current contact state by default)."""
        return self._lay.out[self._contact if contact is None else contact]

    def step_matrix(self, dt_s: float, contact: bool | None = None) -> FloatArray:
        """[Phi | Gamma] of one step: next state = Phi @ state + Gamma @ inputs (INPUTS order)."""
        return self._matrix(dt_s, contact)

    def inputs(self) -> FloatArray:
        """The current input vector u (INPUTS order: core, ambient, then the Peltier heats, W)."""
        return self._v[self._lay.n :].copy()

    @property
    def object_nodes(self) -> tuple[int, ...]:
        """Node indices of the object's cells, surface first."""
        return self._lay.obj.nodes

    @property
    def peltier_nodes(self) -> tuple[int, int, int, int]:
        """Node indices (display face, display sink plate, robot face, robot sink plate)."""
        return self._ix

    def voltages(self) -> tuple[float, float]:
        """Terminal voltages (master, slave) at the last currents, V (peltier.py eq. 3)."""
        v = self._v
        fm, hm, fs, hs = self._ix
        mod = self.config.module
        return (
            mod.voltage(self._i_m, v.item(hm) - v.item(fm)),
            mod.voltage(self._i_s, v.item(hs) - v.item(fs)),
        )

    def plate_difference_k(self, side: Side) -> float:
        """Th - Tc of one side's module, K (for voltage drive)."""
        v = self._v
        fm, hm, fs, hs = self._ix
        if side is Side.MASTER:
            return v.item(hm) - v.item(fm)
        return v.item(hs) - v.item(fs)

    def truth(self) -> PlantTruth:
        y = self.truth_values()
        vm, vs = self.voltages()
        return PlantTruth(
            time_s=self.time_s,
            T_finger_c=y[0],
            T_display_c=y[1],
            T_robot_c=y[2],
            T_object_c=y[3],
            phi_master_w=y[4],
            phi_slave_w=y[5],
            T_display_plate_c=y[6],
            T_robot_plate_c=y[7],
            flux_sensor_master_w=y[8],
            flux_sensor_slave_w=y[9],
            i_master_a=self._i_m,
            i_slave_a=self._i_s,
            v_master_v=vm,
            v_slave_v=vs,
            contact=self._contact,
        )

    def contact_switch(self) -> bool:
        """The slave's pressure switch output (debounced true contact)."""
        since = self.time_s - self._contact_changed_s
        return self.config.contact_switch.state(self._contact, since + 1e-12)

    def sense_values(self) -> tuple[float, float, float, float, float, float, float, float, bool]:
        """Sensed (display face, display plate, master flux, robot face, robot plate, slave flux)
        temperatures [C] and fluxes [W], then the voltages (master, slave) and the contact switch.

        The raw numbers behind `sense()`, for callers that build their own readings.
        """
        y = self.truth_values()
        vm, vs = self.voltages()
        tc, fsens = self.config.thermocouple, self.config.flux_sensor
        n1, n2, n3, n4, n5, n6 = self._noise.take(6)
        return (
            tc.measure(y[1], n1),
            tc.measure(y[6], n2),
            fsens.measure(y[8], n3),
            tc.measure(y[2], n4),
            tc.measure(y[7], n5),
            fsens.measure(y[9], n6),
            vm,
            vs,
            self.contact_switch(),
        )

    def sense(self) -> tuple[ChannelReading, ChannelReading]:
        """(master, slave) readings with the sensors' noise and resolution."""
        dm, pm, fm, ds, ps, fs, vm, vs, switch = self.sense_values()
        t = self.time_s
        master = ChannelReading(
            Side.MASTER, t, dm, pm, fm, self._i_m, vm, self.config.finger_present
        )
        slave = ChannelReading(Side.SLAVE, t, ds, ps, fs, self._i_s, vs, switch)
        return master, slave

    @property
    def currents(self) -> tuple[float, float]:
        """The currents (master, slave) held over the last step, A."""
        return self._i_m, self._i_s

    def state_into(self, out: FloatArray) -> None:
        """Copy the node temperatures into `out` (a preallocated row; no allocation)."""
        out[:] = self._v[: self._lay.n]
