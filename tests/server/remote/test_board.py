"""The peer's side as a board: fed over a real abstract-namespace datagram socket, held between
signals, and stale (Fault.LINK) once the link is silent for its watchdog time."""

from __future__ import annotations

import math
import secrets

from drivers.base import Fault, Side
from server.remote.board import RemoteSideBoard
from server.remote.feed import FeedSample, FeedSender
from tests.support.wait import wait_until


def sample(t: float, seq: int, temp_c: float = 31.0) -> FeedSample:
    return FeedSample(t, temp_c, 30.0, 0.25, 0.1, 0.3, True, 0, seq)


def test_signals_are_held_and_go_stale_after_the_watchdog() -> None:
    name = secrets.token_hex(6)
    board = RemoteSideBoard(Side.SLAVE, name, stale_after_s=0.3, max_age_s=1.0)
    board.connect()
    sender = FeedSender(name)
    try:
        first = board.read(100.0)[Side.SLAVE]
        assert first.stale and first.faults & Fault.LINK and math.isnan(first.face_temp_c)
        assert sender.send(sample(99.9, 1))
        wait_until(lambda: not board.read(100.0)[Side.SLAVE].stale, what="a fresh reading")
        r = board.read(100.1)[Side.SLAVE]
        assert r.face_temp_c == 31.0 and r.contact and not r.stale  # held (zero-order)
        assert board.read(100.29)[Side.SLAVE].stale is False
        late = board.read(100.31)[Side.SLAVE]
        assert late.stale and late.faults & Fault.LINK  # silent for more than 0.3 s
        # an older sample (reordered on the way) never replaces a newer one
        sender.send(sample(99.8, 0, temp_c=20.0))
        wait_until(lambda: (board.read(100.31), board.late_dropped)[1] == 1, what="the late sample")
        assert board.read(100.31)[Side.SLAVE].face_temp_c == 31.0
    finally:
        sender.close()
        board.close()


def test_a_signal_too_old_on_arrival_is_stale() -> None:
    name = secrets.token_hex(6)
    board = RemoteSideBoard(Side.MASTER, name, stale_after_s=0.3, max_age_s=1.0)
    board.connect()
    sender = FeedSender(name)
    try:
        sender.send(sample(10.0, 1))
        wait_until(lambda: board.read(12.0)[Side.MASTER].seq == 1, what="the old sample")
        assert board.read(12.0)[Side.MASTER].stale  # 2 s old: a link queueing seconds is dead
    finally:
        sender.close()
        board.close()
