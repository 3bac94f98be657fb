"""The frame codec: round trips, and arbitrary byte streams never raise nor yield a wrong frame."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.base import DriveMode
from drivers.protocol import cobs
from drivers.protocol.codec import MAX_ENCODED, Decoder, Frame, encode_frame, seq_gap
from drivers.protocol.messages import (
    MESSAGE_TYPES,
    Command,
    Heartbeat,
    MessageError,
    Setpoint,
    Telemetry,
    TelemetryChannel,
)
from tests.drivers.protocol.strategies import messages, u16
from tests.drivers.protocol.test_cobs_crc import _crc32_bitwise

frames_st = st.lists(st.tuples(messages, u16), min_size=1, max_size=6)
# (no per-example deadline anywhere here: this machine is shared and its speed varies 10x)


def _stream(items: list[tuple[object, int]]) -> tuple[bytes, list[Frame]]:
    wire = b"".join(encode_frame(m, seq) for m, seq in items)  # type: ignore[arg-type]
    return wire, [Frame(seq, m) for m, seq in items]  # type: ignore[arg-type]


@settings(deadline=None)  # a shared machine: no per-example time limit
@given(messages, u16)
def test_roundtrip_every_message(message: object, seq: int) -> None:
    wire = encode_frame(message, seq)  # type: ignore[arg-type]
    assert wire.endswith(b"\x00") and 0 not in wire[:-1]
    assert len(wire) <= MAX_ENCODED + 1
    decoder = Decoder()
    assert decoder.feed(wire) == [Frame(seq, message)]  # type: ignore[arg-type]
    assert decoder.stats.errors == 0 and decoder.stats.frames == 1


@settings(max_examples=50, deadline=None)
@given(frames_st, st.lists(st.integers(1, 40), max_size=30))
def test_any_chunking_gives_the_same_frames(items: list, cuts: list[int]) -> None:
    wire, expected = _stream(items)
    decoder = Decoder()
    got: list[Frame] = []
    pos = 0
    for cut in cuts:
        got += decoder.feed(wire[pos : pos + cut])
        pos += cut
    got += decoder.feed(wire[pos:])
    assert got == expected
    assert decoder.stats.errors == 0


def _is_subsequence(got: list[Frame], expected: list[Frame]) -> bool:
    it = iter(expected)
    return all(any(g == e for e in it) for g in got)


@settings(max_examples=100, deadline=None)
@given(frames_st, st.lists(st.integers(0, 10_000), min_size=1, max_size=8))
def test_bit_flips_never_yield_a_wrong_frame(items: list, flips: list[int]) -> None:
    wire, expected = _stream(items)
    corrupted = bytearray(wire)
    for bit in flips:
        bit %= len(corrupted) * 8
        corrupted[bit // 8] ^= 1 << (bit % 8)
    decoder = Decoder()
    got = decoder.feed(bytes(corrupted)) + decoder.feed(b"\x00")  # flush a merged tail
    assert _is_subsequence(got, expected)
    if len(got) < len(expected):
        assert decoder.stats.errors >= 1


@settings(max_examples=50, deadline=None)
@given(frames_st, st.data())
def test_truncation_loses_only_the_cut_frame(items: list, data: st.DataObject) -> None:
    wire, expected = _stream(items)
    cut = data.draw(st.integers(0, len(wire) - 1))
    decoder = Decoder()
    got = decoder.feed(wire[:cut])
    complete = wire[:cut].count(0)
    assert got == expected[:complete]
    # The same decoder then hears a good stream: the partial frame merges with its first
    # frame (one counted error) unless the cut fell on a delimiter.
    after = decoder.feed(wire)
    partial = cut > 0 and wire[cut - 1] != 0
    assert after == (expected[1:] if partial else expected)
    assert decoder.stats.errors == (1 if partial else 0)


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=1_000), messages, u16)
def test_random_bytes_never_raise_and_a_good_frame_follows(
    junk: bytes, message: object, seq: int
) -> None:
    decoder = Decoder()
    for frame in decoder.feed(junk):
        assert type(frame.message) in MESSAGE_TYPES.values()
        encode_frame(frame.message, frame.seq)  # whatever was accepted is a valid message
    errors_before = decoder.stats.errors
    got = decoder.feed(b"\x00" + encode_frame(message, seq))  # type: ignore[arg-type]
    assert got == [Frame(seq, message)]  # type: ignore[arg-type]
    tail = junk[junk.rfind(0) + 1 :] if junk else b""
    assert decoder.stats.errors == errors_before + (1 if tail else 0)


def test_byte_literal_heartbeat_frame() -> None:
    """The worked example of docs/protocol.md, assembled by hand."""
    payload = bytes([0x11, 0x02, 0x00, 0x01, 0x02, 0x03, 0x04])
    payload += _crc32_bitwise(payload).to_bytes(4, "little")
    assert 0 not in payload[3:]  # so the COBS layout below is the whole story
    expected = bytes([0x03, 0x11, 0x02, 0x09]) + payload[3:] + b"\x00"
    assert encode_frame(Heartbeat(0x04030201), seq=2) == expected
    assert expected.hex(" ") == "03 11 02 09 01 02 03 04 de cd 75 86 00"


def _raw_frame(type_code: int, seq: int, body: bytes) -> bytes:
    payload = bytes([type_code]) + seq.to_bytes(2, "little") + body
    payload += _crc32_bitwise(payload).to_bytes(4, "little")
    return cobs.encode(payload) + b"\x00"


@pytest.mark.parametrize(
    ("type_code", "body"),
    [
        (0x7F, b""),  # unknown type
        (0x11, b"\x01\x02\x03"),  # heartbeat body one byte short
        (0x10, struct.pack("<Bf", 7, 0.0)),  # unknown drive mode
        (0x10, struct.pack("<Bf", 1, math.nan)),  # NaN current setpoint
        (0x10, struct.pack("<Bf", 1, 0.1) * 3),  # three channels
        (0x80, struct.pack("<IH", 0, 0) + struct.pack("<fffffHB", 0, 0, 0, 0, 0, 0, 2)),
    ],
)
def test_valid_crc_but_bad_body_is_a_decode_error(type_code: int, body: bytes) -> None:
    decoder = Decoder()
    assert decoder.feed(_raw_frame(type_code, 5, body)) == []
    assert decoder.stats.decode_errors == 1 and decoder.stats.crc_errors == 0


def test_single_bit_flip_before_stuffing_is_a_crc_error() -> None:
    payload = bytearray(b"\x11\x02\x00\xaa\xbb\xcc\xdd")
    payload += _crc32_bitwise(bytes(payload)).to_bytes(4, "little")
    payload[4] ^= 0x10
    decoder = Decoder()
    assert decoder.feed(cobs.encode(bytes(payload)) + b"\x00") == []
    assert decoder.stats.crc_errors == 1


def test_overlong_garbage_then_resync() -> None:
    decoder = Decoder()
    good = encode_frame(Heartbeat(7), 3)
    assert decoder.feed(b"\x55" * (3 * MAX_ENCODED)) == []
    assert decoder.feed(b"\x00" + good) == [Frame(3, Heartbeat(7))]
    assert decoder.stats.decode_errors == 1
    assert decoder.stats.resyncs == 1
    assert decoder.stats.bytes_discarded >= 3 * MAX_ENCODED


def test_telemetry_carries_nan_from_a_broken_sensor() -> None:
    ch = TelemetryChannel(math.nan, 30.0, 0.5, 0.25, 1.0, 8, True)
    frames = Decoder().feed(encode_frame(Telemetry(10, 2, (ch,)), 9))
    assert len(frames) == 1
    assert isinstance(frames[0].message, Telemetry)
    decoded = frames[0].message.channels[0]
    assert math.isnan(decoded.face_temp_c) and decoded.plate_temp_c == 30.0


def test_unrepresentable_messages_raise_message_error() -> None:
    with pytest.raises(MessageError):
        encode_frame(Command((Setpoint(DriveMode.CURRENT, math.inf),)), 0)
    with pytest.raises(MessageError):
        encode_frame(Heartbeat(1 << 32), 0)
    with pytest.raises(MessageError):
        encode_frame(Command(()), 0)
    with pytest.raises(MessageError):  # beyond float32's range
        encode_frame(Command((Setpoint(DriveMode.CURRENT, 1e39),)), 0)


@pytest.mark.parametrize(
    ("prev", "cur", "gap"), [(0, 1, 0), (0, 3, 2), (65535, 0, 0), (65534, 1, 2)]
)
def test_seq_gap_wraps(prev: int, cur: int, gap: int) -> None:
    assert seq_gap(prev, cur) == gap


def test_frame_sizes_of_the_byte_budget() -> None:
    """docs/protocol.md's budget, from the layout by hand: 3 header + body + 4 CRC, +1 COBS
    code byte (payload < 254), +1 delimiter. Telemetry body 6 + 23 per channel."""
    ch = TelemetryChannel(1.0, 2.0, 3.0, 4.0, 5.0, 6, True)
    sp = Setpoint(DriveMode.CURRENT, 1.0)
    assert len(encode_frame(Telemetry(1, 2, (ch, ch)), 0)) == 3 + 6 + 2 * 23 + 4 + 2 == 61
    assert len(encode_frame(Telemetry(1, 2, (ch,)), 0)) == 3 + 6 + 23 + 4 + 2 == 38
    assert len(encode_frame(Command((sp, sp)), 0)) == 3 + 2 * 5 + 4 + 2 == 19
    assert len(encode_frame(Command((sp,)), 0)) == 3 + 5 + 4 + 2 == 14
    assert len(encode_frame(Heartbeat(1), 0)) == 13
