"""The seed's lumped model (eqs. 8-13) against its closed-form solution, computed by hand here."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.lumped import FIG5, LumpedPair


def test_stepped_pair_matches_the_exponential_solution() -> None:
    # R = 10 K/W, c1 = 2 J/K, c2 = 0.5 J/K: tau = 10 * 2 * 0.5 / 2.5 = 4 s,
    # T_final = (2 * 37 + 0.5 * 25) / 2.5 = 34.6 C.
    pair = LumpedPair(10.0, 2.0, 0.5)
    t1, t2, phi = pair.stepped(37.0, 25.0, 0.01, 1000)
    t = np.arange(1001) * 0.01
    decay = np.exp(-t / 4.0)
    assert np.allclose(t1, 34.6 + (37.0 - 34.6) * decay, atol=1e-9)
    assert np.allclose(t2, 34.6 + (25.0 - 34.6) * decay, atol=1e-9)
    assert phi[0] == pytest.approx(12.0 / 10.0)


def test_closed_form_conserves_energy_and_converges() -> None:
    pair = LumpedPair(2.2, 0.68, 5.49)
    t1, t2, _ = pair.closed_form(17.0, 15.0, [0.0, 1.0, 100.0])
    energy = 0.68 * t1 + 5.49 * t2
    assert np.allclose(energy, 0.68 * 17.0 + 5.49 * 15.0)
    assert t1[-1] == pytest.approx(t2[-1], abs=1e-9)


def test_fig5_scenario_shape() -> None:
    # The seed's Fig. 5: Th 37, Td 25, Ts 17, To 15; each pair converges on its weighted mean.
    cols = FIG5.run(37.0, 25.0, 17.0, 15.0, duration_s=60.0)
    c_h, c_d = FIG5.master.c1_j_per_k, FIG5.master.c2_j_per_k
    final_m = (c_h * 37.0 + c_d * 25.0) / (c_h + c_d)
    assert cols["T_finger_c"][-1] == pytest.approx(final_m, abs=0.01)
    assert cols["T_display_c"][-1] == pytest.approx(final_m, abs=0.01)
    assert np.all(np.diff(cols["T_finger_c"]) <= 0)  # the finger only cools
    assert np.all(np.diff(cols["T_display_c"]) >= 0)  # the display only warms
    assert np.all(cols["phi_master_w"] > 0) and np.all(cols["phi_slave_w"] > 0)
    assert math.isclose(FIG5.master.tau_s, 13.33 * 1.634 * 0.68 / (1.634 + 0.68), rel_tol=2e-3)
