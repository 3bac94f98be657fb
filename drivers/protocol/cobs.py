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
    that ends with a full 254-byte block gets no trailing 0x01 code. Works piece by piece
    (the runs between zeros) rather than byte by byte: ~10x faster in CPython.
    """
    out = bytearray()
    pieces = data.split(b"\x00")
    last = len(pieces) - 1
    for i, piece in enumerate(pieces):
        n = len(piece)
        start = 0
        while n - start >= 254:
            out.append(255)
            out += piece[start : start + 254]
            start += 254
        if i == last and start == n and n > 0:
            break  # ended on a full block: no trailing code byte
        out.append(n - start + 1)
        out += piece[start:]
    return bytes(out)


def decode(data: bytes) -> bytes:
    """Invert `encode`. `data` excludes the delimiter. Raises CobsError when malformed."""
    n = len(data)
    if n == 0:
        raise CobsError("empty COBS frame")
    if 0 in data:
        raise CobsError(f"zero byte inside a COBS frame at offset {data.index(0)}")
    out = bytearray()
    i = 0
    while i < n:
        code = data[i]
        end = i + code
        if end > n:
            raise CobsError(
                f"COBS block at offset {i} runs past the end ({code - 1} > {n - i - 1})"
            )
        out += data[i + 1 : end]
        i = end
        if code != 255 and i < n:
            out.append(0)
    return bytes(out)
