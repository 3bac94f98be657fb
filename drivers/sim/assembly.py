"""How the plant is assembled: configuration, outputs, and the thermal network of both sides.

`_build(config, material, contact)` lays out the master (finger | flux sensor | display Peltier |
sink) and the slave (robot Peltier | flux sensor | object) as one ThermalNetwork (network.py) and
returns the node indices (`_Layout`); `_outputs()` is the matrix from node temperatures to the
quantities of `OUTPUTS`. plant.py steps the result; the physics and its sources are described in
plant.py's module docstring.

Imports numpy and drivers (base, sim) only.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from drivers.sim.conduction import (
    Body,
    SkinParams,
    add_body,
    add_skin,
    widths_for,
)
from drivers.sim.materials import MATERIALS, Material
from drivers.sim.network import FloatArray, ThermalNetwork
from drivers.sim.peltier import PeltierModule
from drivers.sim.sensors import ContactSwitch, HeatFluxSensor, ThermocoupleT

#: Inputs u of the state-space form, in this order.
INPUTS = ("core", "ambient", "p_face_m", "p_sink_m", "p_face_s", "p_sink_s")

#: Rows of `Plant.truth_vector()` (all linear in the state).
OUTPUTS = (
    "T_finger_c",
    "T_display_c",
    "T_robot_c",
    "T_object_c",
    "phi_master_w",
    "phi_slave_w",
    "T_display_plate_c",
    "T_robot_plate_c",
    "flux_sensor_master_w",
    "flux_sensor_slave_w",
    "T_display_face_c",
    "T_robot_face_c",
)
_O = {name: k for k, name in enumerate(OUTPUTS)}

COPPER = MATERIALS["copper"]


@dataclass(frozen=True, slots=True)
class PlantConfig:
    """Everything that defines the plant. Temperatures deg C, SI otherwise.

    Defaults and their sources: contact area 15 x 15 mm (seed II-E); Peltier from Table I; face and
    sink plates 0.6 J/K each (ceramic + legs + solder, REFERENCES section 2); grease to the heat
    sink 0.1 K/W (R'' ~2e-5 m^2 K/W over 2.25 cm^2, silicone grease); a 35 g aluminium heat sink
    (0.035 kg * 903 J/(kg K) ~ 30 J/K) with 2 K/W to ambient (small passive finned sink);
    finger contact resistance 3e-3 m^2 K/W (REFERENCES section 1: reproduces the measured ~5 C in
    10 s on copper, Ho & Jones 2006); robot-to-object 5e-4 m^2 K/W (dry flat contact at light
    pressure, typical range 1e-4..3e-3, ibid.); objects 30 mm deep.
    """

    area_m2: float = 15e-3 * 15e-3
    module: PeltierModule = field(default_factory=PeltierModule.from_table_i)
    skin: SkinParams = field(default_factory=SkinParams)
    finger_contact_resistance_m2k_per_w: float = 3e-3
    object_contact_resistance_m2k_per_w: float = 5e-4
    flux_sensor: HeatFluxSensor = field(default_factory=HeatFluxSensor)
    thermocouple: ThermocoupleT = field(default_factory=ThermocoupleT)
    contact_switch: ContactSwitch = field(default_factory=ContactSwitch)
    face_plate_capacity_j_per_k: float = 0.6
    sink_plate_capacity_j_per_k: float = 0.6
    plate_to_sink_w_per_k: float = 10.0
    sink_capacity_j_per_k: float = 30.0
    sink_to_ambient_w_per_k: float = 0.5
    convection_w_per_m2k: float = 10.0
    object_depth_m: float = 0.03
    finger_present: bool = True
    finger_temp_c: float = 34.0
    display_temp_c: float = 32.0
    robot_temp_c: float = 32.0
    ambient_c: float = 25.0
    material: Material = MATERIALS["aluminum"]
    object_temp_c: float = 22.0

    def with_(self, **changes: object) -> PlantConfig:
        return replace(self, **changes)  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class PlantTruth:
    """What the simulator knows and no sensor measures exactly (see the module docstring)."""

    time_s: float
    T_finger_c: float
    T_display_c: float
    T_robot_c: float
    T_object_c: float
    phi_master_w: float
    phi_slave_w: float
    T_display_plate_c: float
    T_robot_plate_c: float
    flux_sensor_master_w: float
    flux_sensor_slave_w: float
    i_master_a: float
    i_slave_a: float
    v_master_v: float
    v_slave_v: float
    contact: bool


@dataclass(slots=True)
class _Layout:
    """Node indices of one assembled plant (one object material and depth)."""

    n: int
    skin: Body | None
    obj: Body
    sensor_m: int
    face_m: int
    hot_m: int
    sink_m: int
    sensor_s: int
    face_s: int
    hot_s: int
    sink_s: int
    g_finger_w_per_k: float  # skin first cell centre -> master sensor layer
    g_object_w_per_k: float  # slave sensor layer -> object first cell centre
    a: dict[bool, FloatArray] = field(default_factory=dict)
    b: dict[bool, FloatArray] = field(default_factory=dict)
    out: dict[bool, FloatArray] = field(default_factory=dict)
    capacities_j_per_k: FloatArray = field(default_factory=lambda: np.zeros(0))


def _build(cfg: PlantConfig, material: Material, contact: bool) -> tuple[ThermalNetwork, _Layout]:
    net = ThermalNetwork()
    area = cfg.area_m2
    fs = cfg.flux_sensor
    c_sensor = COPPER.volumetric_heat_capacity * fs.copper_thickness_m * area
    g_sensor = area / fs.resistance_m2k_per_w
    g_conv = cfg.convection_w_per_m2k * area
    mod = cfg.module

    skin = add_skin(net, area, cfg.skin, "core") if cfg.finger_present else None
    sensor_m = net.add_node("sensor_m", c_sensor)
    face_m = net.add_node("face_m", cfg.face_plate_capacity_j_per_k)
    hot_m = net.add_node("hot_m", cfg.sink_plate_capacity_j_per_k)
    sink_m = net.add_node("sink_m", cfg.sink_capacity_j_per_k)
    sensor_s = net.add_node("sensor_s", c_sensor)
    face_s = net.add_node("face_s", cfg.face_plate_capacity_j_per_k)
    hot_s = net.add_node("hot_s", cfg.sink_plate_capacity_j_per_k)
    sink_s = net.add_node("sink_s", cfg.sink_capacity_j_per_k)
    obj = add_body(net, "obj", material, widths_for(material, cfg.object_depth_m), area)

    g_finger = 0.0
    if skin is not None:
        g_finger = 1.0 / (
            cfg.finger_contact_resistance_m2k_per_w / area + skin.surface_resistance_k_per_w
        )
        net.link(skin.surface_node, sensor_m, g_finger)
    else:
        net.link_input(sensor_m, "ambient", g_conv)
    g_object = 1.0 / (
        cfg.object_contact_resistance_m2k_per_w / area + obj.surface_resistance_k_per_w
    )
    for sensor, face, hot, sink, p_face, p_sink in (
        (sensor_m, face_m, hot_m, sink_m, "p_face_m", "p_sink_m"),
        (sensor_s, face_s, hot_s, sink_s, "p_face_s", "p_sink_s"),
    ):
        net.link(sensor, face, g_sensor)
        net.link(face, hot, mod.conductance_w_per_k)
        net.link(hot, sink, cfg.plate_to_sink_w_per_k)
        net.link_input(sink, "ambient", cfg.sink_to_ambient_w_per_k)
        net.heat_input(face, p_face)
        net.heat_input(hot, p_sink)
    if contact:
        net.link(sensor_s, obj.surface_node, g_object)
    else:
        net.link_input(sensor_s, "ambient", g_conv)
        if g_conv > 0:
            g_obj_conv = 1.0 / (1.0 / g_conv + obj.surface_resistance_k_per_w)
            net.link_input(obj.surface_node, "ambient", g_obj_conv)

    layout = _Layout(
        n=net.size,
        skin=skin,
        obj=obj,
        sensor_m=sensor_m,
        face_m=face_m,
        hot_m=hot_m,
        sink_m=sink_m,
        sensor_s=sensor_s,
        face_s=face_s,
        hot_s=hot_s,
        sink_s=sink_s,
        g_finger_w_per_k=g_finger,
        g_object_w_per_k=g_object,
        capacities_j_per_k=np.asarray(net.capacities_j_per_k),
    )
    return net, layout


def _outputs(lay: _Layout, cfg: PlantConfig, contact: bool) -> FloatArray:
    """The matrix mapping the state to OUTPUTS (all linear in the state)."""
    out = np.zeros((len(OUTPUTS), lay.n))
    g_sensor = cfg.area_m2 / cfg.flux_sensor.resistance_m2k_per_w
    if lay.skin is not None:
        s0 = lay.skin.surface_node
        phi = np.zeros(lay.n)
        phi[s0] += lay.g_finger_w_per_k
        phi[lay.sensor_m] -= lay.g_finger_w_per_k
        out[_O["phi_master_w"]] = phi
        finger = -phi * lay.skin.surface_resistance_k_per_w
        finger[s0] += 1.0
        out[_O["T_finger_c"]] = finger
    else:
        out[_O["T_finger_c"], lay.sensor_m] = 1.0
    o0 = lay.obj.surface_node
    if contact:
        phi_s = np.zeros(lay.n)
        phi_s[lay.sensor_s] += lay.g_object_w_per_k
        phi_s[o0] -= lay.g_object_w_per_k
        out[_O["phi_slave_w"]] = phi_s
        obj_surface = phi_s * lay.obj.surface_resistance_k_per_w
        obj_surface[o0] += 1.0
        out[_O["T_object_c"]] = obj_surface
    else:
        out[_O["T_object_c"], o0] = 1.0
    out[_O["T_display_c"], lay.sensor_m] = 1.0
    out[_O["T_robot_c"], lay.sensor_s] = 1.0
    out[_O["T_display_plate_c"], lay.hot_m] = 1.0
    out[_O["T_robot_plate_c"], lay.hot_s] = 1.0
    out[_O["T_display_face_c"], lay.face_m] = 1.0
    out[_O["T_robot_face_c"], lay.face_s] = 1.0
    out[_O["flux_sensor_master_w"], lay.sensor_m] = g_sensor
    out[_O["flux_sensor_master_w"], lay.face_m] = -g_sensor
    out[_O["flux_sensor_slave_w"], lay.face_s] = g_sensor
    out[_O["flux_sensor_slave_w"], lay.sensor_s] = -g_sensor
    return out
