"""The fault relay itself does what the serial-fault tests rely on (real ptys)."""

from __future__ import annotations

import os
import time
import tty
from pathlib import Path

import pytest

from tests.reliability.relay import PtyRelay


def _read_for(fd: int, n: int, timeout_s: float = 2.0) -> bytes:
    got = b""
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        try:
            got += os.read(fd, 65536)
        except BlockingIOError:
            time.sleep(0.002)
    return got


@pytest.fixture
def board_pty():
    """A pty standing in for the emulator: we hold its master; the relay opens its slave."""
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    yield master, os.ttyname(slave)
    os.close(master)
    os.close(slave)


def _open_link(path: str) -> int:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd)
    return fd


def test_clean_relay_passes_bytes_both_ways(board_pty, tmp_path: Path) -> None:
    board, upstream = board_pty
    with PtyRelay(upstream, tmp_path / "tty") as relay:
        link = _open_link(relay.path)
        payload = bytes(range(256)) * 4
        os.write(board, payload)
        assert _read_for(link, len(payload)) == payload
        os.write(link, b"command")
        assert _read_for(board, 7) == b"command"
        os.close(link)


def test_corrupt_drop_and_mute_are_applied_and_counted(board_pty, tmp_path: Path) -> None:
    board, upstream = board_pty
    with PtyRelay(upstream, tmp_path / "tty", seed=1) as relay:
        link = _open_link(relay.path)
        relay.set_faults(corrupt_p=0.05, drop_p=0.05)
        payload = bytes(2000)
        for i in range(0, len(payload), 200):
            os.write(board, payload[i : i + 200])
            time.sleep(0.002)
        got = _read_for(link, len(payload) - relay.stats.dropped, timeout_s=3.0)
        assert len(got) == len(payload) - relay.stats.dropped
        assert 40 < relay.stats.dropped < 180  # binomial(2000, 0.05): 100 +- 4 sigma
        assert sum(1 for b in got if b) == relay.stats.corrupted > 40
        relay.set_faults()
        relay.mute()
        os.write(board, b"lost")
        assert _read_for(link, 4, timeout_s=0.3) == b""
        assert relay.stats.muted == 4
        os.close(link)


def test_unplug_fails_reads_and_replug_restores_the_path(board_pty, tmp_path: Path) -> None:
    board, upstream = board_pty
    with PtyRelay(upstream, tmp_path / "tty") as relay:
        link = _open_link(relay.path)
        relay.unplug()
        assert not os.path.exists(relay.path)
        time.sleep(0.05)
        with pytest.raises(OSError):
            for _ in range(50):  # EIO (or EOF) once the master is gone
                if os.read(link, 10) == b"":
                    raise OSError("EOF")
                time.sleep(0.01)
        os.close(link)
        relay.replug()
        link = _open_link(relay.path)
        os.write(board, b"back")
        assert _read_for(link, 4) == b"back"
        os.close(link)
