"""The discrete PID against responses computed by hand from its difference equations."""

from __future__ import annotations

import math

import pytest

from server.control.pid import PID, PIDGains


def test_proportional_only_is_kp_times_error_and_clamped() -> None:
    pid = PID(PIDGains(kp=2.0), dt_s=0.01, out_min=-1.0, out_max=3.0)
    assert pid.update(1.0, 0.25) == pytest.approx(1.5)  # 2 * 0.75
    assert pid.update(5.0, 0.0) == 3.0  # 10 clamped to out_max
    assert pid.update(-5.0, 0.0) == -1.0


def test_pi_step_response_by_hand() -> None:
    # kp 2, ki 10, dt 0.01, constant error 1: u_k = 2 + 10 * 0.01 * k = 2.1, 2.2, 2.3 ...
    pid = PID(PIDGains(kp=2.0, ki=10.0), dt_s=0.01)
    out = [pid.update(1.0, 0.0) for _ in range(5)]
    assert out == pytest.approx([2.1, 2.2, 2.3, 2.4, 2.5])


def test_filtered_derivative_on_measurement_by_hand() -> None:
    # kd 0.5, tau 0.03, dt 0.01: a = 0.75, b = 0.5 / 0.04 = 12.5.
    # y = 0, 0.1, 0.2, 0.2 -> D = 0, -1.25, 0.75 * -1.25 - 12.5 * 0.1 = -2.1875, 0.75 * -2.1875.
    pid = PID(PIDGains(kp=0.0, kd=0.5, tau_d_s=0.03), dt_s=0.01)
    out = [pid.update(0.0, y) for y in (0.0, 0.1, 0.2, 0.2)]
    assert out == pytest.approx([0.0, -1.25, -2.1875, -1.640625])


def test_derivative_of_a_ramp_settles_at_minus_kd_times_slope() -> None:
    # Continuous kd s/(tau s + 1) on -y for y = 10 t settles at -kd * 10 = -5.
    pid = PID(PIDGains(kp=0.0, kd=0.5, tau_d_s=0.03), dt_s=0.01)
    for k in range(200):
        u = pid.update(0.0, 0.1 * k)
    assert u == pytest.approx(-5.0, rel=1e-9)


def test_unfiltered_derivative_is_the_backward_difference() -> None:
    pid = PID(PIDGains(kp=0.0, kd=0.2), dt_s=0.1)
    pid.update(0.0, 1.0)
    assert pid.update(0.0, 1.5) == pytest.approx(-0.2 * 0.5 / 0.1)


def test_setpoint_step_gives_no_derivative_kick() -> None:
    pid = PID(PIDGains(kp=1.0, kd=5.0, tau_d_s=0.01), dt_s=0.01)
    pid.update(0.0, 0.0)
    assert pid.update(10.0, 0.0) == pytest.approx(10.0)  # P only: the measurement did not move


def test_clamping_anti_windup_by_hand() -> None:
    # kp 1, ki 1, dt 0.1, out_max 1, error 2: 2 + 0.2 > 1 so the integrator stays at 0.
    pid = PID(PIDGains(kp=1.0, ki=1.0), dt_s=0.1, out_min=-1.0, out_max=1.0)
    for _ in range(50):
        assert pid.update(2.0, 0.0) == 1.0
    assert pid.components[1] == 0.0
    # Error reverses to -0.5: u = -0.5 + (0 + 0.1 * -0.5) = -0.55 at once (no wound-up integral).
    assert pid.update(-0.5, 0.0) == pytest.approx(-0.55)


def test_without_saturation_the_integrator_integrates() -> None:
    pid = PID(PIDGains(kp=1.0, ki=1.0), dt_s=0.1, out_min=-10.0, out_max=10.0)
    for _ in range(5):
        pid.update(2.0, 0.0)
    assert pid.components[1] == pytest.approx(1.0)  # 5 * 0.1 * 2


def test_integrating_out_of_saturation_is_allowed() -> None:
    # Saturated high but the error is negative: integration pulls back out of the limit.
    pid = PID(PIDGains(kp=10.0, ki=1.0), dt_s=0.1, out_min=-1.0, out_max=1.0)
    pid.track(1.0, 0.0, 0.0)
    pid.update(0.5, 0.0)  # P = 5 -> saturated, error > 0: frozen
    i_before = pid.components[1]
    pid.update(-0.01, 0.0)
    assert pid.components[1] == pytest.approx(i_before - 0.001)


def test_closed_loop_first_order_plant_reaches_the_analytic_steady_state() -> None:
    # Plant x' = (u - x)/tau, exact discretisation; P-only loop settles at kp/(1+kp) r,
    # PI at r (final-value theorem).
    dt, tau = 0.01, 0.5
    phi = math.exp(-dt / tau)
    for gains, expect in ((PIDGains(kp=3.0), 0.75), (PIDGains(kp=3.0, ki=4.0), 1.0)):
        pid = PID(gains, dt_s=dt)
        x = 0.0
        for _ in range(3000):
            u = pid.update(1.0, x)
            x = phi * x + (1 - phi) * u
        assert x == pytest.approx(expect, abs=1e-6)


def test_set_gains_is_bumpless() -> None:
    pid = PID(PIDGains(kp=2.0, ki=10.0, kd=0.1, tau_d_s=0.02), dt_s=0.01)
    for k in range(10):
        pid.update(1.0, 0.02 * k)
    u_before = pid.output
    d_before = pid.components[2]
    pid.set_gains(PIDGains(kp=8.0, ki=1.0, kd=0.4, tau_d_s=0.02))
    # Same error and measurement as the last update: the output moves only by the one new
    # integration step ki dt e and the derivative filter's decay a * D (measurement unchanged).
    e = 1.0 - 0.02 * 9
    d_after = 4 * d_before  # the filter state scales with kd (0.1 -> 0.4)
    assert pid.components[2] == pytest.approx(d_after)
    u_after = pid.update(1.0, 0.02 * 9)
    a = 0.02 / 0.03
    expected = u_before + 1.0 * 0.01 * e + (a - 1.0) * d_after
    assert u_after == pytest.approx(expected, rel=1e-9)


def test_track_makes_the_next_output_exact() -> None:
    pid = PID(PIDGains(kp=5.0, ki=2.0, kd=1.0, tau_d_s=0.05), dt_s=0.01, out_min=-2.0, out_max=2.0)
    pid.update(3.0, 1.0)
    pid.track(-0.7, setpoint=30.0, measurement=31.0)
    assert pid.update(30.0, 31.0) == pytest.approx(-0.7)
    # and from there it integrates normally: u = P + I + ki dt e
    assert pid.update(30.0, 31.0) == pytest.approx(-0.7 + 2.0 * 0.01 * -1.0)


def test_reset_forgets_history() -> None:
    pid = PID(PIDGains(kp=1.0, ki=5.0, kd=1.0), dt_s=0.01)
    for k in range(10):
        pid.update(1.0, 0.1 * k)
    pid.reset()
    assert pid.update(1.0, 0.0) == pytest.approx(1.0 + 0.05)


@pytest.mark.parametrize(
    "kwargs",
    [{"kp": -1.0}, {"kp": math.nan}, {"kp": 1.0, "ki": math.inf}, {"kp": 1.0, "tau_d_s": -0.1}],
)
def test_bad_gains_are_refused(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="PID gain"):
        PIDGains(**kwargs)


def test_bad_period_and_limits_are_refused() -> None:
    with pytest.raises(ValueError, match="dt_s"):
        PID(PIDGains(kp=1.0), dt_s=0.0)
    with pytest.raises(ValueError, match="out_min"):
        PID(PIDGains(kp=1.0), dt_s=0.1, out_min=1.0, out_max=1.0)
