"""Many plants at once: the numpy path for sweeps (gains x materials x temperatures).

A `BatchPlant` holds S scenarios, each exactly the plant of plant.py (its own materials, initial
temperatures and contact state), and advances all of them by one step with one batched
matrix-vector product. Each scenario's exact discretisation (network.py eq. 2) is padded to the
largest node count N: padded nodes have zero rows and columns and stay at 0, so they change
nothing. Per step, for currents given as arrays of S values:

    P_face = -alpha I (T_face + 273.15) + I^2 R / 2
    P_sink = +alpha I (T_sink + 273.15) + I^2 R / 2
    v_s <- [Phi_s | Gamma_s] v_s         for every s at once (numpy matmul over the batch axis)

the same explicit treatment of the alpha I T terms as `Plant.step`, so a batch of one scenario
reproduces `Plant` to rounding (checked in the tests). Numpy's per-call overhead is paid once per
step for the whole batch instead of once per scenario: the throughput in scenario-seconds per
second grows with S until memory bandwidth takes over (bench/sim_speed.py prints it).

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


class BatchPlant:
    """S plants stepped together. `contact` starts False; `touch`/`release` take a boolean mask."""

    def __init__(self, configs: Sequence[PlantConfig], dt_s: float = 1e-3) -> None:
        if not configs:
            raise ValueError("a batch needs at least one scenario")
        self.dt_s = dt_s
        self.time_s = 0.0
        plants = [Plant(cfg, seed=None) for cfg in configs]
        self.configs = tuple(configs)
        s = len(plants)
        n_max = max(p.size for p in plants)
        self.size = s
        self.nodes = n_max
        # Padded matrices per contact state: (S, N, N + M) and outputs (S, n_out, N).
        mats = {c: np.zeros((s, n_max, n_max + _M)) for c in (False, True)}
        outs = {c: np.zeros((s, len(OUTPUTS), n_max)) for c in (False, True)}
        self._v = np.zeros((s, n_max + _M))
        self._object_mask = np.zeros((s, n_max), dtype=bool)
        ix = np.zeros((s, 4), dtype=np.intp)
        for k, plant in enumerate(plants):
            n = plant.size
            for contact in (False, True):
                m = plant.step_matrix(dt_s, contact)
                mats[contact][k, :n, :n] = m[:, :n]
                mats[contact][k, :n, n_max:] = m[:, n:]
                outs[contact][k, :, :n] = plant.output_matrix(contact)
            self._v[k, :n] = plant.state()
            self._v[k, n_max:] = plant.inputs()
            self._object_mask[k, list(plant.object_nodes)] = True
            ix[k] = plant.peltier_nodes
        self._mats = mats
        self._outs = outs
        self._ix = ix
        self._rows = np.arange(s)
        self._contact = np.zeros(s, dtype=bool)
        self._m_cur = mats[False].copy()
        self._out_cur = outs[False].copy()
        self._alpha = np.array([c.module.seebeck_v_per_k for c in configs])
        self._half_r = np.array([0.5 * c.module.resistance_ohm for c in configs])
        self._next = np.empty((s, n_max, 1))

    @property
    def contact(self) -> np.ndarray:
        return self._contact.copy()

    def _set_contact(self, mask: np.ndarray, value: bool) -> None:
        self._contact[mask] = value
        self._m_cur[mask] = self._mats[value][mask]
        self._out_cur[mask] = self._outs[value][mask]

    def touch(self, mask: ArrayLike, object_temp_c: ArrayLike | None = None) -> None:
        """Scenarios in `mask` touch a fresh object (their config's material) at a temperature.

        `object_temp_c`: one value or one per scenario; default each config's `object_temp_c`.
        """
        m = np.asarray(mask, dtype=bool)
        if object_temp_c is None:
            temps = np.array([c.object_temp_c for c in self.configs])
        else:
            temps = np.broadcast_to(np.asarray(object_temp_c, dtype=float), (self.size,))
        reset = self._object_mask & m[:, None]
        n = self.nodes
        self._v[:, :n][reset] = np.broadcast_to(temps[:, None], (self.size, n))[reset]
        self._set_contact(m, True)

    def release(self, mask: ArrayLike) -> None:
        self._set_contact(np.asarray(mask, dtype=bool), False)

    def step(self, i_master_a: ArrayLike, i_slave_a: ArrayLike) -> None:
        """Advance every scenario by dt_s with its currents held (A, positive cools the face)."""
        im = np.broadcast_to(np.asarray(i_master_a, dtype=float), (self.size,))
        i_s = np.broadcast_to(np.asarray(i_slave_a, dtype=float), (self.size,))
        v, n, rows, ix = self._v, self.nodes, self._rows, self._ix
        a, hr = self._alpha, self._half_r
        jm, js = hr * im * im, hr * i_s * i_s
        v[:, n + 2] = jm - a * im * (v[rows, ix[:, 0]] + KELVIN)
        v[:, n + 3] = jm + a * im * (v[rows, ix[:, 1]] + KELVIN)
        v[:, n + 4] = js - a * i_s * (v[rows, ix[:, 2]] + KELVIN)
        v[:, n + 5] = js + a * i_s * (v[rows, ix[:, 3]] + KELVIN)
        np.matmul(self._m_cur, v[:, :, None], out=self._next)
        v[:, :n] = self._next[:, :, 0]
        self.time_s += self.dt_s

    def truth(self) -> FloatArray:
        """OUTPUTS of every scenario, shape (S, len(OUTPUTS))."""
        return np.matmul(self._out_cur, self._v[:, : self.nodes, None])[:, :, 0]

    def states(self) -> FloatArray:
        """Node temperatures, shape (S, N) (padded nodes are 0)."""
        return self._v[:, : self.nodes].copy()
