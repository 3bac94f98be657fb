"""Transparency metrics against hand-computed errors."""

from __future__ import annotations

import math

import pytest

from server.control.metrics import contact_windows, transparency


def test_contact_windows() -> None:
    assert contact_windows([0, 1, 1, 0, 0, 1]) == [(1, 3), (5, 6)]
    assert contact_windows([0, 0]) == []
    assert contact_windows([]) == []


def test_errors_only_over_contact() -> None:
    # Contact at samples 1-3: temperature errors 1, -1, 3 -> rms sqrt(11/3), max 3;
    # flux errors 0.5, 0.5, -0.5 -> rms 0.5, max 0.5. Sample 0 and 4 (no contact) are ignored.
    m = transparency(
        t_s=[0.0, 0.1, 0.2, 0.3, 0.4],
        T_display_c=[99.0, 31.0, 30.0, 33.0, -5.0],
        T_robot_c=[0.0, 30.0, 31.0, 30.0, 30.0],
        phi_master_w=[9.0, 1.0, 1.0, 0.0, 0.0],
        phi_slave_w=[0.0, 0.5, 0.5, 0.5, 7.0],
        contact=[0, 1, 1, 1, 0],
    )
    assert m["rms_temperature_error_c"] == pytest.approx(math.sqrt(11 / 3))
    assert m["max_temperature_error_c"] == pytest.approx(3.0)
    assert m["rms_flux_error_w"] == pytest.approx(0.5)
    assert m["max_flux_error_w"] == pytest.approx(0.5)
    assert m["contact_windows"] == 1
    assert m["contact_s"] == pytest.approx(0.3)
    assert m["stable"] is True


def test_no_contact_gives_nan_and_divergence_is_unstable() -> None:
    m = transparency([0, 1], [30, 30], [30, 30], [0, 0], [0, 0], [0, 0])
    assert math.isnan(m["rms_temperature_error_c"])
    bad = transparency([0, 1], [30, float("nan")], [30, 30], [0, 0], [0, 0], [1, 1])
    assert bad["stable"] is False
    with pytest.raises(ValueError, match="T_robot_c"):
        transparency([0, 1], [30, 30], [30], [0, 0], [0, 0], [1, 1])
