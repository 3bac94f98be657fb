"""Frames on the wire: type, sequence number, body and CRC, COBS-stuffed, zero-delimited.

    frame   = COBS(type:u8 | seq:u16 LE | body | crc32:u32 LE) 0x00
    crc32   = CRC-32/ISO-HDLC over type | seq | body

Sans-I/O (websockets' protocol.py is the model): `encode_frame(message, seq)` returns the
bytes to send; a `Decoder` is fed whatever bytes arrived, in any chunking, and returns the
frames completed so far. The decoder never raises on input: every chunk between delimiters
that is not a valid frame is dropped and counted in `Decoder.stats`, and the next delimiter
resynchronizes it. A frame is accepted only when its COBS structure, CRC, type, length and
every enumerated or reserved field check out, so a corrupted frame yields no message rather
than a wrong one (up to the CRC's 2^-32 residual).

Empty chunks (consecutive delimiters) are legal idle fill and are ignored; a sender may
prefix a frame with 0x00 to flush whatever partial frame the receiver holds.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from drivers.protocol import cobs
from drivers.protocol.crc import CRC_SIZE, crc32
from drivers.protocol.messages import MESSAGE_TYPES, Message, MessageError, MsgType

DELIMITER = b"\x00"
HEADER = struct.Struct("<BH")
MIN_FRAME = HEADER.size + CRC_SIZE
MAX_PAYLOAD = 250  # type + seq + body + crc, before stuffing
MAX_ENCODED = cobs.encoded_size(MAX_PAYLOAD)
SEQ_MODULO = 1 << 16


@dataclass(frozen=True, slots=True)
class Frame:
    """A decoded frame: the sender's sequence number and the message."""

    seq: int
    message: Message


@dataclass(slots=True)
class DecoderStats:
    """What a decoder has seen. `resyncs` counts recoveries: a valid frame after bad input."""

    frames: int = 0
    crc_errors: int = 0
    decode_errors: int = 0  # bad COBS, overlong, too short, unknown type, bad body
    resyncs: int = 0
    bytes_rx: int = 0
    bytes_discarded: int = 0
    unknown_types: int = 0  # subset of decode_errors whose type byte is not a MsgType

    @property
    def errors(self) -> int:
        return self.crc_errors + self.decode_errors


def encode_frame(message: Message, seq: int) -> bytes:
    """The wire bytes of one frame, delimiter included. Raises MessageError for a message
    that cannot be represented (e.g. a field out of its integer range)."""
    try:
        payload = HEADER.pack(int(message.TYPE), seq % SEQ_MODULO) + message.pack()
    except (struct.error, OverflowError) as exc:
        raise MessageError(f"{type(message).__name__}: {exc}") from exc
    payload += crc32(payload).to_bytes(CRC_SIZE, "little")
    if len(payload) > MAX_PAYLOAD:
        raise MessageError(f"frame of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    return cobs.encode(payload) + DELIMITER


class Decoder:
    """Incremental frame decoder. Feed bytes with `feed`; never raises on any input."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._overlong = False
        self._in_sync = True
        self.stats = DecoderStats()

    def reset(self) -> None:
        """Forget a partial frame (e.g. after the port was reopened); keeps the counters."""
        self._buf.clear()
        self._overlong = False

    def feed(self, data: bytes) -> list[Frame]:
        """Consume `data`, return the frames it completed, in order."""
        self.stats.bytes_rx += len(data)
        frames: list[Frame] = []
        start = 0
        while True:
            end = data.find(0, start)
            if end < 0:
                self._append(data[start:])
                return frames
            self._append(data[start:end])
            start = end + 1
            if self._overlong:
                self._reject(decode=True)
            elif self._buf:
                frame = self._parse(bytes(self._buf))
                if frame is not None:
                    frames.append(frame)
            self._buf.clear()
            self._overlong = False

    def _append(self, chunk: bytes) -> None:
        if self._overlong:
            self.stats.bytes_discarded += len(chunk)
            return
        self._buf += chunk
        if len(self._buf) > MAX_ENCODED:
            self.stats.bytes_discarded += len(self._buf)
            self._buf.clear()
            self._overlong = True

    def _reject(self, *, decode: bool) -> None:
        if decode:
            self.stats.decode_errors += 1
        else:
            self.stats.crc_errors += 1
        self.stats.bytes_discarded += len(self._buf)
        self._in_sync = False

    def _parse(self, encoded: bytes) -> Frame | None:
        try:
            payload = cobs.decode(encoded)
        except cobs.CobsError:
            self._reject(decode=True)
            return None
        if len(payload) < MIN_FRAME:
            self._reject(decode=True)
            return None
        body_end = len(payload) - CRC_SIZE
        if crc32(payload[:body_end]) != int.from_bytes(payload[body_end:], "little"):
            self._reject(decode=False)
            return None
        type_code, seq = HEADER.unpack_from(payload)
        cls = MESSAGE_TYPES.get(MsgType(type_code)) if type_code in _TYPE_CODES else None
        if cls is None:
            self.stats.unknown_types += 1
            self._reject(decode=True)
            return None
        try:
            message = cls.unpack(payload[HEADER.size : body_end])
        except MessageError:
            self._reject(decode=True)
            return None
        self.stats.frames += 1
        if not self._in_sync:
            self.stats.resyncs += 1
            self._in_sync = True
        return Frame(seq, message)


_TYPE_CODES = frozenset(int(t) for t in MsgType)


def seq_gap(previous: int, current: int) -> int:
    """Frames lost between two received sequence numbers (mod 2^16); 0 when consecutive."""
    return (current - previous - 1) % SEQ_MODULO
