"""The exergy passivity guard as a station's setting: on by default, switched while running.

`ControlSession(guard=...)` with a station's controller factory (server/remote/coupling.py), as
the control process builds it; the guard's effect on the lumped plant of tests/server/control
(the display told to follow a 19 C slave that reports no exergy received: a guard stops it).
"""

from __future__ import annotations

from typing import Any

import pytest

from drivers.base import DriveCommand
from drivers.sim.board import SimBoard
from server.control.errors import NotSupported
from server.control.remote import MasterCoupling, RemoteSignals
from server.control.session import ControlSession
from server.control.supervisor import Supervisor
from server.remote.coupling import make_master_controller
from tests.server.control.lumped import LumpedPlant

RATE_HZ = 1000.0
DT = 1.0 / RATE_HZ


def station_session(**kw: Any) -> tuple[ControlSession, list[dict[str, Any]]]:
    modes: list[dict[str, Any]] = []
    board = SimBoard()
    board.connect()
    s = ControlSession(
        [board],
        Supervisor(rate_hz=RATE_HZ),
        rate_hz=RATE_HZ,
        controller_factory=make_master_controller,
        on_event=lambda name, **data: modes.append(data) if name == "mode" else None,
        **kw,
    )
    return s, modes


def guard_on(s: ControlSession) -> bool:
    return bool(getattr(s.controller, "guard_on"))  # noqa: B009 (a station's controller)


def test_a_stations_guard_is_switched_and_kept_across_couplings() -> None:
    s, modes = station_session(coupling="temperature-temperature", guard=True)
    assert guard_on(s) and s.control_state()["guard"] is True
    s.set_control(guard=False)
    assert not guard_on(s) and modes[-1]["guard"] is False  # the master forwards "mode"
    s.set_control(coupling="model-mediated")  # a new controller keeps the setting
    assert not guard_on(s)
    s.set_control(guard=True)
    assert guard_on(s)
    s.set_control(coupling="none")  # no split coupling: nothing to guard, the setting stays
    assert not hasattr(s.controller, "set_guard") and s.control_state()["guard"] is True
    s.set_control(coupling="flux-flux")
    assert guard_on(s)


def test_one_host_has_no_guard_to_switch() -> None:
    board = SimBoard()
    board.connect()
    s = ControlSession([board], Supervisor(rate_hz=RATE_HZ), rate_hz=RATE_HZ)
    assert s.control_state()["guard"] is None
    with pytest.raises(NotSupported):
        s.set_control(coupling="flux-flux", guard=True)
    assert s.coupling == "none"  # all or nothing


def run(master: MasterCoupling, plant: LumpedPlant, seconds: float, k0: int = 0) -> int:
    k = k0
    for k in range(k0, k0 + int(seconds * RATE_HZ)):
        m, _ = plant.sense()
        remote = RemoteSignals(k * DT, 19.0, 1.0, True, None, exergy_in_j=0.0)
        plant.command(master.step(m, remote, k * DT), DriveCommand.off())
        plant.step(DT)
    return k + 1


def test_switched_on_while_running_the_guard_stops_the_display_short_and_off_lets_it_go() -> None:
    plant = LumpedPlant()
    master = MasterCoupling("temperature-temperature", rate_hz=RATE_HZ)  # off
    master.set_guard(True)
    k = run(master, plant, 10.0)
    assert master.guard is not None and master.guard.engaged_s > 5.0
    assert plant.sense()[0].face_temp_c > 23.0  # as tests/server/control/test_delay.py
    master.set_guard(False)
    run(master, plant, 10.0, k)
    assert plant.sense()[0].face_temp_c == pytest.approx(19.0, abs=0.5)
