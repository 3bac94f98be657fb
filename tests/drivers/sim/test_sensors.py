"""Sensor models: noise level, resolution and debounce against their stated parameters."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.sim.sensors import ContactSwitch, HeatFluxSensor, NormalStream, ThermocoupleT


def test_thermocouple_noise_and_resolution() -> None:
    tc = ThermocoupleT(noise_c=0.05, resolution_c=0.01)
    stream = NormalStream(seed=3)
    readings = np.array([tc.measure(25.0, stream.next()) for _ in range(20000)])
    assert readings.std() == pytest.approx(0.05, rel=0.05)
    assert readings.mean() == pytest.approx(25.0, abs=0.002)
    steps = np.round(readings / 0.01)
    assert np.allclose(readings, steps * 0.01)
    assert ThermocoupleT(noise_c=0.0, resolution_c=0.1).measure(25.04, 0.0) == pytest.approx(25.0)


def test_heat_flux_sensor_noise_in_watts() -> None:
    # 2 uV over 1.5 uV/(W/m^2) is 1.333 W/m^2; over 2.25 cm^2: 3.0e-4 W rms.
    fs = HeatFluxSensor(sensitivity_v_per_w_m2=1.5e-6, noise_v=2e-6, lsb_v=0.0, area_m2=2.25e-4)
    assert fs.noise_w == pytest.approx(3.0e-4)
    draws = NormalStream(seed=5).array(20000)
    assert fs.measure_array(np.full(20000, 0.5), draws).std() == pytest.approx(3.0e-4, rel=0.05)
    assert HeatFluxSensor(gain_error=0.1, noise_v=0.0, lsb_v=0.0).measure(
        1.0, 0.0
    ) == pytest.approx(1.1)


def test_contact_switch_debounce() -> None:
    sw = ContactSwitch(debounce_s=0.002)
    assert sw.state(True, 0.001) is False
    assert sw.state(True, 0.002) is True
    assert sw.state(False, 0.001) is True
    assert sw.state(False, 0.01) is False


def test_normal_stream_is_reproducible() -> None:
    a, b = NormalStream(seed=7, block=16), NormalStream(seed=7, block=16)
    assert [a.next() for _ in range(40)] == [b.next() for _ in range(40)]


def test_normal_stream_take_is_standard_normal() -> None:
    stream = NormalStream(seed=11, block=1000)
    draws = np.array([v for _ in range(5000) for v in stream.take(6)])
    assert draws.size == 30000
    assert abs(draws.mean()) < 0.03 and draws.std() == pytest.approx(1.0, rel=0.03)
