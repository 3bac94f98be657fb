"""Per-tick compute of the control parts: PID, coupling controller, supervisor (check + filter).

    .venv/bin/python bench/control_tick.py

Feeds 5,000 recorded readings from the simulator (temperature-temperature on aluminum, contact
at 1 s) to each part and prints the median over 5 repetitions of the mean time per tick, in
microseconds. The 1 kHz loop has 1,000 us per tick for everything (read, control, publish).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

from drivers.base import ChannelReading, DriveCommand, Side
from drivers.sim.board import SimBoard
from drivers.sim.materials import MATERIALS
from drivers.sim.plant import Plant, PlantConfig
from server.control.pid import PID, PIDGains
from server.control.schemes import COUPLINGS, make_controller
from server.control.supervisor import Supervisor

N = 5000
DT = 1e-3


def record() -> list[dict[Side, ChannelReading]]:
    plant = Plant(PlantConfig(material=MATERIALS["aluminum"], object_temp_c=22.0), seed=0)
    board = SimBoard(plant, step_s=DT)
    board.connect()
    ctl = make_controller("temperature-temperature", rate_hz=1000.0)
    out = []
    for k in range(N):
        if k == 1000:
            board.touch("aluminum", 22.0)
        r = dict(board.read(k * DT))
        cm, cs = ctl.update(r[Side.MASTER], r[Side.SLAVE])
        board.command({Side.MASTER: cm, Side.SLAVE: cs})
        out.append(r)
    board.close()
    return out


def per_tick_us(fn: Callable[[int, dict[Side, ChannelReading]], object], rs: list) -> float:
    runs = []
    for _ in range(5):
        t0 = time.perf_counter()
        for k, r in enumerate(rs):
            fn(k, r)
        runs.append((time.perf_counter() - t0) / len(rs) * 1e6)
    return statistics.median(runs)


def main() -> None:
    rs = record()
    pid = PID(PIDGains(kp=1.0, ki=1.0, kd=0.1, tau_d_s=0.01), DT, out_min=-2.5, out_max=2.5)
    us = per_tick_us(lambda k, r: pid.update(32.0, r[Side.MASTER].face_temp_c), rs)
    print(f"PID.update                          {us:7.2f} us/tick")
    for name in COUPLINGS:
        ctl = make_controller(name, rate_hz=1000.0)
        us = per_tick_us(lambda k, r, c=ctl: c.update(r[Side.MASTER], r[Side.SLAVE]), rs)
        print(f"controller {name:24} {us:7.2f} us/tick")
    cmd = {Side.MASTER: DriveCommand.current(0.3), Side.SLAVE: DriveCommand.current(-0.3)}
    sups = [Supervisor(rate_hz=1000.0)]

    def sup_tick(k: int, r: dict[Side, ChannelReading]) -> None:
        if k == 0:
            sups[0] = Supervisor(rate_hz=1000.0)
        sups[0].check(k * DT, r)
        sups[0].filter(k * DT, r, cmd)

    print(f"supervisor check + filter           {per_tick_us(sup_tick, rs):7.2f} us/tick")
    assert not sups[0].faults, sups[0].faults


if __name__ == "__main__":
    main()
