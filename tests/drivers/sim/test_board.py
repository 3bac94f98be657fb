"""SimBoard: the Board interface over the plant — zero-order hold, clipping, voltage drive,
watchdog."""

from __future__ import annotations

import pytest

from drivers.base import Board, BoardNotConnected, DriveCommand, DriveMode, Fault, Side
from drivers.sim.board import SimBoard
from drivers.sim.plant import Plant, PlantConfig


def _board(**kwargs: object) -> SimBoard:
    plant = Plant(PlantConfig(display_temp_c=32.0, ambient_c=25.0))
    board = SimBoard(plant, **kwargs)  # type: ignore[arg-type]
    board.connect()
    return board


def test_is_a_board_and_says_it_is_simulated() -> None:
    board = SimBoard()
    assert isinstance(board, Board)
    assert board.info.simulated
    assert board.info.sides == (Side.MASTER, Side.SLAVE)
    with pytest.raises(BoardNotConnected):
        board.read(0.0)


def test_read_advances_the_plant_to_host_time_in_whole_steps() -> None:
    board = _board()
    board.read(1000.0)  # sets the origin
    readings = board.read(1000.0105)
    assert board.plant.time_s == pytest.approx(0.010)
    assert readings[Side.MASTER].board_time_s == pytest.approx(0.010)
    assert readings[Side.SLAVE].received_s == 1000.0105
    assert readings[Side.MASTER].seq == 2


def test_current_is_clipped_to_the_module_limit() -> None:
    board = _board()
    board.read(0.0)
    limit = board.info.limits[Side.MASTER].max_current_a
    assert limit == pytest.approx(2.8)  # Imax 2.87 A at 300 K, rounded down
    board.command({Side.MASTER: DriveCommand.current(5.0), Side.SLAVE: DriveCommand.current(-9.0)})
    readings = board.read(0.01)
    assert readings[Side.MASTER].current_a == pytest.approx(2.8)
    assert readings[Side.SLAVE].current_a == pytest.approx(-2.8)


def test_voltage_drive_subtracts_the_seebeck_back_emf() -> None:
    # Face at 32 C, sink plate at 25 C: Th - Tc = -7 K; I = (V - alpha dT) / R (peltier.py eq. 3)
    # = (2.0 + 0.012524 * 7) / 1.00192 = 2.0837 A at the first step.
    board = _board()
    board.read(0.0)
    board.command({Side.MASTER: DriveCommand.voltage(2.0)})
    assert board.current_for(Side.MASTER, DriveCommand.voltage(2.0)) == pytest.approx(
        2.0837, abs=1e-3
    )
    assert board.current_for(Side.MASTER, DriveCommand.voltage(99.0)) <= 2.8
    # PWM on a 5 V supply: 40 % is 2 V.
    pwm = board.current_for(Side.MASTER, DriveCommand(DriveMode.PWM, 0.4))
    assert pwm == pytest.approx(2.0837, abs=1e-3)


def test_zero_order_hold_then_watchdog_turns_drive_off() -> None:
    board = _board(watchdog_s=0.5)
    board.read(0.0)
    board.command({Side.MASTER: DriveCommand.current(1.0)})
    readings = board.read(0.3)
    assert readings[Side.MASTER].current_a == 1.0
    assert not readings[Side.MASTER].faults & Fault.WATCHDOG
    readings = board.read(0.7)
    assert readings[Side.MASTER].current_a == 0.0
    assert readings[Side.MASTER].faults & Fault.WATCHDOG
    assert readings[Side.MASTER].faults & Fault.DRIVE_DISABLED
    board.command({Side.MASTER: DriveCommand.current(0.5)})
    readings = board.read(0.8)
    assert not readings[Side.MASTER].faults & Fault.WATCHDOG
    assert readings[Side.MASTER].current_a == 0.5


def test_safe_off_and_close_are_idempotent() -> None:
    board = _board()
    board.read(0.0)
    board.command({Side.MASTER: DriveCommand.current(1.0), Side.SLAVE: DriveCommand.current(1.0)})
    board.safe_off()
    board.safe_off()
    assert all(not c.enabled for c in board.commands.values())
    board.close()
    board.close()


def test_touch_by_name_and_release_drive_the_contact_switch() -> None:
    board = _board()
    board.read(0.0)
    board.touch("nylon", 20.0)
    assert board.read(0.001)[Side.SLAVE].contact is False  # 2 ms debounce
    assert board.read(0.01)[Side.SLAVE].contact is True
    board.release()
    assert board.read(0.02)[Side.SLAVE].contact is False
    with pytest.raises(KeyError, match="unknown material"):
        board.touch("unobtainium", 20.0)


def test_face_outside_the_board_limits_trips_overtemp_and_cuts_that_side() -> None:
    # The display's board-side limit is 60 C (the robot's 150 C, the hottest object modelled):
    # driven hot past it, the display trips the board's own OVERTEMP and its drive goes off.
    board = _board(watchdog_s=None)
    board.read(0.0)
    assert board.info.limits[Side.MASTER].max_temp_c == 60.0
    assert board.info.limits[Side.SLAVE].max_temp_c == 150.0
    board.command({Side.MASTER: DriveCommand.current(-2.8)})  # heats the display face
    t = 0.0
    tripped = False
    while t < 30.0 and not tripped:
        t += 0.05
        tripped = bool(board.read(t)[Side.MASTER].faults & Fault.OVERTEMP)
    assert tripped
    assert board.read(t + 0.02)[Side.MASTER].current_a == 0.0
