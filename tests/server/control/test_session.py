"""ControlSession: typed operations on the real loop (SimBoard, Supervisor, make_controller)."""

from __future__ import annotations

from typing import Any

import pytest

from drivers.base import DriveMode, Side
from drivers.rig import Rig
from drivers.sim.board import SimBoard
from server.control.errors import InvalidArgument, NotSupported
from server.control.session import ControlSession
from server.control.supervisor import Supervisor

RATE_HZ = 1000.0


def session(**kw: Any) -> tuple[ControlSession, list[tuple[str, dict[str, Any]]]]:
    events: list[tuple[str, dict[str, Any]]] = []
    board = SimBoard()
    board.connect()
    s = ControlSession(
        [board],
        Supervisor(rate_hz=RATE_HZ),
        rate_hz=RATE_HZ,
        on_event=lambda name, **data: events.append((name, data)),
        **kw,
    )
    return s, events


def run(s: ControlSession, n: int) -> None:
    for _ in range(n):
        t = (s.loop.ticks + 1) / RATE_HZ
        s.loop.tick(t, t, 0.0)


def test_estop_latches_first_even_when_its_cause_is_refused() -> None:
    s, events = session(coupling="flux-flux")
    with pytest.raises(InvalidArgument) as err:
        s.estop("x", cause="gremlins")
    assert err.value.field == "cause" and "loop_overrun" in str(err.value)
    assert s.supervisor.estopped
    s.estop("storage", cause="storage_error")
    assert "storage_error" in s.safety()["faults"]
    assert [name for name, _ in events] == ["estop"]


def test_set_control_is_all_or_nothing() -> None:
    s, events = session(coupling="flux-flux")
    before = s.control_state()
    with pytest.raises(InvalidArgument) as err:
        s.set_control(gains={"master_flux": {"kp": -1.0}}, neutral_c=31.0)
    assert err.value.field == "gains"
    assert s.control_state() == before and events == []
    s.set_control(coupling="temperature-temperature", gains={"slave_temp": {"kp": 0.25}})
    assert s.coupling == "temperature-temperature"
    assert s.control_state()["gains"]["slave_temp"]["kp"] == 0.25
    s.set_neutral(31.0)
    assert s.neutral_c == 31.0 and [name for name, _ in events] == ["mode", "mode"]


def test_display_hold_inside_the_limits_and_released_to_the_coupling() -> None:
    s, events = session(coupling="flux-flux")
    with pytest.raises(InvalidArgument, match="15-43"):
        s.hold_display(44.0)
    s.hold_display(28.0)
    s.hold_display(27.5)  # moves the hold, no second event
    run(s, 50)
    assert s.display_hold_c == 27.5 and s.loop.master_override is not None
    s.hold_display(None)
    assert s.display_hold_c is None and s.loop.master_override is None
    assert [d["temp_c"] for name, d in events if name == "display_setpoint"] == [28.0, None]


def test_reset_after_an_estop_drives_again() -> None:
    s, _ = session(coupling="flux-flux", neutral_c=30.0)
    run(s, 10)
    s.estop("test")
    run(s, 10)
    assert s.loop.last_commands[Side.MASTER].mode is DriveMode.OFF
    assert s.reset()
    run(s, 10)
    assert s.loop.last_commands[Side.MASTER].mode is DriveMode.CURRENT


def test_touch_needs_the_simulator() -> None:
    rig = Rig([SimBoard()])  # the same physics behind the hardware's interface: no object
    rig.connect()
    s = ControlSession([rig], Supervisor(rate_hz=RATE_HZ), rate_hz=RATE_HZ)
    with pytest.raises(NotSupported):
        s.touch("pine", 22.0)
    sim, _ = session()
    with pytest.raises(InvalidArgument) as err:
        sim.touch("unobtainium", 22.0)
    assert err.value.field == "material"
    assert sim.touch("pine", 22.0) == "pine"
