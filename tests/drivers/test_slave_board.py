"""VirtualSlaveBoard: one side of a SimBoard, the robot finger only (drivers/sim/slave_board.py)."""

from __future__ import annotations

import pytest

from drivers.base import Board, BoardError, DriveCommand, DriveMode, Side
from drivers.sim.slave_board import VirtualSlaveBoard


def test_it_carries_the_slave_only_and_touches_a_virtual_object() -> None:
    board = VirtualSlaveBoard()
    assert isinstance(board, Board)
    assert board.info.sides == (Side.SLAVE,) and set(board.info.limits) == {Side.SLAVE}
    board.connect()
    try:
        assert set(board.read(0.0)) == {Side.SLAVE}
        with pytest.raises(BoardError):
            board.command({Side.MASTER: DriveCommand.current(0.5)})
        assert board.sim.commands[Side.MASTER].mode is DriveMode.OFF  # nothing reached it
        board.sim.touch("aluminum", 20.0)
        board.command({Side.SLAVE: DriveCommand.current(0.3)})
        reading = board.read(0.2)[Side.SLAVE]
        assert reading.contact and reading.current_a == pytest.approx(0.3)
        assert reading.flux_w > 0  # the ~ambient finger gives heat to the 20 C aluminum
        board.safe_off()
        assert board.sim.commands[Side.SLAVE].mode is DriveMode.OFF
    finally:
        board.close()
