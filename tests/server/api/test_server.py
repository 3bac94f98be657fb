"""The real server on the simulator: REST, auth, telemetry websocket, e-stop, recording.

One `teletherm serve` subprocess for the module (uvicorn on a free loopback port, the control
loop in its own process); the tests use it through HTTP and real websockets clients only.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import sqlite3
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import InvalidStatus

from server.runtime.parts import LoopSpec
from tests.server.api.wsclient import Telemetry, collect, url
from tests.support.server import TOKEN, ServerProcess
from tests.support.wait import wait_until

pytestmark = pytest.mark.process  # the real `teletherm serve` subprocess

RATE_HZ = 500.0  # the loop's rate in these tests (1 kHz is measured by bench/loop_latency.py)

INTERFACE_COLUMNS = {
    "t_s",
    "T_finger_c",
    "T_display_c",
    "T_robot_c",
    "T_object_c",
    "phi_master_w",
    "phi_slave_w",
    "i_master_a",
    "i_slave_a",
    "contact",
    "T_display_plate_c",
    "T_robot_plate_c",
    "v_master_v",
    "v_slave_v",
}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    data = tmp_path_factory.mktemp("serve")
    srv = ServerProcess(
        data,
        env={
            "TELETHERM_RATE": str(RATE_HZ),
            "TELETHERM_COUPLING": "flux-temperature",
            "TELETHERM_WS_QUEUE_FRAMES": "8",
            # Real-time, explicitly: these tests check the loop's rate and tick-exact e-stop on
            # a loaded machine (every other test server runs SCHED_OTHER, tests/conftest.py).
            "TELETHERM_REALTIME": "true",
        },
    )
    with srv:
        yield srv


def may_use_sched_fifo() -> bool:
    """Whether this user may set SCHED_FIFO at the loop's priority (tried in a child process)."""
    priority = LoopSpec.__dataclass_fields__["rt_priority"].default
    probe = f"import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param({priority}))"
    return subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0


def run(coro):  # type: ignore[no-untyped-def]
    return asyncio.run(coro)


def test_health_needs_no_token_and_reports_the_loop(server: ServerProcess) -> None:
    # the loop's first stats come ~250 ms (of its time) after start
    health = wait_until(
        lambda: (h := server.health())["loop"]["lateness_us"]["p99"] is not None and h,
        what="the loop's first stats",
    )
    assert health["status"] == "ok"
    assert health["mode"] == "sim"
    loop = health["loop"]
    assert loop["rate_hz"] == RATE_HZ
    assert loop["ticks"] > 0
    assert set(loop["lateness_us"]) == {"p50", "p99", "max"}
    assert (
        0 <= loop["lateness_us"]["p50"] <= loop["lateness_us"]["p99"] <= loop["lateness_us"]["max"]
    )
    assert isinstance(loop["missed_deadlines"], int)
    assert loop["missed_deadlines"] <= loop["ticks"]
    # Real-time was asked for (the fixture; tests/conftest.py turns it off by default): a user
    # allowed SCHED_FIFO gets it; one without the privilege (a lab's non-root account) runs at
    # SCHED_OTHER and the server says so, in /api/health and in its log.
    if may_use_sched_fifo():
        assert loop["policy"] == "SCHED_FIFO", loop
    else:
        assert loop["policy"] == "SCHED_OTHER", loop
        assert "SCHED_FIFO was refused" in server.log(), server.log()[-2000:]
    assert health["safety"]["state"] == "ok" and health["safety"]["estop"] is False
    (link,) = server.get("/api/health")["links"].values()  # links: the experimenter's view
    assert link["connected"] is True and link["frames_rx"] > 0


def test_experimenter_endpoints_need_the_token(server: ServerProcess) -> None:
    status, _ = server.request("GET", "/api/control", auth=False)
    assert status == 401
    status, body = server.request("GET", "/api/control")
    assert status == 200 and body["coupling"] == "flux-temperature"
    req = urllib.request.Request(
        server.base + "/api/control", headers={"Authorization": "Bearer nope"}
    )
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(req, timeout=5)
    assert err.value.code == 401
    with pytest.raises(InvalidStatus):
        run(collect(url(server.ws, token=None), 1.0))
    with pytest.raises(InvalidStatus):
        run(collect(url(server.ws, token="wrong"), 1.0))


def test_login_cookie_is_httponly_samesite_and_opens_the_websocket(server: ServerProcess) -> None:
    class NoRedirect(urllib.request.HTTPRedirectHandler):
        def redirect_request(self, *args, **kwargs):  # type: ignore[no-untyped-def]
            return None

    opener = urllib.request.build_opener(NoRedirect)
    with pytest.raises(urllib.error.HTTPError) as err:
        opener.open(f"{server.base}/login?token={TOKEN}", timeout=5)
    assert err.value.code == 303
    cookie = err.value.headers["set-cookie"]
    assert "HttpOnly" in cookie and "samesite=strict" in cookie.lower()
    assert TOKEN not in cookie  # the cookie holds a MAC of the token, not the token
    pair = cookie.split(";")[0]
    tel = run(
        collect(
            url(server.ws, token=None, history=0),
            0.5,
            additional_headers={"Cookie": pair},
        )
    )
    assert tel.hello["type"] == "hello"
    # the token is printed once, in the console URL, and never logged
    leaks = [line for line in server.log().splitlines() if TOKEN in line]
    assert len(leaks) == 1 and leaks[0].startswith("teletherm: console"), leaks


def _assert_consecutive(ticks: np.ndarray, step: int) -> None:
    assert ticks.size > 10
    assert np.all(np.diff(ticks) == step), np.unique(np.diff(ticks))


def test_samples_arrive_at_the_loop_rate(server: ServerProcess) -> None:
    tel = run(collect(url(server.ws, history=0), 1.0))
    assert tel.hello["rate_hz"] == RATE_HZ and tel.hello["decimation"] == 1
    assert set(tel.hello["columns"]) >= INTERFACE_COLUMNS
    ticks = tel.column("tick")
    _assert_consecutive(ticks, 1)  # every tick, none lost, none repeated
    # Absolute deadlines, judged on the loop's own numbers (a starved machine makes ticks late,
    # not wrong): each tick's deadline (its time less its lateness) lies on the grid k / rate,
    # and the deadlines only move forward (a missed one is skipped, never run in a burst).
    slot = (tel.column("t_s") - tel.column("lateness_us") * 1e-6) * RATE_HZ
    assert np.all(np.abs(slot - np.round(slot)) < 0.1), np.max(np.abs(slot - np.round(slot)))
    assert np.all(np.diff(np.round(slot)) >= 1)
    assert np.all(np.isfinite(tel.column("T_display_c")))
    # batched: many samples per frame (default every 20 ms = 10 samples at 500 Hz)
    assert ticks.size / len(tel.frames) > 3


def test_decimation_keeps_every_nth_tick(server: ServerProcess) -> None:
    tel = run(collect(url(server.ws, rate=50, history=0), 1.0))
    assert tel.hello["rate_hz"] == 50.0 and tel.hello["decimation"] == 10
    ticks = tel.column("tick")
    assert np.all(ticks % 10 == 0)
    _assert_consecutive(ticks, 10)


def test_binary_format_decodes_to_the_same_columns(server: ServerProcess) -> None:
    tel = run(collect(url(server.ws, format="binary", history=0), 0.6))
    assert tel.hello["format"] == "binary"
    _assert_consecutive(tel.column("tick"), 1)
    assert np.all(np.isfinite(tel.column("T_robot_c")))


def test_history_on_connect_joins_the_live_stream_without_gap(server: ServerProcess) -> None:
    wait_until(lambda: server.health()["loop"]["uptime_s"] >= 1.2, what="1.2 s of loop history")
    tel = run(collect(url(server.ws, history=1), 0.5))
    assert tel.hello["history_samples"] == int(RATE_HZ * 1.0)
    _assert_consecutive(tel.column("tick"), 1)  # history then live: no gap, no overlap


def test_bad_query_is_refused(server: ServerProcess) -> None:
    for query in ({"rate": 0}, {"rate": 5000}, {"format": "xml"}, {"history": 1e6}):
        with pytest.raises(InvalidStatus):
            run(collect(url(server.ws, **query), 0.5))


def test_estop_makes_the_drive_safe_at_the_next_tick(server: ServerProcess) -> None:
    async def scenario() -> tuple[dict, Telemetry]:
        tel = Telemetry()
        async with connect(url(server.ws, history=0), max_size=None) as ws:
            while not (tel.frames and tel.column("drive_on").size > 20):
                tel.add(await ws.recv())
            assert tel.column("drive_on")[-1] == 1.0  # flux-temperature holds the display
            # Issue 14 item 2: a stop is never refused, so the stop under test is an anonymous
            # one (no token, no join code): it must make the drive safe like any other.
            status, reply = await asyncio.to_thread(
                server.request, "POST", "/api/control/estop", {"reason": "anonymous"}, False
            )
            assert status == 200, reply
            assert "control" not in reply  # an anonymous caller learns nothing of the stimulus
            while tel.column("tick").size == 0 or tel.column("tick")[-1] < reply["tick"] + 3:
                tel.add(await asyncio.wait_for(ws.recv(), 5))
        return reply, tel

    reply, tel = run(scenario())
    ticks = tel.column("tick")
    at = int(np.flatnonzero(ticks == reply["tick"])[0])
    before, after = slice(at - 5, at), slice(at, None)
    assert np.all(tel.column("drive_on")[before] == 1.0)  # on until the e-stop...
    assert np.all(tel.column("drive_on")[after] == 0.0)  # ...off from its tick on
    assert np.all(tel.column("cmd_master_a")[after] == 0.0)
    assert np.all(tel.column("cmd_slave_a")[after] == 0.0)
    assert any(e.get("event") == "estop" for e in tel.events)
    health = server.get("/api/health", auth=False)
    assert health["safety"]["estop"] is True and health["status"] == "degraded"
    status, _ = server.request("POST", "/api/control/reset", auth=False)
    assert status == 401  # only the experimenter may reset
    status, body = server.request("POST", "/api/control/reset")
    assert status == 200 and body["reset"] is True


SCOPE_PROTOCOL = {
    "kind": "nafc",
    "name": "estop-scope",
    "prompt": {"question": "Which felt colder?"},
    "conditions": [
        {
            "name": "cu-oak",
            "target": {"type": "virtual", "material": "copper", "temp_c": 24},
            "foils": [{"type": "virtual", "material": "oak", "temp_c": 24}],
            "repetitions": 1,
        }
    ],
}


def _estop_as_subject(
    server: ServerProcess, query: str, headers: dict[str, str]
) -> tuple[int, Any]:
    req = urllib.request.Request(
        server.base + "/api/control/estop" + query,
        data=b'{"reason": "hot"}',
        method="POST",
        headers={"Content-Type": "application/json", **headers},
    )
    try:
        with urllib.request.urlopen(req, timeout=10) as resp:
            return int(resp.status), json.loads(resp.read())
    except urllib.error.HTTPError as exc:
        return int(exc.code), None


def test_a_subject_of_a_live_session_may_estop_and_so_may_anyone(server: ServerProcess) -> None:
    """Issue 14 item 2: the e-stop is never refused; the code only says who stopped."""
    status, subject = server.request("POST", "/api/subjects", {"code": "S-estop"})
    assert status == 201, subject
    status, proto = server.request("POST", "/api/protocols", {"definition": SCOPE_PROTOCOL})
    assert status == 201, proto
    status, session = server.request(
        "POST", "/api/sessions", {"subject_id": subject["id"], "protocol_id": proto["id"]}
    )
    assert status == 201, session
    code = session["join_code"]
    try:
        for query, headers in (("?code=AAAAAAAA", {}), ("", {"Authorization": f"Bearer {code}"})):
            status, reply = _estop_as_subject(server, query, headers)  # unknown code, bad token
            assert status == 200 and reply["safety"]["estop"] is True
            assert "control" not in reply  # nothing about the stimulus
            assert server.request("POST", "/api/control/reset")[0] == 200
        status, reply = _estop_as_subject(server, f"?code={code}", {})
        assert status == 200 and reply["safety"]["estop"] is True
        deadline = time.monotonic() + 10
        while f"subject of session {session['id']} (join code {code}): hot" not in server.log():
            assert time.monotonic() < deadline, server.log()[-2000:]
            time.sleep(0.05)
        assert server.request("POST", "/api/control/reset")[0] == 200
        status, reply = _estop_as_subject(server, "", {"X-Join-Code": code})
        assert status == 200 and reply["safety"]["estop"] is True
        # the subject's code opens nothing else of the controls
        status, _ = server.request("POST", f"/api/control/reset?code={code}", auth=False)
        assert status == 401
    finally:
        server.request("POST", "/api/control/reset")


def test_limits_are_validated_against_the_supervisor(server: ServerProcess) -> None:
    cases = {
        "display_max_c": 60.0,  # beyond the absolute 48 C
        "absolute_max_c": 47.0,  # start-up only
        "max_current_a": -1.0,
        "frobnicate": 1.0,
    }
    for field, value in cases.items():
        status, body = server.request("PUT", "/api/control/limits", {field: value})
        assert status == 422, (field, body)
        assert body["detail"][0]["loc"] == ["body", field]
    status, body = server.request("PUT", "/api/control/limits", {"display_max_c": 42.0})
    assert status == 200, body
    assert server.get("/api/control/limits")["display_max_c"]["value"] == 42.0
    assert server.request("PUT", "/api/control/limits", {"display_max_c": 43.0})[0] == 200
    status, body = server.request("PUT", "/api/control/neutral", {"neutral_c": 40.0})
    assert status == 422 and body["detail"][0]["loc"] == ["body", "neutral_c"]
    status, body = server.request("PUT", "/api/control/coupling", {"coupling": "telepathy"})
    assert status == 422 and body["detail"][0]["loc"] == ["body", "coupling"]
    status, body = server.request(
        "PUT", "/api/control/gains", {"gains": {"no_such_loop": {"kp": 1.0}}}
    )
    assert status == 422 and body["detail"][0]["loc"] == ["body", "gains"]


def test_touch_and_release_are_events_and_contact_samples(server: ServerProcess) -> None:
    async def scenario() -> Telemetry:
        tel = Telemetry()
        async with connect(url(server.ws, history=0), max_size=None) as ws:
            tel.add(await ws.recv())
            status, body = await asyncio.to_thread(
                server.request,
                "POST",
                "/api/sim/touch",
                {"material": "aluminum", "object_temp_c": 23},
            )
            assert status == 200, body
            while not any(e["event"] == "contact" and e["contact"] for e in tel.events):
                tel.add(await asyncio.wait_for(ws.recv(), 5))
            status, _ = await asyncio.to_thread(server.request, "POST", "/api/sim/release")
            assert status == 200
            while not any(e["event"] == "contact" and not e["contact"] for e in tel.events):
                tel.add(await asyncio.wait_for(ws.recv(), 5))
            end = time.monotonic() + 0.3  # events overtake samples: read the frames behind
            while time.monotonic() < end:
                with contextlib.suppress(TimeoutError):
                    tel.add(await asyncio.wait_for(ws.recv(), 0.1))
        return tel

    tel = run(scenario())
    assert np.any(tel.column("contact") == 1.0)
    status, body = server.request("POST", "/api/sim/touch", {"material": "unobtainium"})
    assert status == 422 and body["detail"][0]["loc"] == ["body", "material"]


def test_a_client_that_stops_reading_does_not_disturb_the_others(server: ServerProcess) -> None:
    async def scenario() -> tuple[Telemetry, Telemetry]:
        # The stalled client: a tiny receive window (set before connecting), never reads.
        raw = socket.socket()
        raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
        raw.connect(("127.0.0.1", server.port))
        stalled = await connect(
            url(server.ws, history=0), sock=raw, max_size=None, max_queue=1, compression=None
        )
        good = await collect(url(server.ws, history=0), 3.0)
        raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)  # now read quickly
        late = Telemetry()
        try:
            end = time.monotonic() + 5
            while not late.dropped and time.monotonic() < end:
                late.add(await asyncio.wait_for(stalled.recv(), 5))
        finally:
            await stalled.close()
        return good, late

    good, late = run(scenario())
    _assert_consecutive(good.column("tick"), 1)  # the reading client lost nothing
    assert not good.dropped
    assert late.dropped and late.dropped[0]["frames"] > 0  # the stalled one was told
    health = server.get("/api/health", auth=False)
    assert health["loop"]["dropped_samples"] == 0  # the loop itself lost nothing


def test_a_free_recording_stores_every_sample(server: ServerProcess) -> None:
    status, body = server.request("POST", "/api/recording/start", {})
    assert status == 200, body
    rec_id = body["recording_id"]
    wait_until(
        lambda: server.health()["recording"]["written_samples"] >= RATE_HZ,
        what="a second of samples written",
    )
    status, summary = server.request("POST", "/api/recording/stop")
    assert status == 200 and summary["recording_id"] == rec_id
    assert summary["state"] == "complete" and summary["n_samples"] > 0
    db = sqlite3.connect(Path(server.data_dir) / "teletherm.db")
    try:
        rows = db.execute(
            "SELECT chunk_index, n_samples, columns, data, t_start_s, t_end_s FROM sample_chunks "
            "WHERE recording_id = ? ORDER BY chunk_index",
            (rec_id,),
        ).fetchall()
        (n_rec, state) = db.execute(
            "SELECT n_samples, state FROM recordings WHERE id = ?", (rec_id,)
        ).fetchone()
    finally:
        db.close()
    why = (summary, server.get("/api/recording"), server.get("/api/health")["loop"])
    assert [r[0] for r in rows] == list(range(len(rows))), why
    assert sum(r[1] for r in rows) == n_rec == summary["n_samples"], why
    assert state == "complete"
    columns = rows[0][2].split(",")
    ticks = []
    for _, n, _, blob, t0, t1 in rows:
        data = np.frombuffer(blob, dtype="<f8").reshape(len(columns), n)
        ticks.append(data[columns.index("tick")])
        assert data[columns.index("t_s")][0] == t0 and data[columns.index("t_s")][-1] == t1
    assert np.all(np.diff(np.concatenate(ticks)) == 1), why  # every sample, in order
    status, _ = server.request("POST", "/api/recording/stop")
    assert status == 409
    # a free recording is listed and exported over REST like any other (issue 14 item 6)
    listed = server.get("/api/recordings")
    mine = next(r for r in listed if r["id"] == rec_id)
    assert mine["trial_id"] is None and mine["n_samples"] == n_rec
    status, text = server.request("GET", f"/api/recordings/{rec_id}/samples")
    assert status == 200
    lines = str(text).splitlines()
    assert lines[0].split(",") == columns and len(lines) == 1 + n_rec
    exported = [float(line.split(",")[columns.index("tick")]) for line in lines[1:]]
    assert exported == list(np.concatenate(ticks))
    assert server.request("GET", f"/api/recordings/{rec_id}/samples", auth=False)[0] == 401
    assert server.request("GET", "/api/recordings/999999/samples")[0] == 404
