"""The split coupling (server/control/remote.py): each station's half of a scheme.

With zero delay a master half and a slave half compute exactly the one-host controller's commands;
stale remote signals (none, too old, from the future, not finite) make the master hold the
neutral zone and the slave regulate to neutral; model-mediated: the slave publishes its object
estimate, the master renders only once it has one.
"""

from __future__ import annotations

import math
import random

import pytest

from drivers.base import DriveCommand, DriveMode, Side
from server.control.remote import (
    DEFAULT_MAX_AGE_S,
    FUTURE_TOLERANCE_S,
    MODEL_MEDIATED,
    REMOTE_COUPLINGS,
    MasterCoupling,
    RemoteSignals,
    SlaveCoupling,
    make_pair,
    nearest_material,
    usable,
)
from server.control.schemes import COUPLINGS, make_controller
from tests.server.control.lumped import LumpedPlant
from tests.server.control.readings import reading

RATE_HZ = 1000.0
DT = 1.0 / RATE_HZ


@pytest.mark.parametrize("coupling", COUPLINGS)
def test_zero_delay_split_is_the_one_host_controller(coupling: str) -> None:
    """Random readings, contact on and off: both halves give the one-host commands, tick by tick."""
    rng = random.Random(7)
    whole = make_controller(coupling, rate_hz=RATE_HZ)
    master, slave = make_pair(coupling, rate_hz=RATE_HZ)
    contact = False
    for k in range(3000):
        if k % 500 == 250:
            contact = not contact
        now = k * DT
        rm = reading(Side.MASTER, 30 + 4 * rng.random(), rng.uniform(-1, 1), contact=False)
        rs = reading(Side.SLAVE, 22 + 10 * rng.random(), rng.uniform(-2, 2), contact)
        want_m, want_s = whole.update(rm, rs)
        got_m = master.step(rm, slave.signals(rs, now), now)
        got_s = slave.step(rs, master.signals(rm, now), now)
        assert got_m == want_m, k
        assert got_s == want_s, k


def test_usable_rejects_missing_old_future_and_nan() -> None:
    sig = RemoteSignals(time_s=10.0, temp_c=30.0, flux_w=0.1, contact=True, material=None)
    assert usable(sig, 10.0, DEFAULT_MAX_AGE_S)
    assert usable(sig, 10.0 + DEFAULT_MAX_AGE_S, DEFAULT_MAX_AGE_S)
    assert not usable(sig, 10.0 + DEFAULT_MAX_AGE_S + 1e-6, DEFAULT_MAX_AGE_S)
    assert usable(sig, 10.0 - 0.8 * FUTURE_TOLERANCE_S, DEFAULT_MAX_AGE_S)
    assert not usable(sig, 10.0 - FUTURE_TOLERANCE_S - 1e-3, DEFAULT_MAX_AGE_S)
    assert not usable(None, 10.0, DEFAULT_MAX_AGE_S)
    nan = RemoteSignals(time_s=10.0, temp_c=math.nan, flux_w=0.1, contact=True, material=None)
    assert not usable(nan, 10.0, DEFAULT_MAX_AGE_S)


@pytest.mark.parametrize("coupling", REMOTE_COUPLINGS)
def test_stale_master_holds_the_neutral_zone(coupling: str) -> None:
    """On the lumped plant, a master whose slave signals stop mid-contact goes back to 32 C."""
    plant = LumpedPlant(display_c=26.0)
    master = MasterCoupling(coupling, rate_hz=RATE_HZ)
    # a slave in contact at 24 C, whose signals stop arriving at t = 2 s
    for k in range(int(20 * RATE_HZ)):
        now = k * DT
        rm, _ = plant.sense()
        t_sent = min(now, 2.0)
        remote = RemoteSignals(
            time_s=t_sent,
            temp_c=24.0,
            flux_w=1.0,
            contact=True,
            material="aluminum",
            object_temp_c=22.0,
            effusivity=24_000.0,
        )
        cmd = master.step(rm, remote, now)
        assert cmd.mode is DriveMode.CURRENT
        assert abs(cmd.value) <= 2.8
        if now > 2.0 + DEFAULT_MAX_AGE_S:
            assert master.mode == "stale"
        plant.command(cmd, cmd.off())
        plant.step(DT)
    display, _ = plant.sense()
    assert display.face_temp_c == pytest.approx(32.0, abs=0.3)


def test_stale_slave_regulates_to_neutral_even_in_contact() -> None:
    plant = LumpedPlant(robot_c=28.0)
    plant.touch("aluminum", 30.0)
    slave = SlaveCoupling("temperature-temperature", rate_hz=RATE_HZ)
    for k in range(int(30 * RATE_HZ)):
        _, rs = plant.sense()
        assert rs.contact
        cmd = slave.step(rs, None, k * DT)
        assert slave.mode == "stale"
        plant.command(DriveCommand.off(), cmd)
        plant.step(DT)
    _, rs = plant.sense()
    assert rs.face_temp_c == pytest.approx(32.0, abs=0.5)


def test_model_mediated_master_waits_for_an_estimate_then_renders_it() -> None:
    master = MasterCoupling(MODEL_MEDIATED, rate_hz=RATE_HZ)
    rm = reading(Side.MASTER, 32.0, 0.1, contact=False)
    no_estimate = RemoteSignals(time_s=0.0, temp_c=30.0, flux_w=2.0, contact=True, material=None)
    master.step(rm, no_estimate, 0.0)
    assert master.controller.mode == "neutral"
    assert master.rendered_object is None
    est = RemoteSignals(
        time_s=0.001,
        temp_c=30.0,
        flux_w=2.0,
        contact=True,
        material="aluminum",
        object_temp_c=22.0,
        effusivity=24_000.0,
    )
    master.step(rm, est, 0.001)
    assert master.controller.mode == "rendering"
    assert master.rendered_object == pytest.approx((22.0, 24_000.0))
    # a new estimate is blended in, not stepped to
    est2 = RemoteSignals(0.002, 30.0, 2.0, True, "glass", object_temp_c=24.0, effusivity=1_600.0)
    master.step(rm, est2, 0.002)
    t0, e = master.rendered_object or (math.nan, math.nan)
    assert 22.0 < t0 < 22.1
    assert 20_000 < e < 24_000


def test_model_mediated_slave_publishes_its_estimate_in_contact() -> None:
    plant = LumpedPlant()
    slave = SlaveCoupling(MODEL_MEDIATED, rate_hz=RATE_HZ)
    master_sig = RemoteSignals(0.0, 32.0, 0.1, False, None)
    sent = None
    for k in range(int(2 * RATE_HZ)):
        now = k * DT
        if k == 500:
            plant.touch("aluminum", 22.0)
        _, rs = plant.sense()
        master_sig = RemoteSignals(now, 32.0, 0.1, False, None)
        cmd = slave.step(rs, master_sig, now)
        sent = slave.signals(rs, now)
        if k < 500:
            assert sent.effusivity is None
        plant.command(DriveCommand.off(), cmd)
        plant.step(DT)
    assert sent is not None and sent.contact
    assert sent.effusivity is not None and sent.object_temp_c is not None
    assert sent.material is not None
    assert math.isfinite(sent.effusivity) and math.isfinite(sent.object_temp_c)


def test_nearest_material() -> None:
    assert nearest_material(24_000.0) == "aluminum"
    assert nearest_material(37_000.0) == "copper"
    assert nearest_material(math.nan) is None


def test_unknown_coupling_and_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown coupling"):
        MasterCoupling("impedance", rate_hz=RATE_HZ)
    with pytest.raises(ValueError, match="max_age_s"):
        SlaveCoupling("flux-flux", rate_hz=RATE_HZ, max_age_s=0.0)
