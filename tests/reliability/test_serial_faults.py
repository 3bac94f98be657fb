"""Serial faults between the board and the real server: counted, survived, safe, recovered.

    Emulator (SimBoard behind a pty, in this process)  <->  PtyRelay  <->  teletherm serve

The emulator injects its own faults (garbage bursts, bit flips and dropped telemetry frames:
`FaultConfig`, the `teletherm board-emulator` flags); the relay (tests/reliability/relay.py)
corrupts, drops and delays bytes both ways, cuts the link (mute) and unplugs and replugs the
port behind a stable symlink. Checked on the real server process:

- under corruption the loop keeps its rate and the link's error counters move (faults counted);
- a dead link: the board's drive is off within its watchdog time (the firmware-side watchdog;
  the host cannot reach it any more) and the server's supervisor leaves the normal state;
- the link comes back by itself when the bytes flow again, and after an unplug/replug.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.reliability.relay import PtyRelay
from tests.support.server import ServerProcess, free_port

pytestmark = pytest.mark.process  # the real `teletherm serve` (or CLI) subprocess is the point

RATE_HZ = 500.0
WATCHDOG_S = 0.1  # the emulator's default (drivers/emulator.py DEFAULT_WATCHDOG_MS)


def _wait(predicate: Callable[[], bool], timeout_s: float) -> float | None:
    """Seconds until `predicate()` held, or None at the timeout."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if predicate():
            return time.monotonic() - t0
        time.sleep(0.005)
    return None


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[tuple[Any, PtyRelay, ServerProcess]]:
    from drivers.emulator import Emulator
    from drivers.sim.board import SimBoard

    emu = Emulator(backend=SimBoard(), layout="one")
    emu.start()
    thread = emu._thread
    if thread is not None and thread.native_id is not None:
        # A board is a real-time device; on this shared machine its thread would starve.
        with contextlib.suppress(PermissionError, OSError):
            os.sched_setscheduler(thread.native_id, os.SCHED_FIFO, os.sched_param(40))
    relay = PtyRelay(emu.path("board"), tmp_path / "ttyBOARD", seed=3)
    server = ServerProcess(
        data_dir=tmp_path / "data",
        port=free_port(),
        args=("--master-port", relay.path),
        env={"TELETHERM_RATE": str(RATE_HZ), "TELETHERM_COUPLING": "flux-temperature"},
    )
    try:
        server.start()
        yield emu, relay, server
    finally:
        server.stop()
        server.kill()
        relay.close()
        emu.stop()


def _kept(before: dict[str, Any], after: dict[str, Any]) -> float:
    """The share of the loop's deadlines between two health reports that it ticked on time."""
    ticks = int(after["loop"]["ticks"]) - int(before["loop"]["ticks"])
    missed = int(after["loop"]["missed_deadlines"]) - int(before["loop"]["missed_deadlines"])
    return ticks / max(1, ticks + missed)


def _link(server: ServerProcess) -> dict[str, Any]:
    (link,) = server.health()["links"].values()
    return dict(link)


def _errors(link: dict[str, Any]) -> int:
    return sum(int(link.get(k, 0)) for k in ("crc_errors", "decode_errors", "lost_frames"))


def _drive_off(emu: Any) -> bool:
    from drivers.base import DriveMode, Side

    cmds = emu.backend.commands
    return all(cmds[s].mode is DriveMode.OFF for s in (Side.MASTER, Side.SLAVE))


def _driving(server: ServerProcess, emu: Any, timeout_s: float = 60.0) -> bool:
    """Until the coupling drives the board; resets a trip as an operator would."""
    end = time.monotonic() + timeout_s
    with server.client() as api:
        while time.monotonic() < end:
            if server.health()["safety"]["state"] != "ok":
                api.post("/api/control/reset")
            elif _wait(lambda: not _drive_off(emu), 0.5) is not None:
                return True
            time.sleep(0.2)
    return False


def test_serial_faults_counted_safe_and_recovered(rig) -> None:
    from drivers.emulator import FaultConfig

    emu, relay, server = rig
    assert server.health()["mode"] == "hardware"
    assert _driving(server, emu), "the coupling never drove the board"

    # 0. The loop's own rate on this machine right now, without faults (a loaded CI machine
    # starves a SCHED_OTHER loop: the faults must not slow it further, whatever the load).
    # Judged on the loop's own numbers: the share of its deadlines it kept (ticked on time).
    hb = server.wait_loop_time(0.5)  # the loop's own stats, not the zeros before its first
    h0, l0 = server.wait_loop_time(2.0), _link(server)
    baseline_kept = _kept(hb, h0)

    # 1. Corruption both ways (relay) and the emulator's own injected faults, for 4 s.
    emu.set_faults(FaultConfig(garbage_p=0.01, bitflip_p=0.01, drop_p=0.01))
    relay.set_faults(corrupt_p=2e-4, drop_p=2e-4, delay_s=0.002)
    h1, l1 = server.wait_loop_time(4.0), _link(server)
    relay.set_faults()
    emu.set_faults(FaultConfig())
    ticks = int(h1["loop"]["ticks"]) - int(h0["loop"]["ticks"])
    injected = emu.stats("board")
    counted = _errors(l1) - _errors(l0)
    kept = _kept(h0, h1)
    print(
        f"serial faults: {kept:.1%} of deadlines kept at {RATE_HZ:g} Hz (before: "
        f"{baseline_kept:.1%}, {h1['loop']['policy']}); emulator injected "
        f"{injected.garbage_bursts} garbage, {injected.bitflips} flips, {injected.dropped} "
        f"drops; relay {relay.stats.corrupted} corrupted, {relay.stats.dropped} dropped; "
        f"server counted {counted} (crc+decode+lost) and {l1['resyncs'] - l0['resyncs']} resyncs"
    )
    # Faults must cost the loop nothing: it keeps within 25 % of the share of deadlines it kept
    # without faults just before (the same load), and never under a third (a blocked read would
    # stall it).
    assert ticks > 0
    assert kept >= 0.75 * baseline_kept, (
        f"the loop lost its rate under link faults: kept {kept:.1%} against {baseline_kept:.1%}"
    )
    assert kept >= 1 / 3, f"the loop nearly stopped under link faults: kept {kept:.1%}"
    assert injected.bitflips + injected.dropped + relay.stats.corrupted > 0
    assert counted > 0, "faults went uncounted"
    assert l1["frames_rx"] > l0["frames_rx"], "no frame got through"

    # 2. Dead link (the cable cut, the port still open): the board's watchdog switches it off.
    assert _driving(server, emu), "not driving again after the corruption phase"
    relay.mute()
    off_after_s = _wait(lambda: _drive_off(emu), 5.0)
    assert off_after_s is not None, "the drive stayed on with a dead link"
    print(
        f"dead link: drive off after {off_after_s * 1e3:.0f} ms (watchdog {WATCHDOG_S * 1e3:.0f})"
    )
    # Budget: the watchdog time plus the emulator's tick and this poll (generous on 2 cores).
    assert off_after_s <= WATCHDOG_S + 0.4, off_after_s
    tripped = _wait(lambda: server.health()["safety"]["state"] != "ok", 5.0)
    assert tripped is not None, "the server did not notice the dead link"

    # 3. The bytes flow again: the link recovers by itself.
    rx_before = _link(server)["frames_rx"]
    relay.mute(False)
    back = _wait(lambda: _link(server)["frames_rx"] > rx_before + 50, 10.0)
    assert back is not None, "the link did not recover after the dead spell"

    # 4. Unplug (the port disappears) and replug behind the same path.
    assert _driving(server, emu), "not driving again after the dead spell"
    reconnects_before = int(_link(server)["reconnects"])
    relay.unplug()
    assert _wait(lambda: _drive_off(emu), 5.0) is not None, "the drive stayed on when unplugged"
    gone = _wait(lambda: not _link(server)["connected"], 10.0)
    assert gone is not None, "the server did not notice the unplug"
    time.sleep(0.5)
    relay.replug()
    recovered = _wait(
        lambda: _link(server)["connected"] and int(_link(server)["reconnects"]) > reconnects_before,
        15.0,
    )
    assert recovered is not None, f"the link did not come back after replug: {_link(server)}"
    print(f"replug: link back after {recovered:.2f} s")
    assert _driving(server, emu), "not driving after the replug"
