"""The simulated link (server/control/delay.py) and the exergy guard's arithmetic (passivity.py)."""

from __future__ import annotations

import math
import random

import pytest

from drivers.base import DriveCommand, Side
from server.control.delay import DelayedPair, DelayLine, LinkModel
from server.control.passivity import ExergyGuard, exergy_flow_w, exergy_j
from server.control.remote import RemoteSignals
from server.control.schemes import COUPLINGS, make_controller
from tests.server.control.lumped import LumpedPlant

RATE_HZ = 1000.0
DT = 1.0 / RATE_HZ


def sig(t: float) -> RemoteSignals:
    return RemoteSignals(time_s=t, temp_c=30.0, flux_w=0.0, contact=False, material=None)


@pytest.mark.parametrize(
    ("field", "value"),
    [("delay_s", -0.1), ("jitter_s", math.nan), ("loss", 1.0), ("period_s", -1.0)],
)
def test_link_model_refuses_bad_values(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field.split("_")[0]):
        LinkModel(**{field: value})


def test_delay_line_delivers_after_the_delay_and_never_goes_back_in_time() -> None:
    line = DelayLine(LinkModel(delay_s=0.2, jitter_s=0.05), random.Random(1))
    newest = -math.inf
    for k in range(2000):
        now = k * DT
        line.send(now, sig(now))
        got = line.receive(now)
        if now < 0.15 - 1e-9:
            assert got is None
        if got is not None:
            age = now - got.time_s
            assert 0.15 - 1e-9 <= age <= 0.25 + 1e-9 or age > 0.25  # late only if overtaken
            assert got.time_s >= newest  # reordered messages are never used after newer ones
            newest = got.time_s
    assert newest > 2.0 - 0.26


def test_delay_line_loses_about_the_given_fraction() -> None:
    line = DelayLine(LinkModel(loss=0.01), random.Random(3))
    for k in range(20_000):
        line.send(k * DT, sig(k * DT))
    assert line.sent == 20_000
    assert 100 <= line.lost <= 300


def test_delay_line_send_period() -> None:
    line = DelayLine(LinkModel(period_s=0.01), random.Random(0))
    for k in range(1000):
        line.send(k * DT, sig(k * DT))
    assert line.sent == 100


@pytest.mark.parametrize("coupling", COUPLINGS)
def test_a_pair_over_a_perfect_link_is_the_one_host_controller(coupling: str) -> None:
    plant_a, plant_b = LumpedPlant(), LumpedPlant()
    whole = make_controller(coupling, rate_hz=RATE_HZ)
    pair = DelayedPair(coupling, rate_hz=RATE_HZ)
    for k in range(4000):
        if k == 1000:
            plant_a.touch("aluminum", 22.0)
            plant_b.touch("aluminum", 22.0)
        ma, sa = plant_a.sense()
        mb, sb = plant_b.sense()
        cmd_a = whole.update(ma, sa)
        cmd_b = pair.update(mb, sb)
        assert cmd_a == cmd_b, k
        plant_a.command(*cmd_a)
        plant_b.command(*cmd_b)
        plant_a.step(DT)
        plant_b.step(DT)


def test_over_a_delayed_link_the_master_learns_of_the_contact_a_delay_later() -> None:
    plant = LumpedPlant()
    pair = DelayedPair("temperature-temperature", rate_hz=RATE_HZ, link=LinkModel(delay_s=0.2))
    coupled_at = None
    for k in range(2000):
        if k == 500:
            plant.touch("aluminum", 22.0)
        m, s = plant.sense()
        cmds = pair.update(m, s)
        if coupled_at is None and pair.master.controller.mode == "coupled":
            coupled_at = k * DT
        plant.command(*cmds)
        plant.step(DT)
    assert coupled_at == pytest.approx(0.7, abs=2e-3)


def test_exergy_flow_and_storage() -> None:
    t0 = 32.0
    assert exergy_flow_w(1.0, t0, t0) == 0.0
    assert exergy_flow_w(1.0, 40.0, t0) > 0  # heat into a body above the dead state: exergy in
    assert exergy_flow_w(1.0, 20.0, t0) < 0  # into a body below it: its exergy falls
    assert exergy_flow_w(-1.0, 20.0, t0) > 0  # taking heat from a cold body: exergy rises
    assert exergy_j(1.0, t0, t0) == 0.0
    for temp in (5.0, 20.0, 31.9, 32.1, 45.0):
        assert exergy_j(0.6, temp, t0) > 0
        # dEx/dt = Q (1 - T0/T): the storage's rate is the flow for Q = C dT/dt
        h = 1e-4
        rate = (exergy_j(0.6, temp + h, t0) - exergy_j(0.6, temp - h, t0)) / (2 * h)
        assert rate == pytest.approx(exergy_flow_w(0.6, temp, t0) / 1.0, rel=1e-5)


def test_guard_fades_the_coupling_out_once_it_delivered_more_than_it_was_given() -> None:
    g = ExergyGuard(DT, 32.0, allowance_j=0.01, band_j=0.005)
    assert g.update(0.0) == 1.0
    # the display at 24 C takes 2 W from the finger: it delivers exergy 2 (305.15/297.15 - 1) W
    rate = -exergy_flow_w(2.0, 24.0, 32.0)
    assert rate > 0
    ticks = 0
    while g.update(0.0) > 0.0:
        g.observe(2.0, 24.0)
        ticks += 1
        assert ticks < 10_000
    assert g.exergy_out_j == pytest.approx(0.01, abs=rate * DT * 2)
    assert g.engaged_s > 0
    # the other side reports exergy received: the budget reopens
    assert g.update(1.0) == 1.0
    with pytest.raises(ValueError):
        ExergyGuard(DT, 32.0, band_j=0.0)


def test_guarded_half_stops_actuating_when_out_of_budget() -> None:
    """A master on the lumped plant told to follow a 19 C slave (below the 25 C room: a surface
    no passive object in the room shows) whose slave never reports exergy received: with the
    guard the display stops short of it (its current fades to 0 A) and never gets near 19 C."""
    from server.control.remote import MasterCoupling

    results = {}
    for guard in (False, True):
        plant = LumpedPlant()
        master = MasterCoupling("temperature-temperature", rate_hz=RATE_HZ, guard=guard)
        for k in range(int(10 * RATE_HZ)):
            m, _ = plant.sense()
            remote = RemoteSignals(k * DT, 19.0, 1.0, True, None, exergy_in_j=0.0)
            cmd = master.step(m, remote, k * DT)
            plant.command(cmd, DriveCommand.off())
            plant.step(DT)
        results[guard] = plant.sense()[0].face_temp_c
        assert master.side is Side.MASTER
        if guard:
            assert master.guard is not None and master.guard.engaged_s > 5.0
    assert results[False] == pytest.approx(19.0, abs=0.5)
    assert results[True] > 23.0


def test_scenario_link_fields_are_validated() -> None:
    from server.control.offline import Scenario, ScenarioError

    with pytest.raises(ScenarioError, match="cannot run over a link"):
        Scenario(coupling="impedance", link_delay_s=0.1).validate()
    with pytest.raises(ScenarioError, match="--link-delay"):
        Scenario(coupling="flux-flux", link_delay_s=-0.1).validate()
    with pytest.raises(ScenarioError, match="--link-loss"):
        Scenario(coupling="flux-flux", link_delay_s=0.1, link_loss=1.0).validate()
    with pytest.raises(ScenarioError, match="--coupling"):
        Scenario(coupling="model-mediated").validate()  # one host: not a one-host coupling
    Scenario(coupling="model-mediated", link_delay_s=0.0).validate()
