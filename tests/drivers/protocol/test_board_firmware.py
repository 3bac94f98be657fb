"""BoardFirmware, the sans-I/O board: byte literals in, frames out, on a fake clock."""

from __future__ import annotations

from drivers.base import ChannelReading, DriveCommand, DriveMode, Fault, Side
from drivers.protocol.board_firmware import BoardFirmware, is_telemetry
from drivers.protocol.codec import Decoder, Frame, encode_frame
from drivers.protocol.messages import (
    BOARD_CHANNEL,
    ChannelInfo,
    Command,
    Config,
    ConfigAck,
    FaultReport,
    HeartbeatAck,
    Hello,
    Identity,
    Nack,
    NackReason,
    Setpoint,
    Telemetry,
)

CHANNELS = (
    ChannelInfo(Side.MASTER, 3.0, 8.0, 5.0, 45.0),
    ChannelInfo(Side.SLAVE, 3.0, 8.0, 5.0, 45.0),
)
# docs/protocol.md section 2, worked example: Heartbeat, token 0x04030201, host seq 2
HEARTBEAT_WIRE = bytes.fromhex("03 11 02 09 01 02 03 04 de cd 75 86 00")
HELLO_WIRE = bytes.fromhex("02 01 01 06 01 ef 88 ff ee 00")  # Hello v1, host seq 0


def board(**kw: object) -> BoardFirmware:
    return BoardFirmware(board_id="fw-test", channels=CHANNELS, **kw)  # type: ignore[arg-type]


def sent(fw: BoardFirmware) -> list[Frame]:
    return Decoder().feed(b"".join(fw.data_to_send()))


def command(seq: int, *values: float, mode: DriveMode = DriveMode.CURRENT) -> bytes:
    return encode_frame(Command(tuple(Setpoint(mode, v) for v in values)), seq)


def reading(side: Side) -> ChannelReading:
    return ChannelReading(side, 0.0, 30.0, 25.0, 0.1, 0.0, 0.0, False)


READINGS = {Side.MASTER: reading(Side.MASTER), Side.SLAVE: reading(Side.SLAVE)}


def test_silent_until_hello_then_identity_and_streaming() -> None:
    fw = board()
    fw.tick(1.0)
    assert not fw.telemetry_slot(1.0) and fw.data_to_send() == []
    fw.receive_data(HELLO_WIRE[:4], 1.0)  # any chunking
    assert fw.data_to_send() == []
    fw.receive_data(HELLO_WIRE[4:], 1.0)
    (frame,) = sent(fw)
    assert isinstance(frame.message, Identity) and frame.seq == 0
    assert frame.message.board_id == "fw-test" and frame.message.channels == CHANNELS
    assert (frame.message.telemetry_rate_hz, frame.message.watchdog_ms) == (1000, 100)
    assert fw.telemetry_slot(1.0)


def test_the_documented_heartbeat_is_echoed_and_does_not_feed_the_watchdog() -> None:
    fw = board()
    fw.receive_data(HEARTBEAT_WIRE, 0.25)
    (frame,) = sent(fw)
    assert frame.message == HeartbeatAck(0x04030201, 250_000)
    assert not fw.armed  # a Heartbeat never arms (nor feeds) the watchdog


def test_every_frame_uses_up_one_sequence_number_whatever_its_type() -> None:
    fw = board()
    fw.receive_data(HELLO_WIRE + HEARTBEAT_WIRE, 0.0)
    assert fw.telemetry_slot(0.0)
    fw.send_telemetry(0.0, READINGS)
    frames = sent(fw)
    assert [f.seq for f in frames] == [0, 1, 2]
    assert [type(f.message) for f in frames] == [Identity, HeartbeatAck, Telemetry]


def test_watchdog_trips_once_after_its_time_and_the_next_command_clears_it() -> None:
    fw = board(watchdog_s=0.1)
    fw.receive_data(command(7, 0.5, -9.0), 0.0)
    assert fw.pop_drive() == {
        Side.MASTER: DriveCommand.current(0.5),
        Side.SLAVE: DriveCommand.current(-3.0),
    }
    fw.tick(0.1)  # exactly the watchdog time: not yet
    assert fw.data_to_send() == [] and fw.pop_drive() is None
    fw.tick(0.1012)
    (frame,) = sent(fw)
    bits = int(Fault.WATCHDOG | Fault.DRIVE_DISABLED)
    assert frame.message == FaultReport(101_200, BOARD_CHANNEL, bits, bits, 101)
    assert fw.pop_drive() == {s: DriveCommand.off() for s in (Side.MASTER, Side.SLAVE)}
    fw.tick(0.5)
    assert fw.data_to_send() == []  # one report per trip
    fw.receive_data(HELLO_WIRE, 0.5)
    fw.data_to_send()
    fw.telemetry_slot(0.5)
    fw.send_telemetry(0.5, READINGS)
    (tel,) = sent(fw)
    assert isinstance(tel.message, Telemetry) and tel.message.cmd_seq == 7
    assert all(ch.faults & bits == bits for ch in tel.message.channels)
    fw.receive_data(command(8, 0.25, 0.0), 0.6)
    assert not fw.tripped and fw.pop_drive() is not None


def test_config_ranges_are_enforced_and_acknowledged() -> None:
    fw = board()
    for rate, wd, ok in [(0, 100, False), (2001, 100, False), (100, 9, False),
                         (100, 1001, False), (2000, 10, True), (1, 1000, True)]:  # fmt: skip
        fw.receive_data(encode_frame(Config(rate, wd), 0), 0.0)
        (frame,) = sent(fw)
        assert isinstance(frame.message, ConfigAck) and frame.message.accepted is ok
        if ok:
            assert (frame.message.telemetry_rate_hz, frame.message.watchdog_ms) == (rate, wd)
    assert (fw.rate_hz, fw.watchdog_s) == (1.0, 1.0)


def test_corrupted_frames_are_dropped_silently_and_valid_wrong_ones_nacked() -> None:
    fw = board()
    bad = bytearray(command(3, 1.0, 1.0))
    bad[-2] ^= 0x01  # a CRC byte
    fw.receive_data(bytes(bad), 0.0)
    assert fw.data_to_send() == [] and fw.decoder.stats.crc_errors == 1 and not fw.armed
    fw.receive_data(command(4, 1.0), 0.0)  # one channel for a two-channel board
    fw.receive_data(encode_frame(HeartbeatAck(1, 2), 5), 0.0)  # a board-to-host type
    nacks = [f.message for f in sent(fw)]
    assert nacks == [
        Nack(0x10, 4, NackReason.WRONG_CHANNEL_COUNT),
        Nack(0x91, 5, NackReason.UNKNOWN_TYPE),
    ]
    assert fw.pop_drive() is None and not fw.armed


def test_telemetry_schedule_keeps_its_rate_and_never_catches_up() -> None:
    fw = board(rate_hz=1000.0)
    fw.receive_data(HELLO_WIRE, 0.0)
    slots = sum(fw.telemetry_slot(i * 0.00025) for i in range(4000))  # 1 s in 0.25 ms ticks
    assert slots == 1000 and fw.stats.late_ticks == 0
    assert fw.telemetry_slot(1.050)  # 50 ms late: a frame or two at once, not 50
    burst = 1 + sum(fw.telemetry_slot(1.050 + i * 0.0001) for i in range(1, 10))
    assert burst <= 3 and fw.stats.late_ticks == 1
    after = sum(fw.telemetry_slot(1.051 + i * 0.00025) for i in range(40))  # the next 10 ms
    assert after == 10


def test_telemetry_frames_are_recognised_on_the_wire() -> None:
    fw = board(keep_sent=4)
    fw.receive_data(HELLO_WIRE, 0.0)
    fw.telemetry_slot(0.0)
    fw.send_telemetry(0.0, READINGS)
    ident, tel = fw.data_to_send()
    assert not is_telemetry(ident) and is_telemetry(tel)
    assert list(fw.sent) == [1]


def test_hello_for_another_version_still_gets_identity() -> None:
    fw = board()
    fw.receive_data(encode_frame(Hello(9), 0), 0.0)
    (frame,) = sent(fw)
    assert isinstance(frame.message, Identity) and frame.message.protocol_version == 1
