"""Rig: the two sides of the teleoperator over one two-channel board or two one-channel boards.

The seed's Fig. 8 drives both Peltier pumps from one I/O board; a bench may instead have one
board per side. The control loop should not care, so a Rig is itself a `drivers.base.Board`
carrying both sides, routing each side's read and command to the board that carries it:

    rig = Rig.from_ports("/dev/ttyACM0")                   # one two-channel board
    rig = Rig.from_ports("/dev/ttyACM0", "/dev/ttyACM1")   # master board, slave board
    rig = Rig([SimBoard()])                                # any Board works
    rig.connect(); rig.read(now_s); rig.command({...}); rig.safe_off(); rig.close()
    rig.stats()          # LinkStats summed over the boards (connected: all of them)
    rig.board_stats()    # {"master": LinkStats, "slave": LinkStats} or {"board": ...}

`connect()` checks that the boards together carry each side exactly once (and, through
`from_ports`, that the board on the master port is the master's), and leaves nothing
connected if any board fails. `safe_off()` reaches every board even if one of them raises.

Imports drivers only.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Mapping, Sequence
from typing import Any

from drivers.base import (
    Board,
    BoardError,
    BoardInfo,
    BoardNotConnected,
    ChannelReading,
    DriveCommand,
    LinkStats,
    Side,
)

BOTH_SIDES = (Side.MASTER, Side.SLAVE)
_COUNTERS = (
    "frames_rx",
    "frames_tx",
    "crc_errors",
    "decode_errors",
    "lost_frames",
    "resyncs",
    "reconnects",
    "stale_reads",
)


class Rig:
    """Both sides over one or two boards. See the module docstring."""

    def __init__(self, boards: Sequence[Board], names: Sequence[str] | None = None) -> None:
        if not 1 <= len(boards) <= 2:
            raise BoardError(f"a rig has one or two boards, got {len(boards)}")
        if names is None:
            names = ("board",) if len(boards) == 1 else ("master", "slave")
        if len(names) != len(boards) or len(set(names)) != len(names):
            raise BoardError("one distinct name per board")
        self.boards: dict[str, Board] = dict(zip(names, boards, strict=True))
        self._by_side: dict[Side, Board] = {}
        self._info: BoardInfo | None = None

    @classmethod
    def from_ports(cls, master_url: str, slave_url: str | None = None, **serial: Any) -> Rig:
        """SerialBoards on these pyserial URLs; one URL (or the same twice) = one two-channel
        board. Keyword arguments go to every `SerialBoard` (baudrate, stale_after_s, ...)."""
        from drivers.serial_board import SerialBoard  # pyserial only when serial is wanted

        if slave_url is None or slave_url == master_url:
            return cls([SerialBoard(master_url, name="board", expected_sides=BOTH_SIDES, **serial)])
        return cls(
            [
                SerialBoard(master_url, name="master", expected_sides=(Side.MASTER,), **serial),
                SerialBoard(slave_url, name="slave", expected_sides=(Side.SLAVE,), **serial),
            ]
        )

    # -- Board interface ------------------------------------------------------------------
    @property
    def info(self) -> BoardInfo:
        if self._info is None:
            raise BoardNotConnected("rig not connected (call connect() first)")
        return self._info

    def connect(self) -> None:
        done: list[Board] = []
        try:
            by_side: dict[Side, Board] = {}
            for name, board in self.boards.items():
                board.connect()
                done.append(board)
                for side in board.info.sides:
                    if side in by_side:
                        raise BoardError(f"{side} is carried by two boards (the second: {name})")
                    by_side[side] = board
            missing = [s.value for s in BOTH_SIDES if s not in by_side]
            if missing:
                raise BoardError(f"no board carries {', '.join(missing)}")
        except BaseException:
            for board in done:
                with contextlib.suppress(Exception):
                    board.close()
            raise
        self._by_side = {side: by_side[side] for side in BOTH_SIDES}
        infos = [b.info for b in self.boards.values()]
        self._info = BoardInfo(
            board_id="+".join(i.board_id for i in infos),
            protocol_version=min(i.protocol_version for i in infos),
            sides=BOTH_SIDES,
            limits={side: self._by_side[side].info.limits[side] for side in BOTH_SIDES},
            sensors=tuple(s for s in infos[0].sensors if all(s in i.sensors for i in infos)),
            firmware="+".join(i.firmware for i in infos),
            simulated=all(i.simulated for i in infos),
        )

    def read(self, now_s: float) -> dict[Side, ChannelReading]:
        if not self._by_side:
            raise BoardNotConnected("rig not connected (call connect() first)")
        out: dict[Side, ChannelReading] = {}
        for board in self.boards.values():
            out.update(board.read(now_s))
        return out

    def command(self, commands: Mapping[Side, DriveCommand]) -> None:
        if not self._by_side:
            raise BoardNotConnected("rig not connected (call connect() first)")
        per_board: dict[int, dict[Side, DriveCommand]] = {}
        for side, cmd in commands.items():
            if side not in self._by_side:
                raise BoardError(f"unknown side {side!r}")
            per_board.setdefault(id(self._by_side[side]), {})[side] = cmd
        for board in self.boards.values():
            if id(board) in per_board:
                board.command(per_board[id(board)])

    def safe_off(self) -> None:
        for board in self.boards.values():
            with contextlib.suppress(Exception):
                board.safe_off()

    def close(self) -> None:
        for board in self.boards.values():
            with contextlib.suppress(Exception):
                board.close()
        self._by_side = {}

    def stats(self) -> LinkStats:
        """The boards' counters summed; connected only when every board is; worst latency."""
        per = list(self.board_stats().values())
        total = LinkStats(connected=all(s.connected for s in per))
        for name in _COUNTERS:
            setattr(total, name, sum(getattr(s, name) for s in per))
        total.last_seen_age_s = max(s.last_seen_age_s for s in per)
        total.rtt_p50_s = _worst([s.rtt_p50_s for s in per])
        total.rtt_p99_s = _worst([s.rtt_p99_s for s in per])
        for s in per:
            for key, value in s.extra.items():
                total.extra[key] = (
                    _worst([total.extra.get(key, math.nan), value])
                    if key.endswith("_s")
                    else total.extra.get(key, 0.0) + value
                )
        return total

    def board_stats(self) -> dict[str, LinkStats]:
        return {name: board.stats() for name, board in self.boards.items()}


def _worst(values: list[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return max(finite) if finite else math.nan
