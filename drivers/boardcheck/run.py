"""The order of the checks on one board, and the cross-check of two boards.

Order matters: power-up silence first (nothing sent yet), then what needs no Command (the
stream, Heartbeats, Config, garbage, Nacks: the watchdog must stay unarmed throughout), then
the checks that drive the channels, then a reconnect. Every board is left with its drive off.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field

from drivers.base import DriveMode
from drivers.boardcheck import checks_drive, checks_input, checks_stream
from drivers.boardcheck.clauses import CLAUSES, Verdict, Verdicts
from drivers.boardcheck.probe import Arrival, BoardProbe, ProbeError
from drivers.boardcheck.session import Session
from drivers.protocol.messages import Identity


@dataclass
class BoardResult:
    url: str
    identity: Identity | None
    verdicts: Verdicts
    error: str = ""

    @property
    def passed(self) -> bool:
        return not self.error and self.verdicts.passed


@dataclass
class CheckResult:
    boards: list[BoardResult]
    pair: Verdict | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(b.passed for b in self.boards) and (
            self.pair is None or self.pair.status != "fail"
        )


def check_board(url: str, *, baudrate: int = 921_600) -> BoardResult:
    probe = BoardProbe(url, baudrate=baudrate)
    s = Session(probe)
    try:
        probe.open()
    except ProbeError as exc:
        return BoardResult(url, None, s.verdicts, error=str(exc))
    segments: list[list[Arrival]] = []
    try:
        if not checks_stream.power_up_and_handshake(s):
            for clause in CLAUSES:
                if clause != "3.4":
                    s.verdicts[clause].skip("not reached: the board never identified itself")
            return BoardResult(url, None, s.verdicts)
        checks_stream.streaming(s)
        checks_input.heartbeats(s)
        checks_input.config(s)
        checks_input.garbage(s)
        checks_input.nacks(s)
        checks_drive.commands(s)
        checks_drive.watchdog(s)
        segments.append(list(probe.history))
        probe.history = []
        checks_drive.reconnect(s)
        segments.append(list(probe.history))
        checks_stream.framing_and_sequence(s, segments)
        for clause in CLAUSES:
            if clause != "3.4":
                s.verdicts[clause]
        return BoardResult(url, s.identity, s.verdicts)
    except ProbeError as exc:
        return BoardResult(url, s.identity, s.verdicts, error=str(exc))
    finally:
        with contextlib.suppress(ProbeError, AssertionError):
            if s.identity is not None and probe.port is not None:
                s.command(DriveMode.OFF, [0.0] * s.channels)
        probe.close()


def check(urls: list[str], *, baudrate: int = 921_600) -> CheckResult:
    """Every board in turn; with two, also 3.4 (distinct ids, each side once)."""
    boards = [check_board(url, baudrate=baudrate) for url in urls]
    result = CheckResult(boards)
    if len(boards) == 2:
        v = Verdict("3.4")
        ids = [b.identity for b in boards]
        if all(i is not None for i in ids):
            a, b = ids
            assert a is not None and b is not None
            sides = [ch.side for ch in a.channels] + [ch.side for ch in b.channels]
            v.figures["sides"] = [side.value for side in sides]
            if a.board_id == b.board_id:
                v.fail(f"both boards say they are {a.board_id}")
            if len(set(sides)) != len(sides):
                v.fail(f"a side is carried twice: {[side.value for side in sides]}")
        else:
            v.skip("a board did not identify itself")
        result.pair = v
    return result
