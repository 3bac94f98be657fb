"""Checks that drive the channels: a Command's acknowledgement (cmd_seq), clipping to the
declared limits, the watchdog (drive-off time on the board's clock, one FaultReport, not fed
by Heartbeats), its clearing by the next Command, and a reconnect.

Safety: the drive is at most the board's declared maximum current, for at most ~0.1 s, and
otherwise a tenth of it until the watchdog turns it off; the operator is told to keep
fingers and objects off the modules.
"""

from __future__ import annotations

import time

from drivers.base import DriveMode, Fault
from drivers.boardcheck.probe import Arrival
from drivers.boardcheck.session import BOUND_S, Session
from drivers.protocol.messages import BOARD_CHANNEL, FaultReport, Sensor, Telemetry

TRIP_BITS = int(Fault.WATCHDOG | Fault.DRIVE_DISABLED)
CLIP_FACTOR = 1.5  # ask for 1.5x the declared maximum current
CLIP_TOLERANCE = 0.10  # the measured current may exceed the limit by 10 % (+50 mA): sensor error
WATCHDOG_SLACK_MS = 50.0  # beyond the watchdog time, plus one telemetry period


def commands(s: Session) -> None:
    """4.5 (cmd_seq) and 3.2 (clipping)."""
    assert s.identity is not None
    n, ident = s.channels, s.identity
    seq = s.command(DriveMode.OFF, [0.0] * n)
    if s.acked(seq) is None:
        s.verdicts["4.5"].fail(f"no Telemetry reported cmd_seq {seq} within {BOUND_S} s")
        return
    limits = [ch.max_current_a for ch in ident.channels]
    s.probe.clear()
    deadline = time.monotonic() + 0.1
    while time.monotonic() < deadline:  # feed the watchdog with the over-limit setpoint
        seq = s.command(DriveMode.CURRENT, [CLIP_FACTOR * lim for lim in limits])
        s.probe.listen(0.02)
    s.acked(seq, BOUND_S)
    seq = s.command(DriveMode.OFF, [0.0] * n)
    s.acked(seq, BOUND_S)
    if not ident.sensors >> Sensor.CURRENT & 1:
        s.verdicts["3.2"].skip("the board declares no current sensor")
        return
    over = []
    for _, tel in s.probe.telemetry():
        for ch, lim in zip(tel.channels, limits, strict=False):
            if abs(ch.current_a) > lim * (1 + CLIP_TOLERANCE) + 0.05:
                over.append(ch.current_a)
    s.verdicts["3.2"].figures["max_current_a"] = limits
    if over:
        s.verdicts["3.2"].fail(f"{CLIP_FACTOR}x the limit asked: {len(over)} records above "
                               f"the limit, up to {max(over, key=abs):.3f} A")  # fmt: skip


def watchdog(s: Session) -> None:
    """5.4, 4.7, 5.5 (no Heartbeats while waiting), then 4.3 (Heartbeats every 20 ms must
    not keep the drive on)."""
    tripped = watchdog_trial(s, "5.4", heartbeats=False)
    if tripped:
        watchdog_trial(s, "4.3", heartbeats=True)


#: Tries of the Heartbeat trial (4.3) whose Heartbeats could not be kept regular (this host
#: starved for longer than the watchdog between two of them: then a trip proves nothing).
HEARTBEAT_TRIES = 3


def watchdog_trial(s: Session, clause: str, *, heartbeats: bool) -> bool:
    assert s.identity is not None
    wd_ms = s.identity.watchdog_ms
    period_us = s.period_us
    v = s.verdicts[clause]
    limits = [ch.max_current_a for ch in s.identity.channels]
    for attempt in range(HEARTBEAT_TRIES if heartbeats else 1):
        s.probe.clear()
        seq = s.command(DriveMode.CURRENT, [0.1 * lim for lim in limits])
        t_start = last_hb = time.monotonic()
        max_gap_s = 0.0
        report: Arrival | None = None
        bound_s = wd_ms / 1000.0 + 2.0
        while report is None and time.monotonic() - t_start < bound_s:
            if heartbeats:
                now = time.monotonic()
                max_gap_s, last_hb = max(max_gap_s, now - last_hb), now
                s.heartbeat(0.02)
            s.probe.listen(0.02)
            report = next((a for a in s.probe.log if isinstance(a.message, FaultReport)), None)
        if not heartbeats or report is None or max_gap_s < 0.5 * wd_ms / 1000.0:
            break
        v.figures["irregular_heartbeat_tries"] = attempt + 1  # the trip proves nothing: again
        off(s)
    else:
        v.skip(f"this host could not send Heartbeats regularly ({1000 * max_gap_s:.0f} ms "
               f"between two, watchdog {wd_ms} ms) in {HEARTBEAT_TRIES} tries")  # fmt: skip
        return False
    tel = [(a, a.message) for a in s.probe.log if isinstance(a.message, Telemetry)]
    acks = [t.board_time_us for _, t in tel if t.cmd_seq == seq]
    pre = [t.board_time_us for _, t in tel if t.cmd_seq != seq]
    if report is None:
        still_on = sum(1 for _, t in tel if t.cmd_seq == seq
                       and not any(ch.faults & Fault.WATCHDOG for ch in t.channels))  # fmt: skip
        what = "while Heartbeats were sent every 20 ms" if heartbeats else "after the last Command"
        v.fail(f"no FaultReport within {bound_s:.1f} s {what} (watchdog {wd_ms} ms); "
               f"{still_on} Telemetry frames still show the drive on")  # fmt: skip
        off(s)
        return False
    fr = report.message
    assert isinstance(fr, FaultReport)
    if heartbeats:
        off(s)
        return True
    figures = v.figures
    figures["detail_ms"] = fr.detail
    if (fr.channel, fr.raised, fr.active & TRIP_BITS) != (BOARD_CHANNEL, TRIP_BITS, TRIP_BITS):
        v.fail(f"FaultReport channel {fr.channel:#04x}, raised {fr.raised:#06x}, active "
               f"{fr.active:#06x}; expected 0xff, 0x0021, 0x0021")  # fmt: skip
    if acks:
        # the Command took effect between the last frame before its ack and the ack itself
        applied_lo = max((t for t in pre if _before(t, acks[0])), default=acks[0] - period_us)
        delay_hi = ((fr.board_time_us - int(applied_lo)) & 0xFFFFFFFF) / 1000.0
        delay_lo = ((fr.board_time_us - acks[0]) & 0xFFFFFFFF) / 1000.0
        figures.update(drive_off_ms_min=round(delay_lo, 2), drive_off_ms_max=round(delay_hi, 2))
        if delay_hi < wd_ms:
            v.fail(f"tripped {delay_hi:.1f} ms after the Command, before the {wd_ms} ms")
        on_late = [
            ((t.board_time_us - acks[0]) & 0xFFFFFFFF) / 1000.0
            for _, t in tel
            if t.cmd_seq == seq and not any(ch.faults & Fault.WATCHDOG for ch in t.channels)
        ]
        limit_ms = wd_ms + WATCHDOG_SLACK_MS + period_us / 1000.0
        if on_late and max(on_late) > limit_ms:
            v.fail(f"Telemetry showed the drive on {max(on_late):.1f} ms after the Command "
                   f"(watchdog {wd_ms} ms, allowed {limit_ms:.0f} ms)")  # fmt: skip
    if fr.detail < wd_ms:
        v.fail(f"FaultReport says {fr.detail} ms since the last Command (< {wd_ms} ms)")
    after = s.probe.listen(0.3)
    more = [a for a in after if isinstance(a.message, FaultReport)]
    if more:
        s.verdicts["4.7"].fail(f"{len(more)} more FaultReports after one watchdog trip")
    bits = [
        ch.faults for a in after if isinstance(a.message, Telemetry) for ch in a.message.channels
    ]
    if not bits or any(b & TRIP_BITS != TRIP_BITS for b in bits):
        v.fail("Telemetry after the trip does not show WATCHDOG | DRIVE_DISABLED on every channel")
    s.verdicts["4.7"].figures["watchdog_reports"] = 1 + len(more)
    clear(s)
    return True


def _before(t_us: int, ref_us: int) -> bool:
    return 0 < ((ref_us - t_us) & 0xFFFFFFFF) < 1 << 31


def clear(s: Session) -> None:
    """5.5: the next valid Command clears WATCHDOG."""
    seq = s.command(DriveMode.OFF, [0.0] * s.channels)
    ack = s.acked(seq)
    if ack is None:
        s.verdicts["5.5"].fail("no Telemetry acknowledged the Command after the trip")
        return
    tel = ack.message
    assert isinstance(tel, Telemetry)
    if any(ch.faults & Fault.WATCHDOG for ch in tel.channels):
        s.verdicts["5.5"].fail("WATCHDOG still set after the next valid Command")


def off(s: Session) -> None:
    seq = s.command(DriveMode.OFF, [0.0] * s.channels)
    s.acked(seq, 0.5)


def reconnect(s: Session) -> list[Arrival]:
    """5.6: close the port, reopen it, handshake again: the same board id, streaming."""
    assert s.identity is not None
    v = s.verdicts["5.6"]
    s.probe.close()
    time.sleep(0.2)
    s.probe.open()
    t0 = time.monotonic()
    ident = s.probe.hello(2.0)
    if ident is None:
        v.fail("no Identity after reopening the port")
        return []
    v.figures["identity_after_ms"] = round((time.monotonic() - t0) * 1000.0, 1)
    if ident.board_id != s.identity.board_id:
        v.fail(f"another board id after the reconnect: {ident.board_id}")
    s.probe.clear()
    if s.probe.wait(lambda a: isinstance(a.message, Telemetry), BOUND_S) is None:
        v.fail("no Telemetry after the reconnect")
    return s.probe.log
