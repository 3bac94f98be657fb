"""Virtual materials on a real display (issue 15 item 3): the "hybrid" station, end to end.

    teletherm board-emulator (its `master` pty: a one-channel master board)
        <->  teletherm serve --master-port PTY      (no slave port)

The server finds a master-only board on its one port and runs the slave as the simulator's
robot finger (drivers/sim/slave_board.py) touching virtual objects, driven by the console's touch
control (`/api/sim/touch`) and by the experiment runner's virtual stimuli. Checked on the real
processes: health says `hybrid`; a virtual aluminum touch shows `contact` and the robot finger's
flux in the telemetry while the coupling drives the real board's display (its own reported
current); the e-stop drives that board off; a virtual-effusivity 2AFC session completes, each
trial's samples in and out of contact.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import os
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from typing import Any

import numpy as np
import pandas as pd
import pytest

from tests.server.api.wsclient import Telemetry, collect, url
from tests.support.server import REPO, TOKEN, ServerProcess
from tests.support.wait import wait_until

pytestmark = pytest.mark.process  # the real `teletherm serve` and `board-emulator` subprocesses

RATE_HZ = 200.0
PROTOCOL = {
    "name": "hybrid 2AFC on effusivity",
    "kind": "constant_stimuli",
    "timing": {"stimulus_window_s": 0.3, "iti_s": 0.0, "interval_gap_s": 0.1},
    "prompt": {"question": "Which felt colder?"},
    "parameter": "effusivity",
    "template": {"type": "virtual", "material": "glass", "temp_c": 24.0},
    "reference": {"type": "virtual", "effusivity": 1000.0, "temp_c": 24.0},
    "correct_if": "higher",
    "levels": [300.0, 20000.0],
    "repetitions": 1,
}


def _emulator() -> tuple[subprocess.Popen[str], dict[str, str]]:
    """`teletherm board-emulator` (two one-channel boards; only `master` is used), its watchdog
    at 1 s so that a starved test machine does not trip it behind the test's back."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "server", "board-emulator", "--no-stdin", "--watchdog-ms", "1000"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
    )
    lines: dict[str, str] = {}
    assert proc.stdout is not None
    while len(lines) < 2:
        line = proc.stdout.readline()
        assert line, proc.stderr.read() if proc.stderr else "the emulator exited"
        name, path = line.split()
        lines[name] = path
    # A board is a real-time device: on the shared 2-core machine the emulator's threads would
    # otherwise starve and its telemetry go stale (the supervisor rightly trips on that).
    for task in os.listdir(f"/proc/{proc.pid}/task"):
        with contextlib.suppress(PermissionError, OSError):
            os.sched_setscheduler(int(task), os.SCHED_FIFO, os.sched_param(40))
    return proc, lines


@pytest.fixture(scope="module")
def station(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    emu, ports = _emulator()
    server = ServerProcess(
        tmp_path_factory.mktemp("hybrid"),
        args=("--master-port", ports["master"]),
        env={"TELETHERM_RATE": str(RATE_HZ), "TELETHERM_COUPLING": "temperature-temperature"},
    )
    try:
        server.start()
        yield server
    finally:
        server.stop()
        server.kill()
        emu.terminate()
        try:
            emu.wait(timeout=10)
        except subprocess.TimeoutExpired:
            emu.kill()


def _safe_ok(server: ServerProcess) -> None:
    """Until the supervisor is in its normal state. On this loaded machine it may trip on a late
    telemetry frame (stale): that is its job; reset it, as an operator would."""

    def ok() -> bool:
        if server.get("/api/health")["safety"]["state"] == "ok":
            return True
        server.request("POST", "/api/control/reset")  # 409 while the cause is still active
        return False

    wait_until(ok, timeout_s=90, interval_s=0.3, what="the supervisor back to ok")


def _telemetry(server: ServerProcess, seconds: float, stop: Any = None) -> Telemetry:
    return asyncio.run(collect(url(server.ws, history=0, rate=RATE_HZ), seconds, stop))


def _until(server: ServerProcess, seen: Any, what: str, timeout_s: float = 120.0) -> Telemetry:
    """Telemetry until `seen(telemetry)`; a trip on the way (a late frame: the drive is off
    then) is reset, as an operator would, and the telemetry read again."""
    deadline = time.monotonic() + timeout_s
    tel = Telemetry()
    while time.monotonic() < deadline:
        _safe_ok(server)
        tel = _telemetry(server, 5.0, seen)
        if seen(tel):
            return tel
    tail = {k: tel.column(k)[-5:].tolist() for k in ("contact", "phi_slave_w", "i_master_a")}
    raise AssertionError(f"never saw {what}: last {tail}")


def _raw_get(server: ServerProcess, path: str) -> bytes:
    req = urllib.request.Request(server.base + path)
    req.add_header("Authorization", f"Bearer {TOKEN}")
    with urllib.request.urlopen(req, timeout=30) as resp:
        return bytes(resp.read())


def test_health_says_hybrid_with_the_real_master_and_the_virtual_slave(
    station: ServerProcess,
) -> None:
    health = station.get("/api/health")
    assert health["mode"] == "hybrid"
    links = health["links"]
    assert set(links) == {"master", "slave"}  # each side on its own board
    assert links["master"]["connected"] and links["master"]["frames_rx"] > 0
    assert links["master"]["bytes_rx"] > 0  # the serial link: bytes off the pty


def _driving(tel: Telemetry) -> bool:
    """The board reports a drive current: its own reading (positive cools the display)."""
    return bool(np.nanmax(np.abs(tel.column("i_master_a")), initial=0) > 0.05)


def test_a_virtual_aluminum_touch_is_rendered_on_the_real_display(
    station: ServerProcess,
) -> None:
    _safe_ok(station)
    reply = station.call("POST", "/api/sim/touch", {"material": "aluminum", "object_temp_c": 22.0})
    assert reply["ok"] and reply["material"] == "aluminum"

    def touching(tel: Telemetry) -> bool:
        contact, flux = tel.column("contact"), tel.column("phi_slave_w")
        return bool(len(contact) > 0 and contact[-1] == 1.0 and flux[-1] > 0.3)

    # the robot finger (~32 C) gives heat to the 22 C aluminum: positive flux, in contact
    _until(station, touching, "contact with the robot finger's flux into the aluminum")
    # ... and temperature-temperature drives the real board's display after it
    _until(station, _driving, "the real board driven")

    station.call("POST", "/api/sim/release")

    def released(tel: Telemetry) -> bool:
        contact = tel.column("contact")
        return bool(len(contact) > 0 and contact[-1] == 0.0)

    _until(station, released, "the release")


def test_the_estop_drives_the_real_board_off(station: ServerProcess) -> None:
    station.call("POST", "/api/sim/touch", {"material": "copper", "object_temp_c": 20.0})
    _until(station, _driving, "the real board driven")
    station.call("POST", "/api/control/estop", auth=False)

    def off(tel: Telemetry) -> bool:
        i_m = tel.column("i_master_a")
        return bool(len(i_m) >= 20 and np.all(i_m[-20:] == 0.0))

    tel = _telemetry(station, 30.0, off)  # no reset here: the e-stop is latched
    assert off(tel), f"the board still drives: {tel.column('i_master_a')[-5:]}"
    assert station.get("/api/health")["safety"]["estop"]
    station.call("POST", "/api/sim/release")
    _safe_ok(station)


def _observer(server: ServerProcess, session_id: int, code: str) -> int:
    """Answer every prompt with the right interval (the subject's own REST endpoints)."""
    answered = 0
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        msg = server.call("GET", f"/api/subject/{code}", auth=False)
        if msg["type"] == "done":
            return answered
        if msg["type"] != "prompt":
            # a trip on a late frame pauses the session (the trial comes again): reset and
            # resume, as the experimenter would
            if server.get("/api/health")["safety"]["state"] != "ok":
                server.request("POST", "/api/control/reset")
            elif server.get(f"/api/sessions/{session_id}")["state"] == "paused":
                server.request("POST", f"/api/sessions/{session_id}/resume", {})
            time.sleep(0.05)
            continue
        live = server.call("GET", f"/api/sessions/{session_id}/live")
        server.call(
            "POST",
            f"/api/subject/{code}/answer",
            {
                "prompt_id": msg["prompt_id"],
                "answer": live["trial"]["correct_answer"],
                "reaction_time_s": 0.4,
            },
            auth=False,
        )
        answered += 1
    raise AssertionError(f"the session did not finish in time:\n{server.log()[-3000:]}")


def test_a_virtual_effusivity_2afc_session_completes_on_the_hybrid_station(
    station: ServerProcess,
) -> None:
    _safe_ok(station)
    protocol = station.call("POST", "/api/protocols", {"definition": PROTOCOL})
    subject = station.call("POST", "/api/subjects", {"code": "SHYBRID1", "consent": True})
    session = station.call(
        "POST", "/api/sessions", {"subject_id": subject["id"], "protocol_id": protocol["id"]}
    )
    sid = session["id"]
    assert session["device_mode"] == "hybrid"  # the session says what it ran on

    def started() -> bool:
        # refused (409) while the supervisor is tripped (a late frame on this loaded machine)
        _safe_ok(station)
        status, _ = station.request("POST", f"/api/sessions/{sid}/start", {})
        return 200 <= status < 300

    wait_until(started, timeout_s=120, interval_s=0.2, what="the session started")
    assert _observer(station, sid, session["join_code"]) >= 2

    # (a trial a trip interrupted is presented again: only the completed ones count)
    trials = [t for t in station.get(f"/api/sessions/{sid}/trials") if t["state"] == "complete"]
    assert sorted(t["intensity"] for t in trials) == [300.0, 20000.0]
    assert all(t["response"]["correct"] for t in trials)
    peak_flux_w = {}
    for trial in trials:
        samples = pd.read_csv(io.BytesIO(_raw_get(station, f"/api/trials/{trial['id']}/samples")))
        assert len(samples) > 0.5 * RATE_HZ * 0.6
        touched = samples[samples["contact"] == 1.0]
        assert len(touched) > 0 and samples["contact"].min() == 0.0
        # the robot finger touched the virtual objects (24 C, colder than it): heat into them
        assert touched["phi_slave_w"].max() > 0.1
        # ... and the coupling drove the real board's display (its own reported current)
        assert touched["i_master_a"].abs().max() > 0.01
        peak_flux_w[trial["intensity"]] = touched["phi_slave_w"].max()
    # the 20,000 object (vs the 1,000 reference) draws more heat than the 1,000 reference (vs
    # the 300 object): the effusivities are rendered, not one object twice
    assert peak_flux_w[20000.0] > peak_flux_w[300.0], peak_flux_w
    assert station.get(f"/api/sessions/{sid}")["state"] == "complete"
