"""Frame check: CRC-32 (ISO-HDLC / IEEE 802.3 / zlib), the "stronger than CRC-16" option.

Parameters (Rocksoft model, as catalogued in Greg Cook's "Catalogue of parametrised CRC
algorithms", entry CRC-32/ISO-HDLC): width 32, poly 0x04C11DB7, init 0xFFFFFFFF, refin and
refout true, xorout 0xFFFFFFFF, check 0xCBF43926 (the CRC of b"123456789").

Why 32 bits: on frames of the sizes used here (< 100 bytes) this polynomial detects every
error of up to 5 flipped bits and every burst of up to 32 bits (Koopman, "32-bit cyclic
redundancy codes for Internet applications", DSN 2002), and accepts a random corruption with
probability 2^-32 instead of CRC-16's 2^-16 — at 2,000 frames/s a CRC-16 link with a noisy
cable would accept a bad frame every ~30 s of corruption; CRC-32 every ~25 days.
`zlib.crc32` runs in C; firmware can use a 1 KiB table or the MCU's CRC unit.
"""

from __future__ import annotations

import zlib

CRC_SIZE = 4
CHECK_VALUE = 0xCBF43926


def crc32(data: bytes) -> int:
    """CRC-32/ISO-HDLC of `data` as an unsigned 32-bit integer."""
    return zlib.crc32(data) & 0xFFFFFFFF
