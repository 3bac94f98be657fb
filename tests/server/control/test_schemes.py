"""Each scheme's law against the seed's equations 18-25; the neutral-zone mode around contact."""

from __future__ import annotations

import math
import random
from collections.abc import Callable

import pytest

from drivers.base import DriveMode, Side
from server.control.fourchannel import CouplingGains
from server.control.limits import LimitsError
from server.control.pid import PIDGains
from server.control.schemes import CHANNELS, COUPLINGS, DEFAULT_GAINS, make_controller
from tests.server.control.lumped import LumpedPlant
from tests.server.control.readings import reading

RATE_HZ = 1000.0
DT = 1.0 / RATE_HZ


Err = Callable[[float, float, float, float], float]  # (T_m, T_s, phi_m, phi_s) -> error

# The seed's laws, written out again here from the paper (not from the code): the error each
# side's controller acts on, and the sign that turns tau into Peltier current (positive current
# cools the face; a positive temperature error asks for heat; a positive master flux error asks
# the display to draw more heat from the finger; a positive slave flux error asks the robot to
# push more heat into the object).
LAWS: dict[str, tuple[Err, float, Err, float]] = {
    # eq. 18: tau_m = Cm (phi_s - phi_m); eq. 19: tau_s = Cs (phi_m - phi_s)
    "flux-flux": (lambda tm, ts, pm, ps: ps - pm, +1.0, lambda tm, ts, pm, ps: pm - ps, -1.0),
    # eq. 20: tau_m = Cm (phi_s - phi_m); eq. 21: tau_s = Cs (T_m - T_s)
    "flux-temperature": (
        lambda tm, ts, pm, ps: ps - pm,
        +1.0,
        lambda tm, ts, pm, ps: tm - ts,
        -1.0,
    ),
    # eq. 22: tau_m = Cm (T_s - T_m); eq. 23: tau_s = Cs (T_m - T_s)
    "temperature-temperature": (
        lambda tm, ts, pm, ps: ts - tm,
        -1.0,
        lambda tm, ts, pm, ps: tm - ts,
        -1.0,
    ),
    # eq. 24: tau_m = Cm (T_o - T_m), T_o the slave's contact temperature;
    # eq. 25: tau_s = Cs (phi_m - phi_s)
    "temperature-flux": (
        lambda tm, ts, pm, ps: ts - tm,
        -1.0,
        lambda tm, ts, pm, ps: pm - ps,
        -1.0,
    ),
}

KP_M, KI_M, KP_S, KI_S = 0.05, 0.3, 0.04, 0.2


def pi_gains() -> CouplingGains:
    g_m = PIDGains(kp=KP_M, ki=KI_M)
    g_s = PIDGains(kp=KP_S, ki=KI_S)
    return CouplingGains(master_temp=g_m, master_flux=g_m, slave_temp=g_s, slave_flux=g_s)


@pytest.mark.parametrize("coupling", COUPLINGS)
def test_each_law_is_the_seeds_equation(coupling: str) -> None:
    err_m, sign_m, err_s, sign_s = LAWS[coupling]
    ctl = make_controller(coupling, rate_hz=RATE_HZ, gains=pi_gains())
    # First tick in contact with zero errors: the bumpless hand-over starts every PID at 0.
    t0 = 30.0
    out_m, out_s = ctl.update(reading(Side.MASTER, t0, 0.5), reading(Side.SLAVE, t0, 0.5))
    assert out_m.mode is DriveMode.CURRENT and out_s.mode is DriveMode.CURRENT
    assert out_m.value == pytest.approx(0.0, abs=1e-12)
    assert out_s.value == pytest.approx(0.0, abs=1e-12)
    rng = random.Random(3)
    sum_m = sum_s = 0.0
    for _ in range(40):
        tm, ts = t0 + rng.uniform(-0.5, 0.5), t0 + rng.uniform(-0.5, 0.5)
        pm, ps = rng.uniform(0.0, 1.0), rng.uniform(0.0, 1.0)
        out_m, out_s = ctl.update(reading(Side.MASTER, tm, pm), reading(Side.SLAVE, ts, ps))
        em, es = err_m(tm, ts, pm, ps), err_s(tm, ts, pm, ps)
        sum_m += em
        sum_s += es
        # C = kp + ki/s, discretised as in pid.py: u_k = kp e_k + ki dt sum(e)
        assert out_m.value == pytest.approx(sign_m * (KP_M * em + KI_M * DT * sum_m), abs=1e-12)
        assert out_s.value == pytest.approx(sign_s * (KP_S * es + KI_S * DT * sum_s), abs=1e-12)


@pytest.mark.parametrize(
    ("coupling", "zero"),
    [
        ("flux-flux", ("c2", "c3")),
        ("flux-temperature", ("c1", "c2")),
        ("temperature-temperature", ("c1", "c4")),
        ("temperature-flux", ("c3", "c4")),
    ],
)
def test_channel_presets_match_the_seed(coupling: str, zero: tuple[str, str]) -> None:
    ch = CHANNELS[coupling]
    for name in ("c1", "c2", "c3", "c4"):
        assert getattr(ch, name) == (0.0 if name in zero else 1.0), name


def test_unused_variables_do_not_matter() -> None:
    # temperature-temperature ignores fluxes entirely (section III-C: "no consideration is given
    # to heat flux"); flux-flux ignores temperatures.
    for coupling, vary in (("temperature-temperature", "flux"), ("flux-flux", "temp")):
        a = make_controller(coupling, rate_hz=RATE_HZ)
        b = make_controller(coupling, rate_hz=RATE_HZ)
        for k in range(20):
            tm, ts, pm, ps = 31.0 + 0.1 * k, 30.0, 0.2, 0.4 + 0.01 * k
            ra = (reading(Side.MASTER, tm, pm), reading(Side.SLAVE, ts, ps))
            if vary == "flux":
                rb = (reading(Side.MASTER, tm, pm + 3), reading(Side.SLAVE, ts, ps - 2))
            else:
                rb = (reading(Side.MASTER, tm + 3, pm), reading(Side.SLAVE, ts - 2, ps))
            assert a.update(*ra) == b.update(*rb)


def test_none_drives_nothing() -> None:
    ctl = make_controller("none", rate_hz=RATE_HZ)
    m, s = ctl.update(reading(Side.MASTER, 20.0, 3.0), reading(Side.SLAVE, 50.0, -3.0))
    assert not m.enabled and not s.enabled


def test_bad_names_and_setpoints_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown coupling 'force-force'"):
        make_controller("force-force", rate_hz=RATE_HZ)
    with pytest.raises(ValueError, match="rate_hz"):
        make_controller("flux-flux", rate_hz=0)
    ctl = make_controller("flux-flux", rate_hz=RATE_HZ)
    with pytest.raises(LimitsError, match="neutral"):
        ctl.set_neutral(36.0)
    with pytest.raises(LimitsError, match="neutral"):
        make_controller("temperature-temperature", rate_hz=RATE_HZ, neutral_c=28.0)
    with pytest.raises(ValueError, match="unknown control loop"):
        ctl.set_gains({"master": {"kp": 1.0}})
    with pytest.raises(ValueError, match="unknown gain"):
        ctl.set_gains(master_temp={"kq": 1.0})


def test_set_gains_accepts_partial_mappings() -> None:
    ctl = make_controller("temperature-temperature", rate_hz=RATE_HZ)
    ctl.set_gains(master_temp={"kp": 0.7})
    assert ctl.gains.master_temp.kp == 0.7  # type: ignore[union-attr]
    # the gains not named keep their defaults
    default = DEFAULT_GAINS["temperature-temperature"].master_temp
    assert ctl.gains.master_temp.ki == default.ki  # type: ignore[union-attr]


def test_nan_reading_gives_drive_off() -> None:
    ctl = make_controller("temperature-temperature", rate_hz=RATE_HZ)
    m, s = ctl.update(reading(Side.MASTER, math.nan, 0.0), reading(Side.SLAVE, 30.0, 0.0))
    assert not m.enabled and not s.enabled


def run_plant(
    coupling: str, seconds: float, plant: LumpedPlant, ctl: object, log: list[tuple[float, ...]]
) -> None:
    for _ in range(round(seconds * RATE_HZ)):
        m, s = plant.sense()
        cm, cs = ctl.update(m, s)  # type: ignore[attr-defined]
        plant.command(cm, cs)
        plant.step(DT)
        log.append((plant.time_s, m.face_temp_c, cm.value, cs.value, float(s.contact)))


def test_neutral_regulation_holds_the_display_at_32_before_contact() -> None:
    plant = LumpedPlant(display_c=25.0, robot_c=20.0, finger_c=34.0)
    ctl = make_controller("temperature-temperature", rate_hz=RATE_HZ)
    log: list[tuple[float, ...]] = []
    run_plant("temperature-temperature", 30.0, plant, ctl, log)
    assert plant.master.face_c == pytest.approx(32.0, abs=0.05)
    # the setpoint ramps at 1 C/s from 25 C, so the display cannot have jumped there
    t_at_5s = next(r[1] for r in log if r[0] >= 5.0)
    assert t_at_5s < 31.0
    # the slave follows the display into the neutral zone
    assert plant.slave.face_c == pytest.approx(32.0, abs=0.2)


def test_set_neutral_moves_the_regulation_within_the_zone() -> None:
    plant = LumpedPlant()
    ctl = make_controller("flux-temperature", rate_hz=RATE_HZ, neutral_c=30.0)
    run_plant("flux-temperature", 15.0, plant, ctl, [])
    assert plant.master.face_c == pytest.approx(30.0, abs=0.05)
    ctl.set_neutral(34.5)
    run_plant("flux-temperature", 15.0, plant, ctl, [])
    assert plant.master.face_c == pytest.approx(34.5, abs=0.05)


@pytest.mark.parametrize("coupling", COUPLINGS)
def test_contact_starts_the_law_and_release_returns_to_neutral_bumplessly(coupling: str) -> None:
    plant = LumpedPlant()
    ctl = make_controller(coupling, rate_hz=RATE_HZ)
    log: list[tuple[float, ...]] = []
    run_plant(coupling, 2.0, plant, ctl, log)
    assert ctl.mode == "neutral"
    plant.touch("aluminum", 22.0)
    run_plant(coupling, 2.0, plant, ctl, log)
    assert ctl.mode == "coupled"
    plant.release()
    run_plant(coupling, 12.0, plant, ctl, log)
    assert ctl.mode == "neutral"
    assert plant.master.face_c == pytest.approx(32.0, abs=0.2)
    # bumpless: at each switch the commanded currents move no more than on ordinary ticks
    switches = [k for k in range(1, len(log)) if log[k][4] != log[k - 1][4]]
    assert len(switches) == 2
    for k in switches:
        for col in (2, 3):
            jump = abs(log[k][col] - log[k - 1][col])
            assert jump < 0.05, (coupling, k, col, jump)
