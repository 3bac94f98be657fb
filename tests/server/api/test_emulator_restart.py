"""`teletherm serve` on the board emulator through a pseudo-terminal: safe on exit, restartable.

The emulator (drivers/emulator.py, a SimBoard behind a real pty) runs in this process; its
watchdog is set to its longest (1 s), so a drive found off right after the server exits was
switched off by the server's safe_off, not by the watchdog (`watchdog_trips` stays 0).
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from drivers.base import DriveMode, Side
from drivers.emulator import Emulator
from drivers.sim.board import SimBoard
from tests.support.server import ServerProcess

pytestmark = pytest.mark.process  # the real `teletherm serve` subprocess


@pytest.fixture
def emulator() -> Iterator[Emulator]:
    emu = Emulator(backend=SimBoard(), layout="one", watchdog_s=1.0)
    emu.start()
    # A board is a real-time device: on this shared 2-core machine the emulator's thread would
    # otherwise starve and its telemetry go stale (the supervisor rightly trips on that).
    thread = emu._thread
    if thread is not None and thread.native_id is not None:
        with contextlib.suppress(PermissionError, OSError):
            os.sched_setscheduler(thread.native_id, os.SCHED_FIFO, os.sched_param(40))
    try:
        yield emu
    finally:
        emu.stop()


def _wait(predicate, timeout_s: float = 10.0) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.01)
    return False


def _drive_on(emu: Emulator) -> bool:
    return any(c.mode is not DriveMode.OFF for c in emu.backend.commands.values())  # type: ignore[attr-defined]


def _drive_off(emu: Emulator) -> bool:
    cmds = emu.backend.commands  # type: ignore[attr-defined]
    return all(cmds[s].mode is DriveMode.OFF for s in (Side.MASTER, Side.SLAVE))


class OffWatcher:
    """Polls the emulated board: when did the drive go off, and had the watchdog tripped yet?"""

    def __init__(self, emu: Emulator) -> None:
        self.emu = emu
        self.trips_when_off: int | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            trips = self.emu.stats("board").watchdog_trips
            if _drive_off(self.emu):
                self.trips_when_off = trips
                return
            time.sleep(0.002)

    def __enter__(self) -> OffWatcher:
        self.trips_before = self.emu.stats("board").watchdog_trips
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._thread.join(15)
        self._stop.set()

    @property
    def off_by_the_server(self) -> bool:
        """The drive went off while the watchdog trip count had not moved."""
        return self.trips_when_off is not None and self.trips_when_off == self.trips_before


def _driving(server: ServerProcess, emu: Emulator) -> bool:
    """Wait until the coupling drives the board. On this loaded machine the supervisor may trip
    on a late telemetry frame (stale/frozen): that is its job; reset it, as an operator would."""
    end = time.monotonic() + 90  # generous: a passing run takes what the condition takes
    while time.monotonic() < end:
        if server.get("/api/health", auth=False)["safety"]["state"] != "ok":
            server.request("POST", "/api/control/reset")
        elif _wait(lambda: _drive_on(emu), 0.5):
            return True
        time.sleep(0.2)
    return False


def _serve(tmp: Path, path: str) -> ServerProcess:
    return ServerProcess(
        tmp,
        args=("--master-port", path),
        env={"TELETHERM_RATE": "500", "TELETHERM_COUPLING": "flux-temperature"},
    )


def test_serve_on_the_emulator_goes_safe_on_exit_and_restarts(
    emulator: Emulator, tmp_path: Path
) -> None:
    path = emulator.path("board")
    server = _serve(tmp_path, path).start()
    try:
        health = server.get("/api/health")  # links: the experimenter's view
        assert health["mode"] == "hardware"
        (link,) = health["links"].values()
        assert link["connected"] and link["frames_rx"] > 0
        assert _driving(server, emulator), "the coupling never drove the board"
        with OffWatcher(emulator) as watcher:
            # Ctrl-C after a full, safe shutdown: a clean exit
            assert server.stop(sig=signal.SIGINT) == 0
    finally:
        server.stop()
    assert "Application shutdown complete" in server.log()
    assert watcher.off_by_the_server  # safe state commanded by the server, not the watchdog

    # A second server on the same pty: the board is found again and driven again.
    server = _serve(tmp_path, path).start()
    try:
        health = server.get("/api/health", auth=False)
        assert health["mode"] == "hardware" and health["loop"]["ticks"] > 0
        assert _driving(server, emulator)
        loop_pid = server.get("/api/health", auth=False)["loop"]["pid"]
        assert server.proc is not None
        with OffWatcher(emulator) as watcher:
            os.kill(server.proc.pid, signal.SIGKILL)  # the server dies without any shutdown
            server.proc.wait(10)
        # the loop saw EOF on its socket, went safe and exits by itself
        assert watcher.off_by_the_server
        assert _wait(lambda: not _alive(loop_pid), 10.0)
    finally:
        server.stop()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (not yet reaped by init) counts as gone
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False
