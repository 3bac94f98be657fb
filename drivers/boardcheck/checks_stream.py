"""Checks of what the board sends by itself: power-up silence, the handshake, its Identity,
the telemetry stream (layout, fault bits, rate and jitter on the board's own clock), and,
at the end, the framing and the sequence numbers of every frame it sent."""

from __future__ import annotations

import statistics
import time
from itertools import pairwise

from drivers.base import Fault
from drivers.boardcheck.probe import Arrival
from drivers.boardcheck.session import Session, median, p99
from drivers.protocol.codec import SEQ_MODULO
from drivers.protocol.messages import (
    FaultReport,
    Identity,
    Telemetry,
)

HANDSHAKE_S = 1.0  # docs/protocol.md 5.2: the host's default timeout
RESERVED_FAULTS = 0xFF80  # bit 7 (LINK, the host's) and bits 8-15
MIN_SINGLE_STEPS = 5  # of the ~1 s window: a board at another rate has none
RATE_TOLERANCE = 0.05  # median telemetry period within 5 % of 1/rate, on the board's clock


def power_up_and_handshake(s: Session) -> bool:
    """5.1, 5.2, 4.6. Returns whether an Identity came (else nothing else can be checked)."""
    v51, v52 = s.verdicts["5.1"], s.verdicts["5.2"]
    early = s.probe.listen(0.3)
    if any(isinstance(a.message, Telemetry) for a in early):
        v51.skip(
            "the board was already streaming (an earlier session left it so): power-cycle "
            "it, then run board-check first, to check its power-up silence"
        )
    t0 = time.monotonic()
    ident = s.probe.hello(3.0)
    took_s = time.monotonic() - t0
    if ident is None:
        v52.fail(f"no Identity within 3 s of Hello (sent every 100 ms); {decoder_note(s)}")
        return False
    v52.figures["identity_after_ms"] = round(took_s * 1000, 1)
    if took_s > HANDSHAKE_S:
        v52.fail(f"Identity came {took_s:.2f} s after the first Hello (> {HANDSHAKE_S} s)")
    s.identity = ident
    identity_check(s, ident)
    return True


def decoder_note(s: Session) -> str:
    d = s.probe.decoder.stats
    if d.crc_errors:
        s.verdicts["2.3"].fail(f"{d.crc_errors} frames failed their CRC-32, {d.frames} passed")
    if d.decode_errors:
        s.verdicts["2.1"].fail(f"{d.decode_errors} chunks were not valid frames (COBS, length, "
                               "type or body)")  # fmt: skip
    return f"{d.bytes_rx} bytes received, {d.frames} valid frames, {d.crc_errors} CRC errors"


def identity_check(s: Session, ident: Identity) -> None:
    v = s.verdicts["4.6"]
    v.figures.update(
        board_id=ident.board_id,
        firmware=ident.firmware,
        channels=[ch.side.value for ch in ident.channels],
        rate_hz=ident.telemetry_rate_hz,
        watchdog_ms=ident.watchdog_ms,
    )
    if ident.protocol_version != 1:
        v.fail(f"protocol version {ident.protocol_version}, this checker speaks 1")
    if not ident.board_id:
        v.fail("empty board id")
    if not 1 <= ident.telemetry_rate_hz <= 2000 or not 10 <= ident.watchdog_ms <= 1000:
        v.fail(f"settings out of range: {ident.telemetry_rate_hz} Hz, {ident.watchdog_ms} ms")
    for ch in ident.channels:
        if not (ch.max_current_a > 0 and ch.max_voltage_v > 0 and ch.min_temp_c < ch.max_temp_c):
            v.fail(f"implausible limits on the {ch.side.value} channel: {ch}")


def streaming(s: Session) -> None:
    """4.1, 3.1, 3.3 (before any Command: DRIVE_DISABLED), 5.3 at the declared rate."""
    assert s.identity is not None
    s.probe.clear()
    arrivals = s.probe.listen(1.0)
    tel = [(a.seq, a.message) for a in arrivals if isinstance(a.message, Telemetry)]
    if not tel:
        s.verdicts["4.1"].fail("no Telemetry within 1 s of the Identity")
        return
    s.verdicts["4.1"].figures["telemetry_frames_1s"] = len(tel)
    layout_and_bits(s, [m for _, m in tel], drive_off=not s.commanded)
    rate(s, arrivals, s.identity.telemetry_rate_hz, "at the declared rate")
    # Hello while streaming must still be answered with Identity
    again = s.probe.hello(1.0)
    if again is None:
        s.verdicts["4.1"].fail("a Hello sent while streaming got no Identity")
    elif again.board_id != s.identity.board_id:
        s.verdicts["4.1"].fail(f"the board id changed: {s.identity.board_id} -> {again.board_id}")


def layout_and_bits(s: Session, tel: list[Telemetry], *, drive_off: bool) -> None:
    n = s.channels
    wrong = sum(len(m.channels) != n for m in tel)
    if wrong:
        s.verdicts["3.1"].fail(f"{wrong} of {len(tel)} Telemetry frames do not list {n} channels")
    v = s.verdicts["3.3"]
    reserved = [ch.faults for m in tel for ch in m.channels if ch.faults & RESERVED_FAULTS]
    if reserved:
        v.fail(f"reserved fault bits set ({reserved[0]:#06x}, {len(reserved)} channel records)")
    if drive_off:
        on = sum(not ch.faults & Fault.DRIVE_DISABLED for m in tel for ch in m.channels)
        if on:
            s.verdicts["5.1"].fail(f"DRIVE_DISABLED clear in {on} records before any Command")


def rate(s: Session, arrivals: list[Arrival], rate_hz: float, label: str) -> None:
    """5.3 on the board's own clock. Frames are stamped at their period's start, so the
    board-time step between frames of consecutive seq numbers is a whole number of periods:
    one when the board keeps up, more when it skipped periods (a starved process, a full
    TX buffer). Judged: every step within 5 % (+20 us) of a whole number >= 1 of periods,
    and at least MIN_SINGLE_STEPS steps of exactly one period (so a board streaming at another
    rate fails; a board, or an emulator process on a loaded host, that skips periods does
    not). A loaded host loses frames in between, never shifts the board's timestamps."""
    v = s.verdicts["5.3"]
    period_us = 1e6 / rate_hz
    tol_us = RATE_TOLERANCE * period_us + 20.0
    seqs = [(a.seq, a.message) for a in arrivals if isinstance(a.message, Telemetry)]
    steps = []
    for (q1, m1), (q2, m2) in pairwise(seqs):
        if (q2 - q1) % SEQ_MODULO == 1:
            steps.append(float((m2.board_time_us - m1.board_time_us) & 0xFFFFFFFF))
    offs = [abs(x - max(1, round(x / period_us)) * period_us) for x in steps]
    skipping = sum(round(x / period_us) > 1 for x in steps)
    span_us = (seqs[-1][1].board_time_us - seqs[0][1].board_time_us) & 0xFFFFFFFF if seqs else 0
    v.figures[f"{rate_hz:g}Hz"] = {
        "frames": len(seqs),
        "consecutive_pairs": len(steps),
        "steps_of_one_period": sum(abs(x - period_us) <= tol_us for x in steps),
        "step_p10_us": round(p10(steps), 1),
        "step_median_us": round(median(steps), 1),
        "off_grid_p50_us": round(median(offs), 1),
        "off_grid_p99_us": round(p99(offs), 1),
        "steps_skipping_periods": skipping,
        "frames_per_board_s": round(len(seqs) / (span_us * 1e-6), 1) if span_us else None,
    }
    if len(steps) < 5:
        v.fail(f"{label}: only {len(steps)} pairs of consecutive Telemetry frames in 1 s")
        return
    single = sum(abs(x - period_us) <= tol_us for x in steps)
    if single < MIN_SINGLE_STEPS:
        v.fail(
            f"{label}: {single} of {len(steps)} steps between consecutive frames are one "
            f"period ({period_us:.0f} us at {rate_hz:g} Hz); the board clock's steps are "
            f"{p10(steps):.0f} us (10th percentile), {median(steps):.0f} us (median)"
        )
    off_grid = sum(o > tol_us for o in offs)
    if off_grid:
        v.fail(f"{label}: {off_grid} of {len(steps)} steps are not a whole number of periods "
               f"(worst {max(offs):.0f} us off)")  # fmt: skip


def p10(values: list[float]) -> float:
    if len(values) < 2:
        return values[0] if values else float("nan")
    return statistics.quantiles(values, n=10, method="inclusive")[0]


def framing_and_sequence(s: Session, segments: list[list[Arrival]]) -> None:
    """2.1, 2.3 from the decoder's counts over the session; 2.2 over every frame received:
    each seq one more than the last (a skipped telemetry frame may use one up unseen, so
    a forward jump counts as skipped, never as an error; a repeat or a step back fails)."""
    d = s.probe.decoder.stats
    s.verdicts["2.1"].figures.update(frames=d.frames, bad_chunks=d.decode_errors)
    s.verdicts["2.3"].figures.update(frames=d.frames, crc_errors=d.crc_errors)
    decoder_note(s)
    v = s.verdicts["2.2"]
    skipped = repeats = backwards = 0
    for seg in segments:
        for a, b in pairwise(seg):
            step = (b.seq - a.seq) % SEQ_MODULO
            if step == 0:
                repeats += 1
            elif step > SEQ_MODULO // 2:
                backwards += 1
            else:
                skipped += step - 1
    v.figures.update(frames=sum(map(len, segments)), skipped=skipped, repeats=repeats,
                     backwards=backwards)  # fmt: skip
    if repeats or backwards:
        v.fail(f"{repeats} repeated and {backwards} backward sequence numbers "
               f"over {sum(map(len, segments))} frames")  # fmt: skip


def fault_reports(arrivals: list[Arrival]) -> list[tuple[Arrival, FaultReport]]:
    return [(a, a.message) for a in arrivals if isinstance(a.message, FaultReport)]
