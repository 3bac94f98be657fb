"""HostLink, the sans-I/O host: its handshake, heartbeats, gaps and staleness on a fake clock."""

from __future__ import annotations

import math

from drivers.base import DriveMode, Fault, Side
from drivers.protocol.codec import Decoder, Frame, encode_frame
from drivers.protocol.host_link import HostLink, LinkSettings
from drivers.protocol.messages import (
    ChannelInfo,
    Command,
    Config,
    Heartbeat,
    HeartbeatAck,
    Hello,
    Identity,
    Setpoint,
    Telemetry,
    TelemetryChannel,
)

HELLO_WIRE = bytes.fromhex("00 02 01 01 06 01 ef 88 ff ee 00")  # flush + Hello v1, seq 0
CHANNELS = (ChannelInfo(Side.MASTER, 3.0, 8.0, 5.0, 45.0),)


def identity(board_id: str = "b1", channels: tuple[ChannelInfo, ...] = CHANNELS) -> Identity:
    return Identity(1, board_id, "fw 1", False, 0x3F, 1000, 100, channels)


def telemetry(time_us: int, face_c: float = 30.0, cmd_seq: int = 0) -> Telemetry:
    return Telemetry(time_us, cmd_seq, (TelemetryChannel(face_c, 25.0, 0.1, 0.0, 0.0, 0, True),))


def sent(link: HostLink) -> list[Frame]:
    return Decoder().feed(b"".join(link.data_to_send()))


def up_link(**kw: object) -> HostLink:
    link = HostLink(LinkSettings(**kw))  # type: ignore[arg-type]
    link.start(0.0)
    link.receive_data(encode_frame(identity(), 100), 0.01)
    link.data_to_send()
    return link


def test_start_sends_flush_and_hello_then_retries_every_100_ms_until_timeout() -> None:
    link = HostLink()
    link.start(10.0)
    assert link.data_to_send() == [HELLO_WIRE]
    link.tick(10.05)
    assert link.data_to_send() == []
    link.tick(10.11)
    (again,) = link.data_to_send()
    assert again[0] == 0 and isinstance(Decoder().feed(again)[0].message, Hello)
    assert not link.timed_out
    link.tick(11.01)
    assert link.timed_out and not link.up


def test_identity_brings_the_link_up_and_config_follows_when_asked() -> None:
    link = HostLink(LinkSettings(telemetry_rate_hz=500))
    link.start(0.0)
    link.data_to_send()
    link.receive_data(encode_frame(identity(), 40), 0.02)
    assert link.up and link.info is not None and link.info.sides == (Side.MASTER,)
    (cfg,) = sent(link)
    assert cfg.message == Config(500, 100) and cfg.seq == 1


def test_readings_fresh_then_stale_and_sequence_gaps_counted() -> None:
    link = up_link(stale_after_s=0.05)
    before = link.readings(0.02)[Side.MASTER]
    assert before.stale and before.faults & Fault.LINK and math.isnan(before.face_temp_c)
    link.receive_data(encode_frame(telemetry(1000), 101), 0.03)
    link.receive_data(encode_frame(telemetry(2000, 31.5), 104), 0.04)  # 102, 103 lost
    r = link.readings(0.05)[Side.MASTER]
    assert not r.stale and r.face_temp_c == 31.5 and r.seq == 104 and r.contact
    assert link.stats(0.05).lost_frames == 2
    stale = link.readings(0.0901)[Side.MASTER]
    assert stale.stale and stale.faults & Fault.LINK and stale.face_temp_c == 31.5
    link.port_closed()
    assert link.readings(0.05)[Side.MASTER].stale  # link down: stale however recent


def test_board_clock_wrap_is_unwrapped() -> None:
    link = up_link()
    link.receive_data(encode_frame(telemetry(0xFFFF_FF00), 101), 0.02)
    link.receive_data(encode_frame(telemetry(0x0000_0100), 102), 0.021)
    r = link.readings(0.021)[Side.MASTER]
    assert r.board_time_s == (1 << 32) * 1e-6 + 256e-6


def test_heartbeats_are_periodic_and_their_round_trip_measured() -> None:
    link = up_link(heartbeat_period_s=0.1)
    link.tick(0.05)
    (hb,) = sent(link)
    assert hb.message == Heartbeat(1)
    link.tick(0.1)
    assert link.data_to_send() == []
    link.receive_data(encode_frame(HeartbeatAck(1, 5), 101), 0.0525)
    s = link.stats(0.06)
    assert math.isclose(s.rtt_p50_s, 0.0025) and s.extra["heartbeat_acks"] == 1
    link.tick(0.151)
    assert isinstance(sent(link)[0].message, Heartbeat)


def test_command_to_acknowledging_telemetry_latency() -> None:
    link = up_link()
    link.send_command((Setpoint(DriveMode.CURRENT, 0.5),), 1.0)
    (cmd,) = sent(link)
    assert cmd.message == Command((Setpoint(DriveMode.CURRENT, 0.5),))
    link.receive_data(encode_frame(telemetry(5, cmd_seq=cmd.seq), 101), 1.0015)
    assert math.isclose(link.stats(1.1).extra["cmd_ack_p50_s"], 0.0015)


def test_another_board_on_reconnect_is_refused_the_same_one_accepted() -> None:
    link = up_link()
    link.port_closed()
    link.start(1.0)
    link.receive_data(encode_frame(identity("b2"), 7), 1.01)
    assert not link.up and link.extra["identity_mismatches"] == 1
    link.receive_data(encode_frame(identity("b1"), 8), 1.02)
    assert link.up and link.stats(1.02).reconnects == 1


def test_a_first_board_with_the_wrong_sides_is_refused() -> None:
    link = HostLink(LinkSettings(expected_sides=(Side.SLAVE,)))
    link.start(0.0)
    link.receive_data(encode_frame(identity(), 0), 0.01)
    assert link.refused and not link.up
