"""The assembled plant against hand-computed references: Peltier limits, slew, signs, contact."""

from __future__ import annotations

import math

import pytest

from drivers.sim.materials import MATERIALS
from drivers.sim.peltier import KELVIN, PeltierModule
from drivers.sim.plant import Plant, PlantConfig

AREA = 15e-3 * 15e-3


def _bare(**changes: object) -> Plant:
    """A plant with no finger and no convection: the module's face loaded by its plates only."""
    cfg = PlantConfig(
        finger_present=False,
        convection_w_per_m2k=0.0,
        plate_to_sink_w_per_k=1e4,
        sink_to_ambient_w_per_k=1e4,
        ambient_c=300.0 - KELVIN,
        display_temp_c=300.0 - KELVIN,
        robot_temp_c=300.0 - KELVIN,
        object_temp_c=300.0 - KELVIN,
    ).with_(**changes)
    return Plant(cfg, seed=1)


def test_no_load_steady_state_reaches_delta_t_max() -> None:
    # REFERENCES section 2: dTmax = 70.5 K at Imax = 2.87 A with the hot side at 300 K.
    plant = _bare()
    for _ in range(4000):  # 400 s, > 30 face time constants
        plant.step(0.1, 2.869, 0.0)
    truth = plant.truth()
    hot_k = truth.T_display_plate_c + KELVIN
    face_k = plant.truth_vector()[10] + KELVIN  # T_display_face_c
    assert hot_k == pytest.approx(300.0, abs=0.05)
    assert hot_k - face_k == pytest.approx(70.5, abs=0.3)


def test_bare_face_initial_cooling_and_heating_slew() -> None:
    # Hand computation: Qc at Imax with dT = 0 is a I T - I^2 R / 2
    # = 0.01252*2.87*300 - 2.87^2*1.002/2 = 10.78 - 4.13 = 6.66 W; over the 0.6 J/K face plate:
    # -11.1 C/s (REFERENCES: ~11 C/s). Heating: (10.78 + 4.13) / 0.6 = +24.8 C/s.
    for current, expected_c_per_s in ((2.869, -11.1), (-2.869, +(10.78 + 4.13) / 0.6)):
        plant = _bare()
        start = plant.truth_vector()[10]
        for _ in range(5):
            plant.step(1e-3, current, 0.0)
        slope = (plant.truth_vector()[10] - start) / 5e-3
        assert slope == pytest.approx(expected_c_per_s, rel=0.03)


def test_signs_follow_the_seed_eqs_8_and_11() -> None:
    plant = Plant(
        PlantConfig(finger_temp_c=37.0, display_temp_c=25.0, robot_temp_c=30.0, object_temp_c=15.0)
    )
    plant.touch(MATERIALS["aluminum"], 15.0)
    plant.step(1e-3, 0.0, 0.0)
    truth = plant.truth()
    assert truth.phi_master_w > 0  # finger warmer than the display: heat into the display
    assert truth.phi_slave_w > 0  # robot warmer than the object: heat into the object
    plant.release()
    plant.step(1e-3, 0.0, 0.0)
    assert plant.truth().phi_slave_w == 0.0


def test_initial_contact_flux_is_the_series_resistance_law() -> None:
    # Right after contact the flux is dT over the series resistance Rc/A + half the first cells.
    cfg = PlantConfig(
        robot_temp_c=30.0, object_temp_c=20.0, object_contact_resistance_m2k_per_w=5e-4
    )
    plant = Plant(cfg)
    plant.touch(MATERIALS["copper"], 20.0)
    expected = 10.0 / (5e-4 / AREA)  # the half cells of copper and the sensor add < 0.1 %
    assert plant.truth().phi_slave_w == pytest.approx(expected, rel=2e-3)


def test_positive_current_cools_the_display() -> None:
    plant = Plant(PlantConfig())
    start = plant.truth().T_display_c
    for _ in range(500):
        plant.step(1e-3, 1.5, -1.5)
    truth = plant.truth()
    assert truth.T_display_c < start - 1.0
    assert truth.T_robot_c > PlantConfig().robot_temp_c + 1.0


def test_touch_with_a_new_material_keeps_the_sides_state() -> None:
    plant = Plant(PlantConfig(display_temp_c=30.0))
    for _ in range(100):
        plant.step(1e-3, 1.0, 0.0)
    before = plant.truth()
    plant.touch(MATERIALS["nylon"], 40.0)
    after = plant.truth()
    assert after.T_display_c == before.T_display_c
    assert after.T_robot_c == before.T_robot_c
    assert plant.material.name == "nylon"
    with pytest.raises(ValueError):
        plant.touch(MATERIALS["skin"], 30.0)


def test_peltier_table_i_module_parameters() -> None:
    # Seed eqs. 16-17 with N = 31 couples (62 legs); REFERENCES section 2.
    pm = PeltierModule.from_table_i()
    assert pm.seebeck_v_per_k == pytest.approx(0.01252, rel=1e-3)
    assert pm.resistance_ohm == pytest.approx(1.002, rel=1e-3)
    assert pm.conductance_w_per_k == pytest.approx(0.0585, rel=1e-3)
    assert pm.delta_t_max(300.0) == pytest.approx(70.5, abs=0.1)
    assert pm.current_max(300.0) == pytest.approx(2.87, abs=0.01)
    assert math.isclose(pm.figure_of_merit_per_k, 2.68e-3, rel_tol=2e-3)


def test_closed_form_held_run_agrees_with_stepping() -> None:
    # Two independent integrations of the same network: Van Loan's ZOH matrix exponential stepped
    # 2,000 times, and the modal closed form evaluated at once. With no current they are the same
    # linear system; with a current `step` takes the alpha I T terms explicitly (~1e-4 K apart).
    cfg = PlantConfig(
        finger_temp_c=37.0, display_temp_c=25.0, robot_temp_c=17.0, object_temp_c=15.0
    )
    for currents, tol in (((0.0, 0.0), 1e-8), ((1.0, -1.0), 2e-3)):
        stepped, held = Plant(cfg), Plant(cfg)
        stepped.touch(MATERIALS["nylon"], 15.0)
        held.touch(MATERIALS["nylon"], 15.0)
        rows = []
        for _ in range(2000):
            rows.append(stepped.truth_vector())
            stepped.step(1e-3, *currents)
        closed = held.run_held(1e-3, 2000, *currents)
        assert abs(closed - rows).max() < tol
        assert abs(held.state() - stepped.state()).max() < tol
        assert held.time_s == pytest.approx(stepped.time_s)
