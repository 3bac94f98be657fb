"""Consistent Overhead Byte Stuffing (COBS): frames that contain no zero byte.

Cheshire & Baker, "Consistent Overhead Byte Stuffing", IEEE/ACM Trans. Networking 7(2), 1999.
The encoder replaces every zero with a *code byte* giving the distance to the next zero, so
the wire can use 0x00 as an unambiguous frame delimiter: a receiver that lost a byte, or saw
garbage, resynchronizes at the next 0x00. Overhead is one byte per 254 payload bytes
(plus one), so a frame of n <= 254 bytes costs exactly n + 1 bytes before the delimiter.

Pure functions, no state; `decode` raises `CobsError` (never anything else) on bad input.
"""

from __future__ import annotations


class CobsError(ValueError):
    """A byte string that no COBS encoder could have produced."""


def encoded_size(n_bytes: int) -> int:
    """Worst-case (and, for n <= 254, exact) encoded size of an n-byte payload, no delimiter."""
    return n_bytes + n_bytes // 254 + 1


def encode(data: bytes) -> bytes:
    """COBS-encode `data`; the result contains no zero byte (the caller appends 0x00).

    Matches the reference encoder byte for byte, including its one special case: a payload
    that ends with a full 254-byte block gets no trailing 0x01 code.
    """
    out = bytearray()
    block = bytearray()
    after_full_block = False
    for byte in data:
        after_full_block = False
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
                after_full_block = True
    if not after_full_block:
        out.append(len(block) + 1)
        out += block
    return bytes(out)


def decode(data: bytes) -> bytes:
    """Invert `encode`. `data` excludes the delimiter. Raises CobsError when malformed."""
    out = bytearray()
    i = 0
    n = len(data)
    if n == 0:
        raise CobsError("empty COBS frame")
    while i < n:
        code = data[i]
        if code == 0:
            raise CobsError(f"zero byte inside a COBS frame at offset {i}")
        end = i + code
        if end > n:
            raise CobsError(
                f"COBS block at offset {i} runs past the end ({code - 1} > {n - i - 1})"
            )
        block = data[i + 1 : end]
        if 0 in block:
            raise CobsError("zero byte inside a COBS block")
        out += block
        i = end
        if code != 255 and i < n:
            out.append(0)
    return bytes(out)
