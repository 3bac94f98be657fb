"""The board emulator as firmware: handshake, telemetry, limits, watchdog, faults — checked
from a raw pty client with the codec only (no SerialBoard), against docs/protocol.md."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator

import pytest

from drivers.base import DriveMode, Fault, Side
from drivers.emulator import Emulator, FaultConfig
from drivers.protocol.codec import Frame
from drivers.protocol.messages import (
    Command,
    Config,
    ConfigAck,
    FaultReport,
    Heartbeat,
    HeartbeatAck,
    Hello,
    Identity,
    Nack,
    NackReason,
    Setpoint,
    Telemetry,
)
from tests.drivers.rawhost import RawHost
from tests.drivers.standin import LIMITS, StandInBoard


def is_(kind: type) -> Callable[[Frame], bool]:
    return lambda f: isinstance(f.message, kind)


@pytest.fixture
def backend() -> StandInBoard:
    return StandInBoard()


BOUND_S = 20.0  # bound of every wait: generous, since this machine is shared (not a timing)


@pytest.fixture
def emu(backend: StandInBoard) -> Iterator[Emulator]:
    # a 1 s watchdog, so a slow scheduler cannot trip it behind a test's back
    with Emulator(backend, layout="one", rate_hz=500.0, watchdog_s=1.0) as emulator:
        yield emulator
    assert emulator.error is None


@pytest.fixture
def host(emu: Emulator) -> Iterator[RawHost]:
    client = RawHost(emu.path("board"))
    yield client
    client.close()


def test_hello_gets_identity_with_declared_limits(emu: Emulator, host: RawHost) -> None:
    host.send(Hello())
    ident = host.wait(is_(Identity)).message
    assert isinstance(ident, Identity)
    assert ident.board_id == "emu-board" and ident.simulated
    assert [ch.side for ch in ident.channels] == [Side.MASTER, Side.SLAVE]
    assert ident.watchdog_ms == 1000 and ident.telemetry_rate_hz == 500
    for ch in ident.channels:
        assert (ch.max_current_a, ch.max_voltage_v) == (LIMITS.max_current_a, LIMITS.max_voltage_v)
        assert (ch.min_temp_c, ch.max_temp_c) == (LIMITS.min_temp_c, LIMITS.max_temp_c)


def test_no_telemetry_before_the_host_speaks(emu: Emulator, host: RawHost) -> None:
    host.drain(0.1)
    assert host.frames == [] and emu.stats("board").telemetry_tx == 0


def test_telemetry_reports_the_backend_and_the_drive_state(emu: Emulator, host: RawHost) -> None:
    host.send(Hello())
    tel = host.wait(is_(Telemetry)).message
    assert isinstance(tel, Telemetry) and len(tel.channels) == 2
    master, slave = tel.channels
    assert master.face_temp_c == 25.0 and master.current_a == 0.0  # drive off: ambient
    assert not slave.contact
    assert master.faults & Fault.DRIVE_DISABLED and not master.faults & Fault.WATCHDOG
    emu.touch("oak", 22.0)
    host.wait(lambda f: isinstance(f.message, Telemetry) and f.message.channels[1].contact)


def test_command_is_clipped_to_the_declared_limit_and_acknowledged(
    emu: Emulator, host: RawHost, backend: StandInBoard
) -> None:
    host.send(Hello())
    seq = host.send(Command((Setpoint(DriveMode.CURRENT, 9.0), Setpoint(DriveMode.PWM, -3.0))))
    tel = host.wait(lambda f: isinstance(f.message, Telemetry) and f.message.cmd_seq == seq)
    assert isinstance(tel.message, Telemetry)
    assert tel.message.channels[0].current_a == LIMITS.max_current_a
    drive = emu.drive("board")
    assert drive[Side.MASTER].value == LIMITS.max_current_a
    assert drive[Side.SLAVE].mode is DriveMode.PWM and drive[Side.SLAVE].value == -1.0
    assert not tel.message.channels[0].faults & Fault.DRIVE_DISABLED


def test_watchdog_turns_the_drive_off_and_says_so(backend: StandInBoard) -> None:
    with Emulator(backend, rate_hz=500.0) as emu:  # the default watchdog: 100 ms
        host = RawHost(emu.path("board"))
        try:
            _watchdog_scenario(emu, host)
        finally:
            host.close()


def _watchdog_scenario(emu: Emulator, host: RawHost) -> None:
    host.send(Hello())
    ident = host.wait(is_(Identity)).message
    assert isinstance(ident, Identity) and ident.watchdog_ms == 100
    host.send(Command((Setpoint(DriveMode.CURRENT, 1.0), Setpoint(DriveMode.CURRENT, 1.0))))
    report_frame = host.wait(is_(FaultReport))  # no further command: the watchdog trips
    report = report_frame.message
    assert isinstance(report, FaultReport)
    assert report.raised == Fault.WATCHDOG | Fault.DRIVE_DISABLED
    assert report.detail >= 100  # ms since the last valid command: never before the limit
    assert all(not c.enabled for c in emu.drive("board").values())
    tel = host.wait(lambda f: isinstance(f.message, Telemetry) and f.seq > report_frame.seq)
    assert isinstance(tel.message, Telemetry)
    ch = tel.message.channels[0]
    assert ch.faults & Fault.WATCHDOG and ch.current_a == 0.0
    # Heartbeats do not feed the watchdog: still tripped after one
    host.send(Heartbeat(5))
    ack = host.wait(is_(HeartbeatAck))
    tel = host.wait(lambda f: isinstance(f.message, Telemetry) and f.seq > ack.seq)
    assert isinstance(tel.message, Telemetry) and tel.message.channels[0].faults & Fault.WATCHDOG
    # a new Command does, and clears the bit
    seq = host.send(Command((Setpoint(DriveMode.CURRENT, 0.5), Setpoint(DriveMode.OFF))))
    tel = host.wait(lambda f: isinstance(f.message, Telemetry) and f.message.cmd_seq == seq)
    assert isinstance(tel.message, Telemetry)
    assert not tel.message.channels[0].faults & Fault.WATCHDOG
    assert emu.stats("board").watchdog_trips == 1


def test_heartbeat_echoes_its_token(emu: Emulator, host: RawHost) -> None:
    host.send(Heartbeat(0xDEADBEEF))
    ack = host.wait(is_(HeartbeatAck)).message
    assert isinstance(ack, HeartbeatAck) and ack.token == 0xDEADBEEF


def test_wrong_channel_count_and_wrong_direction_are_nacked(
    emu: Emulator, host: RawHost, backend: StandInBoard
) -> None:
    seq = host.send(Command((Setpoint(DriveMode.CURRENT, 1.0),)))
    nack = host.wait(is_(Nack)).message
    assert nack == Nack(0x10, seq, NackReason.WRONG_CHANNEL_COUNT)
    assert backend.commands_seen == []  # refused, not half-applied
    seq = host.send(Telemetry(0, 0, emu.sent_telemetry("board").get(0, _tel()).channels))
    assert host.wait(is_(Nack)).message == Nack(0x80, seq, NackReason.UNKNOWN_TYPE)


def _tel() -> Telemetry:
    from drivers.protocol.messages import TelemetryChannel

    return Telemetry(0, 0, (TelemetryChannel(0, 0, 0, 0, 0, 0, False),))


def test_config_is_applied_or_refused(emu: Emulator, host: RawHost) -> None:
    host.send(Config(200, 50))
    assert host.wait(is_(ConfigAck)).message == ConfigAck(True, 200, 50)
    host.send(Config(200, 5))  # a 5 ms watchdog is below the board's minimum
    assert host.wait(is_(ConfigAck)).message == ConfigAck(False, 200, 50)
    host.send(Hello())
    ident = host.wait(is_(Identity)).message
    assert isinstance(ident, Identity) and (ident.telemetry_rate_hz, ident.watchdog_ms) == (200, 50)


def test_two_one_channel_boards_share_one_backend(backend: StandInBoard) -> None:
    with Emulator(backend, layout="two", rate_hz=200.0) as emu:
        assert emu.names == ("master", "slave")
        hosts = {name: RawHost(emu.path(name)) for name in emu.names}
        try:
            for name, host in hosts.items():
                host.send(Hello())
                ident = host.wait(is_(Identity)).message
                assert isinstance(ident, Identity) and ident.board_id == f"emu-{name}"
                assert [ch.side for ch in ident.channels] == [Side(name)]
            hosts["slave"].send(Command((Setpoint(DriveMode.CURRENT, 0.7),)))
            hosts["slave"].wait(
                lambda f: isinstance(f.message, Telemetry) and f.message.channels[0].current_a > 0
            )
            assert emu.drive("slave")[Side.SLAVE].value == pytest.approx(0.7)
            assert not emu.drive("master")[Side.MASTER].enabled
        finally:
            for host in hosts.values():
                host.close()


def test_dropped_frames_are_exactly_the_sequence_gaps(emu: Emulator, host: RawHost) -> None:
    emu.set_faults(FaultConfig(drop_p=0.2))
    host.send(Hello())
    _drain_until_sent(host, emu, 300)
    stats = emu.stats("board")
    assert stats.dropped > 10
    assert host.lost == stats.dropped + stats.overflows
    assert host.decoder.stats.errors == 0


def _drain_until_sent(host: RawHost, emu: Emulator, frames: int) -> None:
    """Receive until the board sent `frames` telemetry frames, turn faults off, then receive
    until a frame sent after that arrives (so every gap before it has been seen)."""
    deadline = time.monotonic() + BOUND_S
    while emu.stats("board").telemetry_tx < frames and time.monotonic() < deadline:
        host.pump(0.02)
    emu.set_faults(FaultConfig())
    _see_everything_sent(host, emu)


def _see_everything_sent(host: RawHost, emu: Emulator) -> None:
    """Receive until a telemetry frame built after this call arrives (a Heartbeat first, so a
    board that stopped streaming for a host that did not read starts again)."""
    newest = max(emu.sent_telemetry("board"))
    host.send(Heartbeat(1))
    host.wait(lambda f: isinstance(f.message, Telemetry) and f.seq > newest, BOUND_S)


def test_a_host_that_does_not_read_loses_whole_frames_only(emu: Emulator, host: RawHost) -> None:
    host.send(Hello())
    deadline = time.monotonic() + BOUND_S
    while emu.stats("board").overflows == 0 and time.monotonic() < deadline:
        time.sleep(0.05)  # not reading: the pty fills up
    assert emu.stats("board").overflows > 0
    _see_everything_sent(host, emu)
    stats = emu.stats("board")
    assert host.decoder.stats.errors == 0  # never half a frame on the wire
    assert host.lost == stats.overflows + stats.dropped


def test_corruption_is_caught_and_never_accepted(emu: Emulator, host: RawHost) -> None:
    emu.set_faults(FaultConfig(garbage_p=0.1, bitflip_p=0.1))
    host.send(Hello())
    _drain_until_sent(host, emu, 400)
    stats, sent = emu.stats("board"), emu.sent_telemetry("board")
    assert stats.garbage_bursts > 5 and stats.bitflips > 5
    assert host.decoder.stats.errors >= stats.garbage_bursts  # each burst spoils one chunk
    telemetry = [f for f in host.frames if isinstance(f.message, Telemetry)]
    assert len(telemetry) > 100
    for frame in telemetry:
        assert sent[frame.seq] == frame.message  # what arrived is what the board sent


def test_unplug_replug_moves_the_stable_link(backend: StandInBoard, tmp_path: object) -> None:
    link_dir = str(tmp_path)
    seen: list[tuple[str, str]] = []
    with Emulator(backend, link_dir=link_dir, on_path=lambda n, p: seen.append((n, p))) as emu:
        link = emu.path("board")
        assert link == os.path.join(link_dir, "board")
        first = os.readlink(link)
        host = RawHost(link)
        host.send(Hello())
        host.wait(is_(Identity))
        emu.unplug(0.2)
        with pytest.raises((EOFError, OSError)):  # a hung-up pty, as for a pulled USB adapter
            for _ in range(100):
                host.pump(0.05)
        host.close()
        host2 = RawHost(_wait_for_new_target(link, first))
        host2.send(Hello())
        host2.wait(is_(Identity))
        host2.close()
        assert seen and seen[-1][0] == "board"
        assert emu.stats("board").disconnects == 1


def _wait_for_new_target(link: str, old: str) -> str:
    import time

    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        target = os.readlink(link)
        if target != old or os.path.exists(target):
            return link
        time.sleep(0.02)
    raise AssertionError("the link never moved")


def test_bad_parameters_are_refused(backend: StandInBoard) -> None:
    with pytest.raises(ValueError, match="layout"):
        Emulator(backend, layout="three")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="watchdog"):
        Emulator(backend, watchdog_s=0.001)
    with pytest.raises(ValueError, match="probability"):
        FaultConfig(drop_p=1.5)


# -- with the simulator behind it, and through the command line ------------------------


def test_the_default_backend_is_the_simulator_and_serves_contact_events() -> None:
    from drivers.sim.board import SimBoard

    with Emulator(layout="two", rate_hz=200.0) as emu:
        assert isinstance(emu.backend, SimBoard)
        declared = emu.backend.info.limits[Side.SLAVE]
        host = RawHost(emu.path("slave"))
        try:
            host.send(Hello())
            ident = host.wait(is_(Identity)).message
            assert isinstance(ident, Identity)
            ch = ident.channels[0]
            got = (ch.max_current_a, ch.max_voltage_v, ch.min_temp_c, ch.max_temp_c)
            want = (declared.max_current_a, declared.max_voltage_v)
            want += (declared.min_temp_c, declared.max_temp_c)
            assert got == pytest.approx(want, rel=1e-7)  # the simulator's limits, as float32
            tel = host.wait(is_(Telemetry)).message
            assert isinstance(tel, Telemetry) and not tel.channels[0].contact
            emu.touch("aluminum", 15.0)
            host.wait(lambda f: isinstance(f.message, Telemetry) and f.message.channels[0].contact)
            emu.release()
            host.wait(
                lambda f: isinstance(f.message, Telemetry) and not f.message.channels[0].contact
            )
        finally:
            host.close()


def _start_cli(*args: str) -> tuple[object, dict[str, str]]:
    import subprocess
    import sys

    proc = subprocess.Popen(
        [sys.executable, "-m", "server", "board-emulator", *args],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: dict[str, str] = {}
    expected = 1 if "one" in args else 2
    assert proc.stdout is not None
    while len(lines) < expected:
        line = proc.stdout.readline()
        assert line, proc.stderr.read() if proc.stderr else "emulator exited"
        name, path = line.split()
        lines[name] = path
    return proc, lines


def test_cli_prints_one_line_per_board_and_serves_a_scenario(tmp_path: object) -> None:
    import subprocess
    import time

    from drivers.rig import Rig
    from drivers.serial_board import SerialBoard

    scenario = os.path.join(str(tmp_path), "touch.txt")
    with open(scenario, "w") as fh:
        fh.write("# time event args\n0.0 touch nylon 20   # at once\n")
    proc, lines = _start_cli("--scenario", scenario, "--drop", "0.05", "--duration", "30")
    assert isinstance(proc, subprocess.Popen)
    try:
        assert set(lines) == {"master", "slave"}
        assert all(p.startswith("/dev/pts/") for p in lines.values())
        rig = Rig.from_ports(lines["master"], lines["slave"])
        rig.connect()
        try:
            board = rig.boards["slave"]
            deadline = time.monotonic() + 10
            while not rig.read(time.monotonic())[Side.SLAVE].contact:
                assert time.monotonic() < deadline, "the scripted touch never showed"
                time.sleep(0.01)
            proc.stdin.write("release\n")  # type: ignore[union-attr]
            proc.stdin.flush()  # type: ignore[union-attr]
            while rig.read(time.monotonic())[Side.SLAVE].contact:
                assert time.monotonic() < deadline, "the stdin release never showed"
                time.sleep(0.01)
            assert isinstance(board, SerialBoard)
            assert board.wait_for(lambda: board.stats().lost_frames > 0, 10.0)  # --drop works
        finally:
            rig.close()
        proc.stdin.write("quit\n")  # type: ignore[union-attr]
        proc.stdin.flush()  # type: ignore[union-attr]
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for stream in (proc.stdin, proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("0.5 touch unobtainium 20\n", "touch.txt:1: unknown material"),
        ("# ok\nsoon release\n", "touch.txt:2: expected 'TIME_S EVENT"),
        ("1 fly\n", "unknown event 'fly'"),
        ("1 faults drop=2\n", "probability"),
    ],
)
def test_cli_refuses_a_bad_scenario_before_opening_anything(
    tmp_path: object, content: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from server.cli import main

    scenario = os.path.join(str(tmp_path), "touch.txt")
    with open(scenario, "w") as fh:
        fh.write(content)
    assert main(["board-emulator", "--scenario", scenario, "--no-stdin"]) == 2
    out, err = capsys.readouterr()
    assert message in err and out == ""


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--rate", "5000"], "--rate must be in (0, 2000] Hz"),
        (["--drop", "3"], "--drop must be a probability"),
        (["--watchdog-ms", "0"], "--watchdog-ms must be 10-1000 ms"),
        (["--stall-every", "-1"], "--stall-every must be >= 0 s"),
        (["--duration", "0"], "--duration must be > 0 s"),
    ],
)
def test_cli_names_the_bad_flag(
    flags: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from server.cli import main

    assert main(["board-emulator", "--no-stdin", *flags]) == 2
    out, err = capsys.readouterr()
    assert message in err and out == ""
