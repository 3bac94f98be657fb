"""1-D transient conduction in the touched object and in the fingertip: finite volumes on a graded
grid.

Why not the seed's lumped capacities (eqs. 9-13): what a finger feels is the *transient* of contact,
the surface flux q(t) = e dT / sqrt(pi t) of a semi-infinite body (Carslaw & Jaeger 1959, 2.5),
which no single capacity reproduces. A body is cut into cells of width w_i growing geometrically
from the surface (micrometres, where the gradient is steepest at small t) to its depth
(centimetres); each cell is a node of a `ThermalNetwork`:

    C_i = rho c w_i A,     G_(i,i+1) = k A / ((w_i + w_(i+1)) / 2),    G_surface = k A / (w_0 / 2)

which is the standard cell-centred finite-volume form of the heat equation (seed eq. 2; Patankar,
*Numerical Heat Transfer and Fluid Flow*, 1980, ch. 4). Stepped exactly (network.py), the grid is
the only error; with first cell ~5 % of sqrt(a t_min) and growth ratio 1.4 it stays within ~1 % of
the analytic flux from t_min to the time the depth is probed (checked in the tests).

Fingertip: the same grid of skin over a core at 37 C (Dirichlet at its depth), with blood perfusion
by Pennes' bioheat equation (H. H. Pennes, J. Appl. Physiol. 1:93, 1948):

    rho c dT/dt = k d2T/dx2 + w_b rho_b c_b (T_core - T)

w_b rho_b c_b [W/(m^3 K)] enters as a conductance w_b rho_b c_b w_i A from each cell to the core.
Defaults: blood rho_b c_b = 1060 * 3770 J/(m^3 K) (F. A. Duck, *Physical Properties of Tissue*,
1990, tables 2.1 and 4.3) and w_b = 1.5e-3 1/s, the upper range of skin perfusion (Pennes 1948;
fingertips are among the best-perfused skin); 5 mm of tissue to the 37 C core (the fingertip pad's
depth to the distal phalanx, ~3-6 mm). A *contact resistance* Rc [m^2 K/W] is not part of the body:
the plant puts it in series with G_surface (about 3e-3 for a finger on a hard smooth surface:
REFERENCES section 1, from Ho & Jones 2006, which reproduces the ~5 C cooling measured on copper).

Imports numpy and the rest of drivers.sim only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from drivers.sim.materials import MATERIALS, Material
from drivers.sim.network import FloatArray, ThermalNetwork

#: Blood volumetric heat capacity rho_b c_b, J/(m^3 K) (Duck 1990).
BLOOD_HEAT_CAPACITY_J_PER_M3K = 1060.0 * 3770.0


def graded_widths(first_m: float, ratio: float, depth_m: float) -> FloatArray:
    """Cell widths from the surface: first_m, first_m*ratio, ... summing exactly to depth_m.

    The last cell is stretched so that the widths add up to the depth (never shrunk below the
    previous one, so the grid stays monotone).
    """
    if not (first_m > 0 and depth_m > first_m and ratio >= 1.0):
        raise ValueError(f"bad grid: first {first_m} m, ratio {ratio}, depth {depth_m} m")
    widths: list[float] = []
    total = 0.0
    w = first_m
    while total + w < depth_m:
        widths.append(w)
        total += w
        w *= ratio
    if widths and depth_m - total < widths[-1]:
        widths[-1] += depth_m - total
    else:
        widths.append(depth_m - total)
    return np.asarray(widths)


def widths_for(
    material: Material, depth_m: float, *, t_min_s: float = 0.01, ratio: float = 1.4
) -> FloatArray:
    """A grid that resolves the transient from `t_min_s` on: first cell 5 % of sqrt(a t_min)."""
    first = 0.05 * math.sqrt(material.diffusivity * t_min_s)
    return graded_widths(min(first, depth_m / 20.0), ratio, depth_m)


@dataclass(frozen=True, slots=True)
class Body:
    """The nodes of one body in a network, surface cell first."""

    nodes: tuple[int, ...]
    widths_m: FloatArray
    surface_conductance_w_per_k: float  # from the surface plane to the first cell's centre
    material: Material

    @property
    def surface_node(self) -> int:
        return self.nodes[0]

    @property
    def surface_resistance_k_per_w(self) -> float:
        return 1.0 / self.surface_conductance_w_per_k


def add_body(
    net: ThermalNetwork,
    prefix: str,
    material: Material,
    widths_m: FloatArray,
    area_m2: float,
    *,
    back_input: str | None = None,
    perfusion_w_per_m3k: float = 0.0,
    perfusion_input: str | None = None,
) -> Body:
    """Add a slab's cells to `net`. Its back face is adiabatic unless tied to `back_input`."""
    k, rc = material.conductivity, material.volumetric_heat_capacity
    nodes = [net.add_node(f"{prefix}{i}", rc * w * area_m2) for i, w in enumerate(widths_m)]
    for i in range(len(nodes) - 1):
        g = k * area_m2 / (0.5 * (widths_m[i] + widths_m[i + 1]))
        net.link(nodes[i], nodes[i + 1], g)
    if back_input is not None:
        net.link_input(nodes[-1], back_input, k * area_m2 / (0.5 * widths_m[-1]))
    if perfusion_w_per_m3k > 0:
        if perfusion_input is None:
            raise ValueError("perfusion needs the name of the core-temperature input")
        for node, w in zip(nodes, widths_m, strict=True):
            net.link_input(node, perfusion_input, perfusion_w_per_m3k * w * area_m2)
    return Body(tuple(nodes), np.asarray(widths_m), k * area_m2 / (0.5 * widths_m[0]), material)


@dataclass(frozen=True, slots=True)
class SkinParams:
    """The fingertip: skin over a perfused core. See the module docstring for the sources."""

    material: Material = MATERIALS["skin"]
    depth_m: float = 5e-3
    core_temp_c: float = 37.0
    perfusion_per_s: float = 1.5e-3  # w_b, m^3 blood per m^3 tissue per s

    @property
    def perfusion_w_per_m3k(self) -> float:
        return self.perfusion_per_s * BLOOD_HEAT_CAPACITY_J_PER_M3K

    def with_effusivity(self, effusivity: float) -> SkinParams:
        """The same diffusivity with another effusivity (k and rho c scaled together)."""
        scale = effusivity / self.material.effusivity
        m = self.material
        mat = Material(
            f"{m.name}@e{effusivity:.0f}",
            m.conductivity * scale,
            m.density * scale,
            m.specific_heat,
            m.group,
            m.source + f"; effusivity set to {effusivity:g}",
        )
        return replace(self, material=mat)


def add_skin(
    net: ThermalNetwork, area_m2: float, skin: SkinParams, core_input: str, *, ratio: float = 1.4
) -> Body:
    """The fingertip's skin, surface first, tied to `core_input` at its depth and by perfusion."""
    widths = widths_for(skin.material, skin.depth_m, ratio=ratio)
    return add_body(
        net,
        "skin",
        skin.material,
        widths,
        area_m2,
        back_input=core_input,
        perfusion_w_per_m3k=skin.perfusion_w_per_m3k,
        perfusion_input=core_input,
    )


def skin_steady_profile(body: Body, skin: SkinParams, surface_temp_c: float) -> FloatArray:
    """Cell temperatures at equilibrium with the surface held at `surface_temp_c`.

    The initial state of a finger that has rested at that skin temperature: 1-D Pennes with
    T(0) = surface, T(depth) = core. Solved on the same grid as the dynamics, so that a
    finger left alone stays where it starts.
    """
    net = ThermalNetwork()
    area = 1.0
    local = add_body(
        net,
        "s",
        body.material,
        body.widths_m,
        area,
        back_input="core",
        perfusion_w_per_m3k=skin.perfusion_w_per_m3k,
        perfusion_input="core",
    )
    net.link_input(local.surface_node, "surface", local.surface_conductance_w_per_k)
    a, b = net.matrices(["core", "surface"])
    u = np.array([skin.core_temp_c, surface_temp_c])
    return np.asarray(np.linalg.solve(a, -(b @ u)), dtype=float)
