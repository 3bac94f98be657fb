"""The reference firmware's portable C core (firmware/core), compiled natively with the host
HAL (firmware/host: a pty and a plant model) and run as its own process: the Python host and
`board-check` talk to it exactly as to a board on a USB-serial adapter."""

from __future__ import annotations

import math
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from drivers.base import DriveCommand, DriveMode, Fault, Side
from drivers.boardcheck.report import text
from drivers.boardcheck.run import check
from drivers.serial_board import SerialBoard

REPO = Path(__file__).resolve().parents[2]
BINARY = REPO / "firmware" / "build" / "host" / "teletherm-fw"
BOUND_S = 20.0


@pytest.fixture(scope="module")
def binary() -> Path:
    done = subprocess.run(["make", "-C", str(REPO / "firmware"), "host"], capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    return BINARY


def start(binary: Path, *args: str) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen([str(binary), *args], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    name, path = proc.stdout.readline().split()
    assert name == "board"
    return proc, path


@pytest.fixture
def firmware(binary: Path) -> Iterator[str]:
    proc, path = start(binary)
    yield path
    proc.terminate()
    assert proc.wait(timeout=10) == 0
    assert proc.stdout is not None
    proc.stdout.close()


def test_board_check_passes_the_native_firmware(firmware: str) -> None:
    result = check([firmware])
    assert result.passed, text(result)
    (board,) = result.boards
    assert board.identity is not None and board.identity.firmware == "teletherm-fw 1"
    assert board.verdicts["5.4"].figures["detail_ms"] >= 100


def test_two_one_channel_firmware_boards_pass_together(binary: Path) -> None:
    a, pa = start(binary, "--sides", "master", "--board-id", "fw-master")
    b, pb = start(binary, "--sides", "slave", "--board-id", "fw-slave")
    try:
        result = check([pa, pb])
        assert result.passed, text(result)
        assert result.pair is not None and result.pair.status == "pass"
    finally:
        for p in (a, b):
            p.terminate()
            p.wait(timeout=10)
            assert p.stdout is not None
            p.stdout.close()


def test_serial_board_drives_the_firmware_current_loop_and_its_watchdog(firmware: str) -> None:
    board = SerialBoard(firmware)
    board.connect()
    try:
        assert (
            board.info.sides == (Side.MASTER, Side.SLAVE)
            and board.info.firmware == "teletherm-fw 1"
        )
        assert board.wait_fresh(BOUND_S)
        start_c = board.read(time.monotonic())[Side.MASTER].face_temp_c

        def near(target_a: float) -> bool:
            board.command({Side.MASTER: DriveCommand.current(target_a)})  # feeds the watchdog
            r = board.read(time.monotonic())[Side.MASTER]
            return not r.stale and abs(r.current_a - target_a) < 0.05

        assert board.wait_for(lambda: near(1.0), BOUND_S), "the current loop did not settle"
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            near(1.0)
            time.sleep(0.01)
        cooled_c = board.read(time.monotonic())[Side.MASTER].face_temp_c
        assert cooled_c < start_c, (start_c, cooled_c)  # positive current cools the face
        # over the limit: the firmware clips the setpoint to its declared 2.8 A
        peak_a, deadline = 0.0, time.monotonic() + 0.5
        while time.monotonic() < deadline:
            board.command({Side.MASTER: DriveCommand(DriveMode.CURRENT, 10.0)})
            r = board.read(time.monotonic())[Side.MASTER]
            if not r.stale:
                peak_a = max(peak_a, abs(r.current_a))
            time.sleep(0.005)
        assert 2.5 < peak_a <= 2.8 * 1.1 + 0.05, peak_a
        # stop commanding: the firmware's watchdog turns the drive off and says so
        assert board.wait_for(
            lambda: board.read(time.monotonic())[Side.MASTER].faults & Fault.WATCHDOG, BOUND_S
        )
        r = board.read(time.monotonic())[Side.MASTER]
        assert r.faults & Fault.DRIVE_DISABLED and board.last_fault_report is not None
        assert board.wait_for(
            lambda: abs(board.read(time.monotonic())[Side.MASTER].current_a) < 0.05, BOUND_S
        )
        assert math.isfinite(r.flux_w)
    finally:
        board.close()


@pytest.mark.process
def test_teletherm_serve_runs_on_the_native_firmware(firmware: str, tmp_path: Path) -> None:
    from tests.support.server import ServerProcess

    server = ServerProcess(
        tmp_path / "data", args=("--master-port", firmware, "--slave-port", firmware)
    )
    try:
        server.start()
        health = server.health()
        assert health["mode"] == "hardware", health
    finally:
        server.stop()
        server.kill()
