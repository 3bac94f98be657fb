"""What the board emulator injects and counts: fault settings, per-board counters, and the
byte-stream wrapper that injects them (`FaultInjector`).

`FaultConfig` says which faults a virtual board injects (probabilities per frame, or periods in
seconds); `PortStats` counts what it did and injected, so a test can check that the host
counted every fault. Pure data; see drivers/emulator.py for where each is applied.
"""

from __future__ import annotations

import random
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class FaultConfig:
    """Faults to inject on one port. Probabilities are per frame (or per received chunk)."""

    garbage_p: float = 0.0  # random burst of 1-16 bytes before a telemetry frame
    bitflip_p: float = 0.0  # one bit of a telemetry frame flipped on the wire
    drop_p: float = 0.0  # telemetry frame not sent (its sequence number is used up)
    rx_bitflip_p: float = 0.0  # one bit flipped in a chunk the host sent
    stall_every_s: float = 0.0  # 0: never; else the link freezes both ways every so often
    stall_s: float = 0.3
    disconnect_every_s: float = 0.0  # 0: never; else unplug every so often
    disconnect_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("garbage_p", "bitflip_p", "drop_p", "rx_bitflip_p"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {p}")
        for name in ("stall_every_s", "stall_s", "disconnect_every_s", "disconnect_s"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0 s")


@dataclass(slots=True)
class PortStats:
    """What one virtual board did and injected, since the emulator started."""

    frames_tx: int = 0
    telemetry_tx: int = 0
    frames_rx: int = 0
    commands_rx: int = 0
    rx_errors: int = 0  # host frames that failed CRC/decoding
    nacks: int = 0
    garbage_bursts: int = 0
    bitflips: int = 0
    dropped: int = 0
    rx_bitflips: int = 0
    overflows: int = 0  # telemetry not written because the host was not reading
    stalls: int = 0
    disconnects: int = 0
    watchdog_trips: int = 0
    late_ticks: int = 0


def flip_bit(data: bytes, rng: random.Random) -> bytes:
    """`data` with one uniformly chosen bit inverted."""
    flipped = bytearray(data)
    bit = rng.randrange(len(flipped) * 8)
    flipped[bit // 8] ^= 1 << (bit % 8)
    return bytes(flipped)


class FaultInjector:
    """Fault injection as a wrapper of the byte stream, between the firmware and the pty.

    `incoming(data)` may flip one bit of a chunk the host sent; `outgoing(frame)` may drop a
    telemetry frame, flip one of its bits or put a garbage burst before it (control frames
    pass untouched, so a test can tell the host's counting from a lost answer). Everything
    injected is counted in `stats`. The firmware never knows: its sequence numbers are used up
    whether or not the frame reaches the wire, as on a noisy cable.
    """

    def __init__(self, rng: random.Random, stats: PortStats) -> None:
        self.rng = rng
        self.stats = stats
        self.config = FaultConfig()

    def incoming(self, data: bytes) -> bytes:
        p = self.config.rx_bitflip_p
        if data and p and self.rng.random() < p:
            self.stats.rx_bitflips += 1
            return flip_bit(data, self.rng)
        return data

    def outgoing(self, frame: bytes) -> bytes | None:
        """One encoded telemetry frame as it reaches the wire, or None when dropped."""
        f, rng = self.config, self.rng
        if f.drop_p and rng.random() < f.drop_p:
            self.stats.dropped += 1
            return None
        if f.bitflip_p and rng.random() < f.bitflip_p:
            frame = flip_bit(frame, rng)
            self.stats.bitflips += 1
        if f.garbage_p and rng.random() < f.garbage_p:
            burst = bytes([rng.randrange(1, 256)]) + rng.randbytes(rng.randrange(16))
            frame = burst + frame
            self.stats.garbage_bursts += 1
        return frame
