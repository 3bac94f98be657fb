"""COBS and CRC against published reference vectors, not against their own output."""

from __future__ import annotations

import contextlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.protocol import cobs
from drivers.protocol.crc import CHECK_VALUE, crc32

# The examples table of the COBS article on Wikipedia (Cheshire & Baker's algorithm).
RUN = bytes(range(1, 255))  # 01 02 ... FE, 254 bytes
COBS_VECTORS = [
    (b"\x00", b"\x01\x01"),
    (b"\x00\x00", b"\x01\x01\x01"),
    (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
    (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
    (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    (RUN, b"\xff" + RUN),
    (b"\x00" + RUN, b"\x01\xff" + RUN),
    (RUN + b"\xff", b"\xff" + RUN + b"\x02\xff"),
    (bytes(range(2, 256)) + b"\x00", b"\xff" + bytes(range(2, 256)) + b"\x01\x01"),
    (bytes(range(3, 256)) + b"\x00\x01", b"\xfe" + bytes(range(3, 256)) + b"\x02\x01"),
]


@pytest.mark.parametrize(("raw", "encoded"), COBS_VECTORS)
def test_cobs_reference_vectors(raw: bytes, encoded: bytes) -> None:
    assert cobs.encode(raw) == encoded
    assert cobs.decode(encoded) == raw


@settings(deadline=None)  # a shared machine: no per-example time limit
@given(st.binary(max_size=700))
def test_cobs_roundtrip_and_no_zero(raw: bytes) -> None:
    encoded = cobs.encode(raw)
    assert 0 not in encoded
    assert len(encoded) <= cobs.encoded_size(len(raw))
    assert cobs.decode(encoded) == raw


@settings(deadline=None)  # a shared machine: no per-example time limit
@given(st.binary(max_size=300))
def test_cobs_decode_rejects_only_with_cobs_error(junk: bytes) -> None:
    with contextlib.suppress(cobs.CobsError):
        cobs.decode(junk)


@pytest.mark.parametrize("bad", [b"", b"\x00", b"\x05\x11", b"\x02\x00"])
def test_cobs_malformed(bad: bytes) -> None:
    with pytest.raises(cobs.CobsError):
        cobs.decode(bad)


def _crc32_bitwise(data: bytes) -> int:
    """CRC-32/ISO-HDLC written out from its Rocksoft parameters (reflected poly 0xEDB88320)."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


def test_crc_check_value() -> None:
    assert CHECK_VALUE == 0xCBF43926
    assert crc32(b"123456789") == CHECK_VALUE


@settings(deadline=None)  # a shared machine: no per-example time limit
@given(st.binary(max_size=200))
def test_crc_matches_bitwise_definition(data: bytes) -> None:
    assert crc32(data) == _crc32_bitwise(data)
