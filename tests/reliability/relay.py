"""A faulty serial cable for tests: a pseudo-terminal relay that corrupts, drops and delays bytes.

    emulator pty  <->  PtyRelay  <->  relay pty (behind a stable symlink)  <->  server

The server opens `relay.path`, a symlink to the slave end of a pty the relay owns; the relay
copies bytes both ways between that pty's master end and the emulator's pty, applying faults:

- `corrupt_p`: probability that a byte has one random bit flipped;
- `drop_p`: probability that a byte is lost;
- `delay_s`: every chunk is held this long before it is forwarded (a slow, buffered link);
- `mute()`: the cable is cut but the port stays open (bytes vanish both ways) — a dead link;
- `unplug()`: the port disappears (the pty's master is closed: the server's reads fail with EIO
  and the symlink is removed) — `replug()` makes a fresh pty behind the same symlink, as udev
  does for a board that comes back.

Every fault is counted (`stats`), so a test can check the server counted at least as many. Real
file descriptors and a thread with `select`; no mocks. Bounded: `close()` stops the thread.
"""

from __future__ import annotations

import contextlib
import os
import random
import select
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass
from pathlib import Path


@dataclass
class RelayStats:
    bytes_to_server: int = 0
    bytes_to_board: int = 0
    corrupted: int = 0
    dropped: int = 0
    muted: int = 0


def _raw(fd: int) -> None:
    with contextlib.suppress(OSError):
        tty.setraw(fd)


class PtyRelay:
    """Relay between the emulator's pty (`upstream_path`) and a pty at `link_path` (a symlink)."""

    def __init__(
        self, upstream_path: str, link_path: str | os.PathLike[str], seed: int = 0
    ) -> None:
        self.upstream_path = upstream_path
        self.path = str(link_path)
        self.corrupt_p = 0.0
        self.drop_p = 0.0
        self.delay_s = 0.0
        self.stats = RelayStats()
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._muted = False
        self._plugged = False
        self._stop = threading.Event()
        self._up_fd = os.open(upstream_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        _raw(self._up_fd)
        self._master_fd = -1
        self._slave_fd = -1
        # (due time, fd to write to, data) — delayed chunks, in order.
        self._pending: deque[tuple[float, int, bytes]] = deque()
        self.replug()
        self._thread = threading.Thread(target=self._run, name="pty-relay", daemon=True)
        self._thread.start()

    # -- faults ---------------------------------------------------------------------------------
    def set_faults(self, corrupt_p: float = 0.0, drop_p: float = 0.0, delay_s: float = 0.0) -> None:
        with self._lock:
            self.corrupt_p, self.drop_p, self.delay_s = corrupt_p, drop_p, delay_s

    def mute(self, muted: bool = True) -> None:
        with self._lock:
            self._muted = muted

    def unplug(self) -> None:
        """The board disappears: the pty closes (the server's reads fail) and is unlinked."""
        with self._lock:
            self._plugged = False
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)
            for fd in (self._master_fd, self._slave_fd):
                if fd >= 0:
                    with contextlib.suppress(OSError):
                        os.close(fd)
            self._master_fd = self._slave_fd = -1
            self._pending.clear()

    def replug(self) -> None:
        """The board comes back: a fresh pty behind the same symlink."""
        with self._lock:
            master_fd, slave_fd = os.openpty()
            _raw(slave_fd)
            os.set_blocking(master_fd, False)
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)
            os.symlink(os.ttyname(slave_fd), self.path)
            # Keep our slave fd open: a pty whose slave was never opened reads EIO on the master.
            self._master_fd, self._slave_fd = master_fd, slave_fd
            self._plugged = True

    # -- the copying thread ---------------------------------------------------------------------
    def _mangle(self, data: bytes) -> bytes:
        if self.corrupt_p <= 0.0 and self.drop_p <= 0.0:
            return data
        out = bytearray()
        for byte in data:
            if self.drop_p > 0.0 and self._rng.random() < self.drop_p:
                self.stats.dropped += 1
                continue
            if self.corrupt_p > 0.0 and self._rng.random() < self.corrupt_p:
                byte ^= 1 << self._rng.randrange(8)
                self.stats.corrupted += 1
            out.append(byte)
        return bytes(out)

    def _forward(self, src: int, to_server: bool) -> None:
        try:
            data = os.read(src, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return  # EIO: the other end is closed (unplugged or not yet opened)
        if not data:
            return
        with self._lock:
            if self._muted:
                self.stats.muted += len(data)
                return
            if to_server:
                self.stats.bytes_to_server += len(data)
            else:
                self.stats.bytes_to_board += len(data)
            data = self._mangle(data)
            # The destination is looked up now, not when select() began: a replug in between
            # must receive these bytes.
            dst = self._master_fd if to_server else self._up_fd
            due = time.monotonic() + self.delay_s
            if data:
                self._pending.append((due, dst, data))

    def _flush(self) -> None:
        now = time.monotonic()
        while True:
            with self._lock:
                if not self._pending or self._pending[0][0] > now:
                    return
                _due, dst, data = self._pending.popleft()
                if dst == -1 or (dst != self._up_fd and dst != self._master_fd):
                    continue  # written to a pty that has since been unplugged
            with contextlib.suppress(OSError):
                os.write(dst, data)

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                fds = [self._up_fd] + ([self._master_fd] if self._plugged else [])
                master = self._master_fd
            try:
                readable, _, _ = select.select(fds, [], [], 0.002)
            except (OSError, ValueError):
                time.sleep(0.002)
                continue
            for fd in readable:
                if fd == self._up_fd:
                    self._forward(fd, to_server=True)
                elif fd == master:
                    self._forward(fd, to_server=False)
            self._flush()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.unplug()
        with contextlib.suppress(OSError):
            os.close(self._up_fd)

    def __enter__(self) -> PtyRelay:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def wait_for(path: str | Path, timeout_s: float = 10.0) -> None:
    """Wait until `path` exists (a pty the emulator announces)."""
    deadline = time.monotonic() + timeout_s
    while not Path(path).exists():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{path} did not appear within {timeout_s} s")
        time.sleep(0.01)
