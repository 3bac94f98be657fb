"""A bare-bones host for the emulator tests: a raw pty client using only the codec, so the
emulator is checked as firmware would be, independently of SerialBoard."""

from __future__ import annotations

import os
import select
import time
import tty
from collections.abc import Callable

from drivers.protocol.codec import Decoder, Frame, encode_frame, seq_gap
from drivers.protocol.messages import Message


class RawHost:
    def __init__(self, path: str) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.fd)
        self.decoder = Decoder()
        self.seq = 0
        self.frames: list[Frame] = []
        self.last_seq: int | None = None
        self.lost = 0

    def send(self, msg: Message) -> int:
        seq = self.seq
        os.write(self.fd, encode_frame(msg, seq))
        self.seq = (self.seq + 1) & 0xFFFF
        return seq

    def pump(self, timeout_s: float) -> list[Frame]:
        ready, _, _ = select.select([self.fd], [], [], timeout_s)
        if not ready:
            return []
        data = os.read(self.fd, 65536)
        if not data:  # readable but empty: the other end hung up (what an unplug looks like)
            raise EOFError("pty hung up")
        new = self.decoder.feed(data)
        for frame in new:
            if self.last_seq is not None:
                self.lost += seq_gap(self.last_seq, frame.seq)
            self.last_seq = frame.seq
        self.frames += new
        return new

    def wait(self, predicate: Callable[[Frame], bool], timeout_s: float = 20.0) -> Frame:
        """First frame (new or already received) satisfying `predicate`; bounded wait."""
        for frame in self.frames:
            if predicate(frame):
                self.frames.remove(frame)
                return frame
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for frame in self.pump(0.05):
                if predicate(frame):
                    self.frames.remove(frame)
                    return frame
        raise AssertionError("no matching frame within the bound")

    def drain(self, duration_s: float) -> None:
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            self.pump(0.02)

    def close(self) -> None:
        os.close(self.fd)
