"""Checks of the board's answers to what the host sends: Heartbeat round trips (and the
single sequence counter they reveal), Config ranges, Nacks, and its robustness to garbage,
truncated, overlong and corrupted frames (none may be acted upon; the next delimiter must
resynchronize it)."""

from __future__ import annotations

import math
import random
import struct

from drivers.base import DriveMode
from drivers.boardcheck.checks_stream import rate
from drivers.boardcheck.session import BOUND_S, Session, median, p99, raw_frame
from drivers.protocol.codec import SEQ_MODULO, encode_frame
from drivers.protocol.messages import (
    Command,
    Config,
    ConfigAck,
    FaultReport,
    Heartbeat,
    HeartbeatAck,
    MsgType,
    Nack,
    NackReason,
    Setpoint,
    Telemetry,
)

HEARTBEATS = 20


def heartbeats(s: Session) -> None:
    """4.3 (answered, token echoed, round trip) and 2.2 (the ack's seq lies between the
    telemetry frames around it: one counter for every type)."""
    v, v22 = s.verdicts["4.3"], s.verdicts["2.2"]
    s.probe.clear()
    rtts, missing, outside = [], 0, 0
    for _ in range(HEARTBEATS):
        _seq, ack, sent_s = s.heartbeat()
        if ack is None:
            missing += 1
            continue
        rtts.append((ack.host_s - sent_s) * 1000.0)
        s.probe.wait(lambda a: isinstance(a.message, Telemetry), 0.1)  # one after the ack
    log = s.probe.log
    for i, a in enumerate(log):
        if not isinstance(a.message, HeartbeatAck):
            continue
        before = [b.seq for b in log[:i] if isinstance(b.message, Telemetry)]
        after = [b.seq for b in log[i + 1 :] if isinstance(b.message, Telemetry)]
        if before and after:
            lo, hi = (a.seq - before[-1]) % SEQ_MODULO, (after[0] - a.seq) % SEQ_MODULO
            if not (0 < lo < 1000 and 0 < hi < 1000):
                outside += 1
    v.figures.update(sent=HEARTBEATS, answered=len(rtts), rtt_p50_ms=round(median(rtts), 2),
                     rtt_p99_ms=round(p99(rtts), 2))  # fmt: skip
    if missing:
        v.fail(f"{missing} of {HEARTBEATS} Heartbeats got no HeartbeatAck within {BOUND_S} s")
    if outside:
        v22.fail(f"{outside} HeartbeatAcks carry a seq outside the telemetry's around them "
                 "(a separate counter per type?)")  # fmt: skip


def config(s: Session) -> None:
    """4.4: out-of-range Configs refused (settings unchanged); an in-range one applied and
    the rate it sets measured (5.3); the declared settings restored."""
    assert s.identity is not None
    v = s.verdicts["4.4"]
    base = (s.identity.telemetry_rate_hz, s.identity.watchdog_ms)
    rate0, wd0 = base
    bad = [(0, wd0), (2001, wd0), (rate0, 9), (rate0, 1001), (rate0, 0), (65535, 65535)]
    accepted_bad = []
    for r, w in bad:
        ack = ask_config(s, r, w)
        if ack is None:
            v.fail(f"no ConfigAck for Config({r} Hz, {w} ms)")
        elif ack.accepted or (ack.telemetry_rate_hz, ack.watchdog_ms) != base:
            accepted_bad.append(f"{r} Hz/{w} ms")
    if accepted_bad:
        v.fail(f"out-of-range Config accepted or applied: {', '.join(accepted_bad)}")
    ack = ask_config(s, 250, 200)
    if ack is None:
        v.fail("no ConfigAck for Config(250 Hz, 200 ms)")
    elif not ack.accepted:
        v.detail = "ok; the board narrowed the range: 250 Hz / 200 ms refused"
    else:
        if (ack.telemetry_rate_hz, ack.watchdog_ms) != (250, 200):
            v.fail(f"ConfigAck reports {ack.telemetry_rate_hz} Hz/{ack.watchdog_ms} ms in force")
        s.probe.listen(0.05)  # let the new period begin
        s.probe.clear()
        rate(s, s.probe.listen(1.0), 250.0, "after Config(250 Hz)")
    back = ask_config(s, *base)
    if back is None or not back.accepted:
        v.fail(f"the declared settings {rate0} Hz/{wd0} ms were refused when restored")
    v.figures["refused"] = len(bad) - len(accepted_bad)


def ask_config(s: Session, rate_hz: int, watchdog_ms: int) -> ConfigAck | None:
    s.probe.send(Config(rate_hz, watchdog_ms))
    got = s.probe.wait(lambda a: isinstance(a.message, ConfigAck), BOUND_S)
    return got.message if got is not None and isinstance(got.message, ConfigAck) else None


def garbage(s: Session) -> None:
    """2.4, 2.5, 2.6, before any Command: nothing malformed may be answered or applied, and
    a valid frame right after it must be (the resynchronization)."""
    rng = random.Random(16)
    noise = bytes(rng.randrange(1, 256) for _ in range(200))
    v24, v25, v26 = s.verdicts["2.4"], s.verdicts["2.5"], s.verdicts["2.6"]
    cmd0 = s.last_cmd_seq()

    def answered_after(prefix: bytes, verdict: str, what: str) -> None:
        s.probe.write(prefix)
        _seq, ack, _ = s.heartbeat()
        if ack is None:
            s.verdicts[verdict].fail(f"no HeartbeatAck right after {what}")

    answered_after(noise + b"\x00", "2.5", "200 bytes of garbage and a delimiter")
    answered_after(bytes(rng.randrange(1, 256) for _ in range(600)) + b"\x00", "2.5",
                   "an overlong chunk of 600 bytes")  # fmt: skip
    answered_after(b"\x00\x00\x00\x00", "2.5", "idle fill (00 00 00 00)")
    half = encode_frame(Heartbeat(0xDEAD0001), 0)[:6]
    answered_after(half + b"\x00", "2.4", "a truncated frame ended by a delimiter")
    answered_after(half + b"\x00", "2.6", "a partial frame flushed by a lone 0x00")

    token = 0xBAD0C0DE
    probes = {
        "a Heartbeat with a wrong CRC": raw_frame(
            MsgType.HEARTBEAT, 900, struct.pack("<I", token), good_crc=False
        ),
        "a Heartbeat with a 3-byte body": raw_frame(MsgType.HEARTBEAT, 901, b"\x01\x02\x03"),
        "a frame of unknown type 0x55": raw_frame(0x55, 902, struct.pack("<I", token)),
    }
    for what, wire in probes.items():
        s.probe.write(wire)
        hit = s.probe.wait(
            lambda a: isinstance(a.message, HeartbeatAck) and a.message.token == token, 0.2
        )
        if hit is not None:
            v24.fail(f"{what} was answered")
    crc_nack = [
        a for a in s.probe.log if isinstance(a.message, Nack) and a.message.rejected_seq == 900
    ]
    if crc_nack:
        v24.fail("a frame with a wrong CRC was Nacked (it must be dropped silently)")

    n = s.channels
    value = struct.pack("<Bf", int(DriveMode.CURRENT), 0.01)
    bad_cmds = {
        "a Command with a wrong CRC": raw_frame(MsgType.COMMAND, 910, value * n, good_crc=False),
        "a Command with a NaN value": raw_frame(
            MsgType.COMMAND, 911, struct.pack("<Bf", int(DriveMode.CURRENT), math.nan) * n
        ),
        "a Command with drive mode 7": raw_frame(MsgType.COMMAND, 912, (b"\x07" + value[1:]) * n),
    }
    for wire in bad_cmds.values():
        s.probe.write(wire)
    s.probe.listen(0.2)
    applied = [t.cmd_seq for _, t in s.probe.telemetry() if t.cmd_seq in (910, 911, 912)]
    if applied:
        bad = {910: "wrong CRC", 911: "NaN value", 912: "drive mode 7"}[applied[0]]
        clause = "2.4" if applied[0] != 911 else "4.2"
        s.verdicts[clause].fail(f"a Command with a {bad} was applied (cmd_seq {applied[0]})")
    if cmd0 is not None and s.last_cmd_seq() not in (cmd0, None):
        v24.fail(f"cmd_seq moved from {cmd0} to {s.last_cmd_seq()} without a valid Command")
    v24.figures["malformed_frames_sent"] = 4 + len(probes) + len(bad_cmds)
    v25.figures["resyncs_checked"] = 3
    v26.figures["flushes_checked"] = 1


def nacks(s: Session) -> None:
    """4.8 and 4.2: a board-to-host type is Nacked (reason 1, with its seq); a Command with
    the wrong channel count is Nacked (reason 5) and not applied."""
    v48, v42 = s.verdicts["4.8"], s.verdicts["4.2"]
    seq = s.probe.send(HeartbeatAck(7, 7))
    got = s.probe.wait(lambda a: isinstance(a.message, Nack), BOUND_S)
    if got is None or not isinstance(got.message, Nack):
        v48.fail("a HeartbeatAck sent to the board got no Nack")
    elif (got.message.rejected_type, got.message.rejected_seq) != (MsgType.HEARTBEAT_ACK, seq):
        v48.fail(f"Nack names type {got.message.rejected_type:#04x} seq "
                 f"{got.message.rejected_seq}, expected 0x91 seq {seq}")  # fmt: skip
    elif got.message.reason is not NackReason.UNKNOWN_TYPE:
        v48.fail(f"Nack reason {int(got.message.reason)}, expected 1 (unknown type)")
    wrong = 2 if s.channels == 1 else 1
    before = s.last_cmd_seq()
    seq = s.probe.send(Command(tuple(Setpoint(DriveMode.CURRENT, 0.01) for _ in range(wrong))))
    got = s.probe.wait(lambda a: isinstance(a.message, Nack), BOUND_S)
    if got is None or not isinstance(got.message, Nack):
        v42.fail(f"a Command for {wrong} channels (the board has {s.channels}) got no Nack")
    elif (
        got.message.reason is not NackReason.WRONG_CHANNEL_COUNT or got.message.rejected_seq != seq
    ):
        v42.fail(f"wrong-count Command Nacked with reason {int(got.message.reason)}, "
                 f"seq {got.message.rejected_seq} (expected 5, {seq})")  # fmt: skip
    s.probe.listen(0.1)
    if s.last_cmd_seq() == seq:
        v42.fail("the wrong-count Command was applied (cmd_seq)")
    if before is not None and s.last_cmd_seq() not in (before, None):
        v42.fail("cmd_seq moved after a refused Command")
    reports = [a for a in s.probe.log if isinstance(a.message, FaultReport)]
    if reports and not s.commanded:
        s.verdicts["5.4"].fail("a FaultReport came before any valid Command (armed too early?)")
