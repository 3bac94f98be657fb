"""The issue's objects on the project's simulator (Plant + SimBoard), through the runner's tick.

The property test (test_safety_properties.py) covers the space on a small lumped plant; these
cases repeat the named extremes on the full model (sensor layers, plate masses, heat sink), where
the Peltier face and the sensed face are separate nodes: the *true* temperature the finger
touches (`T_display_c` of the plant's truth) must stay within the display limits.
"""

from __future__ import annotations

from dataclasses import replace

import pytest

from drivers.base import ChannelReading, DriveCommand, Side
from drivers.sim.board import SimBoard
from drivers.sim.materials import MATERIALS
from drivers.sim.plant import OUTPUTS, Plant, PlantConfig
from server.control.limits import SafetyLimits
from server.control.schemes import make_controller
from server.control.supervisor import Supervisor

RATE_HZ = 1000.0
DT = 1.0 / RATE_HZ
I_DISPLAY = OUTPUTS.index("T_display_c")


class Rogue:
    def __init__(self, current_a: float) -> None:
        self.current_a = current_a

    def update(self, master: object, slave: object) -> tuple[DriveCommand, DriveCommand]:
        return DriveCommand.current(self.current_a), DriveCommand.current(self.current_a)


STIFF = {loop: {"kp": 50.0, "ki": 50.0} for loop in ("master_temp", "master_flux", "slave_temp")}

CASES = {
    "rogue heat, aluminum 70 C": (lambda: Rogue(-5.0), "aluminum", 70.0, None),
    "stiff T/T, aluminum 70 C": (
        lambda: make_controller("temperature-temperature", rate_hz=RATE_HZ, gains=STIFF),
        "aluminum",
        70.0,
        None,
    ),
    "stiff flux/T, copper -10 C": (
        lambda: make_controller("flux-temperature", rate_hz=RATE_HZ, gains=STIFF),
        "copper",
        -10.0,
        None,
    ),
    "rogue cold, copper -10 C": (lambda: Rogue(5.0), "copper", -10.0, None),
    "rogue heat, master sensor frozen at 1 s": (lambda: Rogue(-5.0), "aluminum", 70.0, "frozen"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_display_stays_in_limits_on_the_simulator(case: str) -> None:
    make, material, object_c, fault = CASES[case]
    lim = SafetyLimits()
    plant = Plant(PlantConfig(material=MATERIALS[material], object_temp_c=object_c), seed=1)
    board = SimBoard(plant, step_s=DT)
    ctl = make()
    sup = Supervisor(lim, rate_hz=RATE_HZ)
    board.connect()
    frozen: ChannelReading | None = None
    lo = hi = float(plant.truth_vector()[I_DISPLAY])
    for k in range(3000):
        now = k * DT
        if k == 300:
            board.touch(material, object_c)
        readings = dict(board.read(now))
        if fault == "frozen" and now >= 1.0:
            m = readings[Side.MASTER]
            frozen = frozen or m
            readings[Side.MASTER] = replace(frozen, board_time_s=m.board_time_s, seq=m.seq)
        sup.check(now, readings)
        cm, cs = ctl.update(readings[Side.MASTER], readings[Side.SLAVE])
        board.command(sup.filter(now, readings, {Side.MASTER: cm, Side.SLAVE: cs}))
        t_true = float(plant.truth_vector()[I_DISPLAY])
        lo, hi = min(lo, t_true), max(hi, t_true)
    board.close()
    assert lim.display_min_c <= lo and hi <= lim.display_max_c, (case, lo, hi, sup.faults)
    if fault == "frozen":
        assert "sensor_frozen" in sup.faults
