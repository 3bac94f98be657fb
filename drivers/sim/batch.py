"""Many plants at once: the numpy path for sweeps (gains x materials x temperatures).

A `BatchPlant` holds S scenarios, each exactly the plant of plant.py (its own materials, initial
temperatures and contact state), and advances all of them by one step at once. Each scenario's
exact discretisation (network.py eq. 2) is padded to the largest node count N: padded nodes have
zero rows and columns and stay at 0, so they change nothing. Per step, for currents given as
arrays of S values:

    P_face = -alpha I (T_face + 273.15) + I^2 R / 2
    P_sink = +alpha I (T_sink + 273.15) + I^2 R / 2
    V_g <- V_g [Phi_g | Gamma_g]^T       one matrix product per group g of identical physics

the same explicit treatment of the alpha I T terms as `Plant.step`, so each scenario reproduces
`Plant` to rounding (checked in the tests). Numpy's per-call overhead is paid once per group and
step instead of once per scenario (bench/sim_speed.py prints the throughput).

Imports numpy and drivers.sim only.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from drivers.sim.network import FloatArray
from drivers.sim.peltier import KELVIN
from drivers.sim.plant import INPUTS, OUTPUTS, Plant, PlantConfig

_M = len(INPUTS)


def _physics_key(cfg: PlantConfig) -> PlantConfig:
    """The config with its initial temperatures blanked: scenarios equal here share matrices."""
    return cfg.with_(
        finger_temp_c=0.0, display_temp_c=0.0, robot_temp_c=0.0, ambient_c=0.0, object_temp_c=0.0
    )


class BatchPlant:
    """S plants stepped together. `contact` starts False; `touch`/`release` take a boolean mask.

    Scenarios whose physics is the same (same config but for the initial temperatures: typically
    one group per material in a sweep) share one matrix, so a group of G scenarios advances by one
    matrix-matrix product (G x (N+6)) @ (N+6) x N. Internally the scenarios are ordered by group;
    every argument and result is in the caller's order.
    """

    def __init__(self, configs: Sequence[PlantConfig], dt_s: float = 1e-3) -> None:
        if not configs:
            raise ValueError("a batch needs at least one scenario")
        self.dt_s = dt_s
        self.time_s = 0.0
        self.configs = tuple(configs)
        keys: dict[PlantConfig, int] = {}
        group_of = np.array([keys.setdefault(_physics_key(c), len(keys)) for c in configs])
        self._order = np.argsort(group_of, kind="stable")  # internal row r is scenario order[r]
        self._inverse = np.argsort(self._order)
        ordered = [configs[k] for k in self._order]
        plants = [Plant(cfg, seed=None) for cfg in ordered]
        s = len(plants)
        n_max = max(p.size for p in plants)
        self.size = s
        self.nodes = n_max
        self._v = np.zeros((s, n_max + _M))
        self._object_mask = np.zeros((s, n_max), dtype=bool)
        ix = np.zeros((s, 4), dtype=np.intp)
        # Per group: (rows slice, {contact: padded [Phi | Gamma]^T}, {contact: padded outputs^T}).
        self._groups: list[tuple[slice, dict[bool, FloatArray], dict[bool, FloatArray]]] = []
        sorted_groups = group_of[self._order]
        start = 0
        for r, plant in enumerate(plants):
            n = plant.size
            self._v[r, :n] = plant.state()
            self._v[r, n_max:] = plant.inputs()
            self._object_mask[r, list(plant.object_nodes)] = True
            ix[r] = plant.peltier_nodes
            if r + 1 == s or sorted_groups[r + 1] != sorted_groups[r]:
                mats: dict[bool, FloatArray] = {}
                outs: dict[bool, FloatArray] = {}
                for contact in (False, True):
                    m = plant.step_matrix(dt_s, contact)
                    padded = np.zeros((n_max, n_max + _M))
                    padded[:n, :n] = m[:, :n]
                    padded[:n, n_max:] = m[:, n:]
                    mats[contact] = np.ascontiguousarray(padded.T)
                    out = np.zeros((len(OUTPUTS), n_max))
                    out[:, :n] = plant.output_matrix(contact)
                    outs[contact] = np.ascontiguousarray(out.T)
                self._groups.append((slice(start, r + 1), mats, outs))
                start = r + 1
        self._ix = ix
        self._rows = np.arange(s)
        self._contact = np.zeros(s, dtype=bool)
        self._alpha = np.array([c.module.seebeck_v_per_k for c in ordered])
        self._half_r = np.array([0.5 * c.module.resistance_ohm for c in ordered])
        self._object_temp = np.array([c.object_temp_c for c in ordered])

    @property
    def groups(self) -> int:
        """How many distinct physics (matrices) the batch holds."""
        return len(self._groups)

    @property
    def contact(self) -> np.ndarray:
        return self._contact[self._inverse].copy()

    def _internal(self, values: ArrayLike, dtype: type = float) -> np.ndarray:
        arr: np.ndarray = np.broadcast_to(np.asarray(values, dtype=dtype), (self.size,))
        return arr[self._order]

    def touch(self, mask: ArrayLike, object_temp_c: ArrayLike | None = None) -> None:
        """Scenarios in `mask` touch a fresh object (their config's material) at a temperature.

        `object_temp_c`: one value or one per scenario; default each config's `object_temp_c`.
        """
        m = self._internal(mask, bool)
        temps = self._object_temp if object_temp_c is None else self._internal(object_temp_c)
        reset = self._object_mask & m[:, None]
        n = self.nodes
        self._v[:, :n][reset] = np.broadcast_to(temps[:, None], (self.size, n))[reset]
        self._contact[m] = True

    def release(self, mask: ArrayLike) -> None:
        self._contact[self._internal(mask, bool)] = False

    def step(self, i_master_a: ArrayLike, i_slave_a: ArrayLike) -> None:
        """Advance every scenario by dt_s with its currents held (A, positive cools the face)."""
        im, i_s = self._internal(i_master_a), self._internal(i_slave_a)
        v, n, rows, ix = self._v, self.nodes, self._rows, self._ix
        a, hr = self._alpha, self._half_r
        jm, js = hr * im * im, hr * i_s * i_s
        v[:, n + 2] = jm - a * im * (v[rows, ix[:, 0]] + KELVIN)
        v[:, n + 3] = jm + a * im * (v[rows, ix[:, 1]] + KELVIN)
        v[:, n + 4] = js - a * i_s * (v[rows, ix[:, 2]] + KELVIN)
        v[:, n + 5] = js + a * i_s * (v[rows, ix[:, 3]] + KELVIN)
        for sl, mats, _ in self._groups:
            block = v[sl]
            contact = self._contact[sl]
            if contact.all():
                nxt = block @ mats[True]
            elif not contact.any():
                nxt = block @ mats[False]
            else:
                nxt = np.where(contact[:, None], block @ mats[True], block @ mats[False])
            v[sl, :n] = nxt
        self.time_s += self.dt_s

    def truth(self) -> FloatArray:
        """OUTPUTS of every scenario, shape (S, len(OUTPUTS)), in the caller's order."""
        out = np.empty((self.size, len(OUTPUTS)))
        x = self._v[:, : self.nodes]
        for sl, _, outs in self._groups:
            contact = self._contact[sl]
            on, off = x[sl] @ outs[True], x[sl] @ outs[False]
            out[sl] = np.where(contact[:, None], on, off)
        return out[self._inverse]

    def states(self) -> FloatArray:
        """Node temperatures, shape (S, N) (padded nodes are 0), in the caller's order."""
        return self._v[self._inverse, : self.nodes].copy()
