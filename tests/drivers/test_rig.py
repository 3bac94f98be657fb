"""Rig: both sides over one two-channel board or two one-channel boards, through real ptys."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from drivers.base import BoardError, BoardNotConnected, DriveCommand, DriveMode, Side
from drivers.emulator import Emulator
from drivers.rig import Rig
from tests.drivers.standin import StandInBoard
from tests.drivers.test_serial_board import matches_sent


@pytest.fixture
def two_boards() -> Iterator[Emulator]:
    with Emulator(StandInBoard(), layout="two", rate_hz=300.0, watchdog_s=1.0) as emu:
        yield emu
    assert emu.error is None


def _wait(predicate: object, timeout_s: float = 20.0) -> bool:  # a bound, not a timing
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return True
        time.sleep(0.01)
    return False


def test_two_one_channel_boards_route_each_side(two_boards: Emulator) -> None:
    rig = Rig.from_ports(two_boards.path("master"), two_boards.path("slave"))
    rig.connect()
    try:
        assert set(rig.boards) == {"master", "slave"}
        assert rig.info.sides == (Side.MASTER, Side.SLAVE)
        assert rig.info.board_id == "emu-master+emu-slave"
        # (values a float32 carries exactly, so equality is the right check)
        rig.command(
            {Side.MASTER: DriveCommand.current(0.75), Side.SLAVE: DriveCommand.voltage(1.25)}
        )
        assert _wait(lambda: two_boards.drive("slave")[Side.SLAVE].enabled)
        assert _wait(lambda: two_boards.drive("master")[Side.MASTER].enabled)
        assert two_boards.drive("master")[Side.MASTER] == DriveCommand(DriveMode.CURRENT, 0.75)
        assert two_boards.drive("slave")[Side.SLAVE] == DriveCommand(DriveMode.VOLTAGE, 1.25)

        def fresh() -> bool:
            r = rig.read(time.monotonic())
            return not any(x.stale for x in r.values())

        assert _wait(fresh)
        readings = rig.read(time.monotonic())
        matches_sent(two_boards, "master", {Side.MASTER: readings[Side.MASTER]}, (Side.MASTER,))
        matches_sent(two_boards, "slave", {Side.SLAVE: readings[Side.SLAVE]}, (Side.SLAVE,))
        per = rig.board_stats()
        total = rig.stats()
        assert total.connected and set(per) == {"master", "slave"}
        assert total.frames_rx == per["master"].frames_rx + per["slave"].frames_rx  # sum, not max
        rig.safe_off()
        assert _wait(lambda: not two_boards.drive("master")[Side.MASTER].enabled)
        assert _wait(lambda: not two_boards.drive("slave")[Side.SLAVE].enabled)
    finally:
        rig.close()


def test_one_url_is_one_two_channel_board() -> None:
    with Emulator(StandInBoard(), layout="one", rate_hz=300.0, watchdog_s=1.0) as emu:
        rig = Rig.from_ports(emu.path("board"), emu.path("board"))
        rig.connect()
        try:
            assert list(rig.boards) == ["board"]
            rig.command({Side.SLAVE: DriveCommand.current(0.3)})
            assert _wait(lambda: emu.drive("board")[Side.SLAVE].enabled)
            assert not emu.drive("board")[Side.MASTER].enabled
        finally:
            rig.close()


def test_swapped_ports_are_refused_and_nothing_stays_connected(two_boards: Emulator) -> None:
    rig = Rig.from_ports(two_boards.path("slave"), two_boards.path("master"))
    with pytest.raises(BoardError):
        rig.connect()
    with pytest.raises(BoardNotConnected):
        rig.read(0.0)
    assert not any(b.stats().connected for b in rig.boards.values())


def test_any_board_works_and_a_side_carried_twice_is_refused() -> None:
    rig = Rig([StandInBoard()])
    rig.connect()
    r = rig.read(0.0)
    assert r[Side.MASTER].face_temp_c == 25.0 and set(r) == {Side.MASTER, Side.SLAVE}
    rig.close()
    with pytest.raises(BoardError, match="two boards"):
        Rig([StandInBoard(), StandInBoard()]).connect()
    with pytest.raises(BoardError, match="one or two"):
        Rig([])


class _Broken(StandInBoard):
    def safe_off(self) -> None:
        self.safe_off_called = True
        raise RuntimeError("board on fire")


def test_safe_off_reaches_every_board_even_if_one_raises() -> None:
    broken, good = _Broken(), StandInBoard()
    broken.info = type(broken.info)(**{**_fields(broken.info), "sides": (Side.MASTER,)})
    good.info = type(good.info)(**{**_fields(good.info), "sides": (Side.SLAVE,)})
    rig = Rig([broken, good])
    rig.connect()
    rig.command({Side.MASTER: DriveCommand.current(1.0), Side.SLAVE: DriveCommand.current(1.0)})
    assert good.cmd[Side.SLAVE].enabled
    rig.safe_off()  # must not raise
    assert broken.safe_off_called and not good.cmd[Side.SLAVE].enabled


def _fields(info: object) -> dict:
    return {name: getattr(info, name) for name in info.__dataclass_fields__}  # type: ignore[attr-defined]
