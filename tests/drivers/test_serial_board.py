"""SerialBoard against the emulator through real pseudo-terminals (no mocked pyserial).

The emulator keeps every telemetry frame it built by sequence number, so each reading the
driver hands out is checked against what the board really sent: a fault may cost samples,
never correctness. Waits are bounded (wait_for), never timed assertions.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator

import pytest

from drivers.base import BoardError, BoardNotConnected, DriveCommand, DriveMode, Fault, Side
from drivers.emulator import Emulator, FaultConfig
from drivers.protocol.messages import Telemetry
from drivers.serial_board import SerialBoard
from tests.drivers.standin import LIMITS, StandInBoard
from tests.support.wait import wait_until

BOUND_S = 20.0  # bound of every wait: generous, since this machine is shared (not a timing)


@pytest.fixture
def emu(tmp_path: object) -> Iterator[Emulator]:
    # a 1 s watchdog, so a slow scheduler cannot trip it behind a test's back
    with Emulator(
        StandInBoard(), rate_hz=500.0, watchdog_s=1.0, link_dir=str(tmp_path)
    ) as emulator:
        yield emulator
    assert emulator.error is None


@pytest.fixture
def board(emu: Emulator) -> Iterator[SerialBoard]:
    b = SerialBoard(emu.path("board"), heartbeat_period_s=0.02, reconnect_min_s=0.02)
    b.connect()
    yield b
    b.close()


def matches_sent(emu: Emulator, name: str, readings: dict, sides: tuple[Side, ...]) -> None:
    """Every fresh reading equals, field for field, the telemetry frame the board sent."""
    sent = emu.sent_telemetry(name)
    for i, side in enumerate(sides):
        r = readings[side]
        tel = sent[r.seq]
        assert isinstance(tel, Telemetry)
        ch = tel.channels[i]
        got = (r.face_temp_c, r.plate_temp_c, r.flux_w, r.current_a, r.voltage_v, r.contact)
        assert got == (
            ch.face_temp_c,
            ch.plate_temp_c,
            ch.flux_w,
            ch.current_a,
            ch.voltage_v,
            ch.contact,
        )
        assert int(r.faults) == ch.faults
        assert r.board_time_s == pytest.approx(tel.board_time_us * 1e-6, abs=1e-9)


def test_handshake_gives_the_boards_identity(board: SerialBoard) -> None:
    info = board.info
    assert info.board_id == "emu-board" and info.simulated and info.protocol_version == 1
    assert info.sides == (Side.MASTER, Side.SLAVE)
    assert info.limits[Side.SLAVE].max_current_a == LIMITS.max_current_a
    assert "flux" in info.sensors and "contact" in info.sensors
    assert board.stats().connected


def test_readings_are_exactly_what_the_board_sent(board: SerialBoard, emu: Emulator) -> None:
    assert board.wait_fresh(BOUND_S)
    r = board.read(time.monotonic())
    assert not r[Side.MASTER].stale and r[Side.MASTER].face_temp_c == 25.0
    matches_sent(emu, "board", r, board.info.sides)
    t0 = r[Side.MASTER].board_time_s
    assert board.wait_fresh(BOUND_S)
    assert board.read(time.monotonic())[Side.MASTER].board_time_s > t0


def test_command_drives_and_is_acknowledged(board: SerialBoard, emu: Emulator) -> None:
    board.command({Side.MASTER: DriveCommand.current(1.5)})
    board.command({Side.SLAVE: DriveCommand.voltage(2.0)})  # master keeps its 1.5 A
    drive = emu.drive("board")
    assert board.wait_for(lambda: emu.drive("board")[Side.SLAVE].enabled, BOUND_S)
    drive = emu.drive("board")
    assert drive[Side.MASTER] == DriveCommand(DriveMode.CURRENT, 1.5)
    assert drive[Side.SLAVE] == DriveCommand(DriveMode.VOLTAGE, 2.0)

    def applied() -> bool:
        r = board.read(time.monotonic())
        return r[Side.MASTER].current_a == 1.5 and r[Side.SLAVE].current_a == 2.0  # V / 1 ohm

    assert board.wait_for(applied, BOUND_S)
    r = board.read(time.monotonic())
    assert not r[Side.MASTER].faults & Fault.DRIVE_DISABLED
    assert board.wait_for(lambda: math.isfinite(board.stats().rtt_p50_s), BOUND_S)
    stats = board.stats()
    assert 0 < stats.rtt_p50_s <= stats.rtt_p99_s
    assert 0 < stats.extra["cmd_ack_p50_s"] <= stats.extra["cmd_ack_p99_s"]
    board.safe_off()
    assert board.wait_for(lambda: not emu.drive("board")[Side.MASTER].enabled, BOUND_S)


def test_bad_commands_are_refused_before_the_wire(board: SerialBoard, emu: Emulator) -> None:
    with pytest.raises(BoardError, match="non-finite"):
        board.command({Side.MASTER: DriveCommand.current(math.nan)})
    with pytest.raises(BoardError, match="unsendable"):
        board.command({Side.MASTER: DriveCommand.voltage(1e39)})
    board.heartbeat()  # a frame after the refused ones: once it is answered, all have arrived
    assert board.wait_for(lambda: math.isfinite(board.stats().rtt_p50_s), BOUND_S)
    assert emu.stats("board").commands_rx == 0  # nothing reached the board


def test_a_side_the_board_does_not_carry_is_refused() -> None:
    with Emulator(StandInBoard(), layout="two", rate_hz=100.0) as emu:
        master = SerialBoard(emu.path("master"))
        master.connect()
        try:
            with pytest.raises(BoardError, match="carries"):
                master.command({Side.SLAVE: DriveCommand.current(0.5)})
            assert master.stats().extra["tx_dropped"] == 0 and emu.stats("master").commands_rx == 0
        finally:
            master.close()


def test_unconnected_board_says_so() -> None:
    b = SerialBoard("/dev/null-does-not-exist")
    with pytest.raises(BoardNotConnected):
        b.read(0.0)
    with pytest.raises(BoardError, match="cannot open"):
        b.connect()
    b.close()  # idempotent, never raises
    with pytest.raises(BoardError, match="URL"):
        SerialBoard("")


def test_a_silent_port_fails_the_handshake() -> None:
    master_fd, slave_fd = os.openpty()  # a pty with no board behind it
    try:
        b = SerialBoard(os.ttyname(slave_fd), handshake_timeout_s=0.3)
        with pytest.raises(BoardError, match="handshake"):
            b.connect()
    finally:
        os.close(master_fd)
        os.close(slave_fd)


def test_a_board_with_other_sides_is_refused(emu: Emulator) -> None:
    b = SerialBoard(emu.path("board"), expected_sides=(Side.MASTER,), handshake_timeout_s=0.5)
    with pytest.raises(BoardError, match="another board"):
        b.connect()


def test_a_stall_is_flagged_stale_and_the_watchdog_trip_is_seen(emu: Emulator) -> None:
    board = SerialBoard(emu.path("board"), watchdog_ms=100)  # via Config: back to 100 ms
    board.connect()
    try:
        assert board.wait_for(lambda: board.info is not None and _watchdog_ms(emu) == 100, BOUND_S)
        board.command({Side.MASTER: DriveCommand.current(1.0)})
        assert board.wait_fresh(BOUND_S)
        emu.stall(0.4)
        assert board.wait_for(lambda: board.read(time.monotonic())[Side.MASTER].stale, BOUND_S)
        r = board.read(time.monotonic())[Side.MASTER]
        assert r.faults & Fault.LINK and board.stats().stale_reads > 0
        # after the stall: fresh again, and the board reports it turned the drive off meanwhile
        assert board.wait_for(lambda: board.stats().extra["fault_reports"] >= 1, BOUND_S)
        assert board.last_fault_report is not None
        assert board.last_fault_report.raised & Fault.WATCHDOG

        def fresh_with_watchdog() -> bool:
            r = board.read(time.monotonic())[Side.MASTER]
            return not r.stale and bool(r.faults & Fault.WATCHDOG) and r.current_a == 0.0

        assert board.wait_for(fresh_with_watchdog, BOUND_S)
    finally:
        board.close()


def _watchdog_ms(emu: Emulator) -> int:
    return round(emu.settings("board")[1] * 1000)


def _watch(board: SerialBoard, emu: Emulator, frames: int) -> int:
    """Read until the board sent `frames` more telemetry frames; check every fresh reading
    against the board's record. Returns how many readings were checked."""
    checked = 0
    target = emu.stats("board").telemetry_tx + frames
    deadline = time.monotonic() + BOUND_S
    while emu.stats("board").telemetry_tx < target and time.monotonic() < deadline:
        board.wait_fresh(0.1)
        r = board.read(time.monotonic())
        if not r[Side.MASTER].stale:
            matches_sent(emu, "board", r, board.info.sides)
            checked += 1
    return checked


def _settle(board: SerialBoard, emu: Emulator) -> None:
    """Faults off; wait for a frame sent after that (so every gap before it is seen).
    Sequence numbers start at 0 and a test sends far fewer than 65,536 frames: no wrap."""
    emu.set_faults(FaultConfig())
    newest = max(emu.sent_telemetry("board"))
    assert board.wait_for(lambda: board.read(time.monotonic())[Side.MASTER].seq > newest, BOUND_S)


def test_dropped_frames_are_counted_exactly(board: SerialBoard, emu: Emulator) -> None:
    emu.set_faults(FaultConfig(drop_p=0.1))
    assert _watch(board, emu, 300) > 20
    _settle(board, emu)
    s, e = board.stats(), emu.stats("board")
    assert e.dropped > 5
    assert s.lost_frames == e.dropped + e.overflows
    assert s.crc_errors == s.decode_errors == 0


def test_garbage_and_bit_flips_are_counted_never_accepted(
    board: SerialBoard, emu: Emulator
) -> None:
    emu.set_faults(FaultConfig(garbage_p=0.05, bitflip_p=0.05))
    assert _watch(board, emu, 400) > 20
    _settle(board, emu)
    s, e = board.stats(), emu.stats("board")
    assert e.garbage_bursts > 3 and e.bitflips > 3
    assert s.crc_errors + s.decode_errors >= e.garbage_bursts
    assert s.lost_frames >= e.bitflips  # a flipped frame is dropped, and its seq missed
    assert s.resyncs >= 1 and s.connected


def test_corrupted_commands_are_dropped_by_the_board(board: SerialBoard, emu: Emulator) -> None:
    emu.set_faults(FaultConfig(rx_bitflip_p=0.3))
    for i in range(200):
        board.command({Side.MASTER: DriveCommand.current(0.001 * i)})
        time.sleep(0.002)
    faulty = emu.stats("board")
    emu.set_faults(FaultConfig())

    # A flipped frame delimiter merges the next frame into the garbage (COBS resyncs at the
    # following delimiter), so the first clean command may be lost too; the loop sends its
    # command every tick, and so does this: re-sent until the drive has it.
    def applied() -> bool:
        board.command({Side.MASTER: DriveCommand.current(0.5)})
        return board.wait_for(lambda: emu.drive("board")[Side.MASTER].value == 0.5, 0.05)

    assert wait_until(applied, timeout_s=BOUND_S, interval_s=0.0, what="the clean command")
    assert faulty.rx_bitflips > 10 and faulty.rx_errors >= 1
    assert faulty.commands_rx < 200  # the corrupted ones never reached the drive


def test_unplug_replug_recovers_by_itself(board: SerialBoard, emu: Emulator) -> None:
    assert board.wait_fresh(BOUND_S)
    emu.unplug(0.3)
    assert board.wait_for(lambda: not board.connected, BOUND_S)
    r = board.read(time.monotonic())
    assert all(x.stale and x.faults & Fault.LINK for x in r.values())
    assert board.wait_for(lambda: board.connected, BOUND_S)
    assert board.wait_fresh(BOUND_S)
    r = board.read(time.monotonic())
    assert not r[Side.MASTER].stale
    matches_sent(emu, "board", r, board.info.sides)
    assert board.stats().reconnects == 1
    board.command({Side.SLAVE: DriveCommand.current(0.25)})
    assert board.wait_for(lambda: emu.drive("board")[Side.SLAVE].value == 0.25, BOUND_S)


def test_repeated_unplugs_each_recover(board: SerialBoard, emu: Emulator) -> None:
    emu.set_faults(FaultConfig(disconnect_every_s=0.35, disconnect_s=0.1))
    assert board.wait_for(lambda: board.stats().reconnects >= 2, BOUND_S)
    emu.set_faults(FaultConfig())
    assert board.wait_for(lambda: board.connected, BOUND_S)
    assert board.wait_fresh(BOUND_S)
    assert emu.stats("board").disconnects >= 2


def test_close_releases_every_descriptor_and_thread(emu: Emulator) -> None:
    import threading

    def fds() -> int:
        return len(os.listdir("/proc/self/fd"))

    before_fds, before_threads = fds(), threading.active_count()
    for _ in range(3):
        b = SerialBoard(emu.path("board"))
        b.connect()
        assert b.wait_fresh(BOUND_S)
        b.close()
        b.close()  # idempotent
    assert fds() == before_fds
    assert threading.active_count() == before_threads


def test_a_url_without_descriptor_goes_through_pyserial() -> None:
    """loop:// echoes the host's own frames back: a Hello is no Identity, so the handshake
    fails cleanly, through the pyserial read/write path (no file descriptor)."""
    b = SerialBoard("loop://", handshake_timeout_s=0.3)
    with pytest.raises(BoardError, match="handshake"):
        b.connect()
    assert b.stats().frames_rx >= 1  # it did decode its own echoed Hello


def test_soak_every_fault_at_once(emu: Emulator) -> None:
    """A control-loop-like host (read, check, command) while every fault is injected: the link
    survives by itself and no wrong value is ever handed out."""
    board = SerialBoard(emu.path("board"), reconnect_min_s=0.02, stale_after_s=0.1)
    board.connect()
    try:
        emu.set_faults(
            FaultConfig(
                garbage_p=0.02,
                bitflip_p=0.02,
                drop_p=0.02,
                rx_bitflip_p=0.05,
                stall_every_s=0.7,
                stall_s=0.15,
                disconnect_every_s=1.2,
                disconnect_s=0.2,
            )
        )
        checked = stale = 0
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            readings = board.read(time.monotonic())
            if readings[Side.MASTER].stale:
                stale += 1
            elif board.connected:
                matches_sent(emu, "board", readings, board.info.sides)
                checked += 1
            board.command({Side.MASTER: DriveCommand.current(0.25)})
            time.sleep(0.005)
        emu.set_faults(FaultConfig())
        assert board.wait_for(lambda: board.connected, BOUND_S)
        assert board.wait_fresh(BOUND_S)
        s, e = board.stats(), emu.stats("board")
        assert checked > 50 and stale > 0
        assert e.disconnects >= 1 and s.reconnects >= 1 and e.stalls >= 1
        assert s.crc_errors + s.decode_errors >= 1 and e.rx_errors >= 1
        board.command({Side.SLAVE: DriveCommand.current(0.5)})
        assert board.wait_for(lambda: emu.drive("board")[Side.SLAVE].value == 0.5, BOUND_S)
    finally:
        board.close()


def test_poll_mode_runs_the_link_from_read_without_a_thread(emu: Emulator) -> None:
    import threading

    threads_before = threading.active_count()
    board = SerialBoard(emu.path("board"), thread=False, reconnect_min_s=0.02)
    board.connect()
    try:
        assert threading.active_count() == threads_before
        assert board.wait_fresh(BOUND_S)
        matches_sent(emu, "board", board.read(time.monotonic()), board.info.sides)
        board.command({Side.MASTER: DriveCommand.current(1.5)})
        assert board.wait_for(lambda: emu.drive("board")[Side.MASTER].value == 1.5, BOUND_S)
        emu.set_faults(FaultConfig(drop_p=0.1))
        target = emu.stats("board").telemetry_tx + 300
        deadline = time.monotonic() + BOUND_S
        while emu.stats("board").telemetry_tx < target and time.monotonic() < deadline:
            r = board.read(time.monotonic())  # read() itself pumps the link
            if not r[Side.MASTER].stale:
                matches_sent(emu, "board", r, board.info.sides)
            time.sleep(0.002)
        _settle(board, emu)
        s, e = board.stats(), emu.stats("board")
        assert e.dropped > 5 and s.lost_frames == e.dropped + e.overflows
        emu.unplug(0.2)
        assert board.wait_for(lambda: not board.connected, BOUND_S)
        assert board.wait_for(lambda: board.connected, BOUND_S)
        assert board.wait_fresh(BOUND_S) and board.stats().reconnects == 1
    finally:
        board.close()
