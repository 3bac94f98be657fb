"""Lumped thermal networks and their exact discretisation: the numerical core of the simulator.

A network is a set of nodes with heat capacities C_i [J/K], linked by conductances G_ij [W/K], some
linked to *temperature inputs* (a 37 C body core, the ambient air) and some fed by *heat inputs*
[W] (the Peltier terms). Energy balance at node i (the electrical analogy of the seed's eqs. 6-7):

    C_i dT_i/dt = sum_j G_ij (T_j - T_i) + sum_k G_ik (U_k - T_i) + sum_m P_m            (1)

i.e. dx/dt = A x + B u with u the stacked inputs. Held constant over a step dt (zero-order hold),
(1) has the exact solution

    x(t + dt) = Phi x(t) + Gamma u,     [[Phi, Gamma], [0, I]] = expm([[A, B], [0, 0]] dt)      (2)

(Van Loan 1978, "Computing integrals involving the matrix exponential", IEEE TAC 23:395), so the
step size sets no accuracy or stability limit: a finite-volume grid with micrometre cells is stepped
at 1 ms without the explicit scheme's dt < dx^2/(2a) bound, and the only error left is the spatial
one of the grid (checked against Carslaw & Jaeger in the tests).

Imports numpy and scipy only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

FloatArray = NDArray[np.float64]


@dataclass
class ThermalNetwork:
    """Builder for eq. (1). Add nodes and links, then call `matrices(inputs)`."""

    names: list[str] = field(default_factory=list)
    capacities_j_per_k: list[float] = field(default_factory=list)
    _links: list[tuple[int, int, float]] = field(default_factory=list)
    _temp_inputs: list[tuple[int, str, float]] = field(default_factory=list)
    _heat_inputs: list[tuple[int, str, float]] = field(default_factory=list)

    def add_node(self, name: str, capacity_j_per_k: float) -> int:
        if not capacity_j_per_k > 0:
            raise ValueError(f"node {name}: capacity must be positive, got {capacity_j_per_k}")
        self.names.append(name)
        self.capacities_j_per_k.append(float(capacity_j_per_k))
        return len(self.names) - 1

    @property
    def size(self) -> int:
        return len(self.names)

    def link(self, i: int, j: int, conductance_w_per_k: float) -> None:
        """A conductance between two nodes (zero is allowed and means no link)."""
        if conductance_w_per_k < 0:
            raise ValueError(f"negative conductance {conductance_w_per_k} between {i} and {j}")
        if conductance_w_per_k > 0:
            self._links.append((i, j, float(conductance_w_per_k)))

    def link_input(self, i: int, input_name: str, conductance_w_per_k: float) -> None:
        """A conductance from node i to a temperature input (deg C or K, as the state)."""
        if conductance_w_per_k < 0:
            raise ValueError(f"negative conductance {conductance_w_per_k} to {input_name}")
        if conductance_w_per_k > 0:
            self._temp_inputs.append((i, input_name, float(conductance_w_per_k)))

    def heat_input(self, i: int, input_name: str, gain: float = 1.0) -> None:
        """Heat [W] entering node i, `gain` times the input named `input_name`."""
        self._heat_inputs.append((i, input_name, float(gain)))

    def matrices(self, inputs: Sequence[str]) -> tuple[FloatArray, FloatArray]:
        """(A [1/s], B) of dx/dt = A x + B u, u ordered as `inputs`."""
        n = self.size
        col = {name: k for k, name in enumerate(inputs)}
        cap = np.asarray(self.capacities_j_per_k)
        a = np.zeros((n, n))
        b = np.zeros((n, len(inputs)))
        for i, j, g in self._links:
            a[i, i] -= g
            a[j, j] -= g
            a[i, j] += g
            a[j, i] += g
        for i, name, g in self._temp_inputs:
            a[i, i] -= g
            b[i, col[name]] += g
        for i, name, gain in self._heat_inputs:
            b[i, col[name]] += gain
        return a / cap[:, None], b / cap[:, None]

    def conductance_matrix(self) -> FloatArray:
        """Symmetric G_ij of the node-to-node links (for outputs such as fluxes)."""
        g = np.zeros((self.size, self.size))
        for i, j, value in self._links:
            g[i, j] += value
            g[j, i] += value
        return g


def discretize(a: FloatArray, b: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """Exact zero-order-hold discretisation (Phi, Gamma) of dx/dt = A x + B u, eq. (2)."""
    if not dt_s > 0:
        raise ValueError(f"time step must be positive, got {dt_s}")
    n, m = b.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = a
    aug[:n, n:] = b
    e = expm(aug * dt_s)
    return np.ascontiguousarray(e[:n, :n]), np.ascontiguousarray(e[:n, n:])


def steady_state(a: FloatArray, b: FloatArray, u: FloatArray) -> FloatArray:
    """The equilibrium x with A x + B u = 0 (A must be non-singular: some node tied to an input)."""
    return np.asarray(np.linalg.solve(a, -(b @ u)), dtype=float)
