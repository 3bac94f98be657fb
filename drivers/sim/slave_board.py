"""VirtualSlaveBoard: the simulator's robot finger as a one-sided (slave-only) board.

For a station that has a real thermal display and no robot finger (most thermal-display labs):
the master side comes from a real board (`drivers.serial_board.SerialBoard` on the master port),
the slave side from this board, whose robot finger touches a *virtual* object (a catalogue
material or any effusivity, at any temperature), as Ho & Jones (2007) did with model-rendered
materials. The control loop routes each side to the board that carries it
(server/control/loop.py `ControlLoop`), so the couplings, the supervisor and every limit act on
the real display exactly as they do with a real slave.

It is a view of one side of a `SimBoard` (drivers/sim/board.py), whose `Plant` steps both halves
as always; only the slave half is read and driven here — the plant's master half (a simulated
display and finger) sits undriven at its rest state and is never reported. Everything
`SimBoard` does for the slave holds: the module's current/voltage clipping, the command
watchdog, the robot finger's over-temperature trip, `touch` / `release` / `prepare` of the
virtual object (`sim` is the backing board, for those).

Imports drivers only.
"""

from __future__ import annotations

from collections.abc import Mapping

from drivers.base import (
    BoardError,
    BoardInfo,
    ChannelReading,
    DriveCommand,
    LinkStats,
    Side,
)
from drivers.sim.board import SimBoard


class VirtualSlaveBoard:
    """A `Board` carrying only `Side.SLAVE`, backed by a `SimBoard`. Not thread-safe."""

    def __init__(self, sim: SimBoard | None = None, *, board_id: str = "sim-slave") -> None:
        self.sim = sim if sim is not None else SimBoard(board_id=board_id)
        limits = self.sim.info.limits
        self._info = BoardInfo(
            board_id=board_id,
            protocol_version=self.sim.info.protocol_version,
            sides=(Side.SLAVE,),
            limits={Side.SLAVE: limits[Side.SLAVE]},
            firmware=self.sim.info.firmware,
            simulated=True,
        )

    @property
    def info(self) -> BoardInfo:
        return self._info

    def connect(self) -> None:
        self.sim.connect()

    def read(self, now_s: float) -> Mapping[Side, ChannelReading]:
        return {Side.SLAVE: self.sim.read(now_s)[Side.SLAVE]}

    def command(self, commands: Mapping[Side, DriveCommand]) -> None:
        """Drive the robot finger; a master command is refused (this board has no display),
        as `SerialBoard.command` refuses a side its board does not carry."""
        if any(side is not Side.SLAVE for side in commands):
            raise BoardError(f"{self._info.board_id} carries only the slave side")
        self.sim.command(commands)

    def safe_off(self) -> None:
        self.sim.safe_off()

    def close(self) -> None:
        self.sim.close()

    def stats(self) -> LinkStats:
        return self.sim.stats()
