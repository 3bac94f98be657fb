"""kill -9 mid-trial: nothing lost beyond the last second, nothing left "running".

A real session runs on the simulator (virtual objects touched by the simulated slave); a
scripted subject answers the first trials through the real subject API and then leaves the
next prompt open while that trial is recording. The server is SIGKILLed (no lifespan, no
`finally`: what a crash or the OOM killer does). Then:

- its control process notices and exits (the drive is not left running without a master);
- the SQLite file passes `PRAGMA integrity_check` before anything touches it again;
- a restarted server is healthy at once, and usable: a new session starts;
- every answer the server accepted is there, with its trial;
- the trial that was running is `interrupted`, the session is not `running`, and its
  recording ends `interrupted` with samples up to at most 1 s before the kill (the last sample
  time the telemetry websocket saw bounds the loop's clock at the kill from below).
"""

from __future__ import annotations

import io
import json
import sqlite3
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pandas as pd
import pytest

from tests.support.server import ServerProcess, free_port, kill_session, pid_alive
from tests.support.station import start_session, tend
from tests.support.wait import wait_until

pytestmark = pytest.mark.process  # the real `teletherm serve` (or CLI) subprocess is the point

#: 200 Hz, as the other experiment tests against a real server: the crash, not the loop's
#: timing, is the point, and a SCHED_OTHER loop at a higher rate trips `loop_overrun` sooner on
#: a loaded machine (at load ~20 a 500 Hz loop had tripped before the session's start: 409).
RATE_HZ = 200.0
PROTOCOL = {
    "kind": "nafc",
    "name": "crash-test",
    "timing": {"stimulus_window_s": 0.3, "iti_s": 0.1, "interval_gap_s": 0.1},
    "design": {"randomize": False},
    "conditions": [
        {
            "name": "cu-oak",
            "target": {"type": "virtual", "material": "copper", "temp_c": 24},
            "foils": [{"type": "virtual", "material": "oak", "temp_c": 24}],
            "repetitions": 5,
        }
    ],
}
ANSWERED_BEFORE_KILL = 2
#: How often the open prompt's second is replayed when the loop tripped inside it (a safety hold
#: ends that trial and presents it again; the kill must come while a trial is recording).
ATTEMPTS = 4


@pytest.fixture
def crash_server(tmp_path: Path) -> Iterator[ServerProcess]:
    proc = ServerProcess(
        data_dir=tmp_path / "data", port=free_port(), env={"TELETHERM_RATE": str(RATE_HZ)}
    )
    try:
        yield proc
    finally:
        proc.stop()
        proc.kill()


class TelemetryWatcher(threading.Thread):
    """Reads /ws/telemetry until the connection dies; keeps the last sample time seen."""

    def __init__(self, server: ServerProcess) -> None:
        super().__init__(daemon=True)
        self.url = f"{server.ws_base}/ws/telemetry?token={server.token}&history=0&rate=100"
        self.last_t_s: float | None = None
        self.ready = threading.Event()

    def run(self) -> None:
        from websockets.sync.client import connect

        try:
            with connect(self.url, open_timeout=20, max_size=None) as ws:
                while True:
                    msg = ws.recv(timeout=30)
                    frame = json.loads(msg)
                    if frame.get("type") == "samples" and frame["data"].get("t_s"):
                        self.last_t_s = float(frame["data"]["t_s"][-1])
                        self.ready.set()
        except Exception:
            return


def _post(client: httpx.Client, path: str, body: Any = None, want: int = 200) -> Any:
    r = client.post(path, json=body if body is not None else {})
    assert r.status_code == want, (path, r.status_code, r.text)
    return r.json() if r.content else None


def _next_prompt(
    server: ServerProcess, session_id: int, code: str, after: int, timeout_s: float = 60.0
) -> dict[str, Any]:
    """The subject's next prompt; a safety hold on the way (the loop tripping on lost deadlines)
    is tended as the operator would (tests/support/station.py)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        r = httpx.get(
            f"{server.base}/api/subject/{code}/next",
            params={"after": after, "timeout": 2},
            timeout=15,
        )
        assert r.status_code == 200, r.text
        msg = r.json()
        if msg["type"] == "prompt" and msg["version"] > after:
            return dict(msg)
        after = max(after, int(msg.get("version", after)))
        tend(server, session_id)
    raise AssertionError(f"no prompt arrived: {server.get(f'/api/sessions/{session_id}/live')}")


def _integrity(db: Path) -> str:
    conn = sqlite3.connect(db)
    try:
        return str(conn.execute("PRAGMA integrity_check").fetchone()[0])
    finally:
        conn.close()


def test_kill9_mid_trial_loses_nothing(crash_server: ServerProcess) -> None:
    server = crash_server.start()
    with server.client() as api:
        subject = _post(api, "/api/subjects", {"code": "S-crash", "consent": True}, 201)
        proto = _post(api, "/api/protocols", {"definition": PROTOCOL}, 201)
        session = _post(
            api,
            "/api/sessions",
            {"subject_id": subject["id"], "protocol_id": proto["id"], "seed": 1},
            201,
        )
        code = session["join_code"]
        watcher = TelemetryWatcher(server)
        watcher.start()
        assert watcher.ready.wait(30), "no telemetry"
        start_session(server, session["id"])

        accepted: list[dict[str, Any]] = []
        version = 0
        while len(accepted) < ANSWERED_BEFORE_KILL:
            prompt = _next_prompt(server, session["id"], code, version)
            version = prompt["version"]
            answer = {"prompt_id": prompt["prompt_id"], "answer": "1", "reaction_time_s": 0.4}
            r = httpx.post(f"{server.base}/api/subject/{code}/answer", json=answer, timeout=15)
            if r.status_code == 409 and tend(server, session["id"]).get("hold"):
                continue  # held before the answer (the loop tripped): not booked, comes again
            assert r.status_code == 200 and r.json().get("accepted") is True, r.text
            accepted.append({**answer, "trial_number": prompt["trial_number"]})
        # The next trial: wait for its prompt, then leave it open (recording) for a while,
        # for a second of the loop's own time, as the telemetry's sample times tell. If the
        # loop tripped inside that second (the server's own answer: the session is held), the
        # trial was ended and comes again: replay the second on it.
        for _attempt in range(ATTEMPTS):
            open_prompt = _next_prompt(server, session["id"], code, version)
            version = open_prompt["version"]
            assert watcher.last_t_s is not None
            opened_t_s = watcher.last_t_s
            wait_until(
                lambda: (watcher.last_t_s or 0.0) >= opened_t_s + 1.0,  # noqa: B023
                what="a second of samples while the prompt is open",
            )
            live = tend(server, session["id"])
            if live["state"] == "running" and not live.get("hold"):
                break
        assert live["state"] == "running", live
        running_trial_id = live["trial"]["id"]

    children = server.kill9()
    watcher.join(timeout=10)
    t_kill_lower_s = watcher.last_t_s
    assert t_kill_lower_s is not None

    # The control process notices that its server is gone and ends (safe_off in its finally).
    try:
        wait_until(
            lambda: not any(pid_alive(p) for p in children),
            timeout_s=30.0,
            what=f"the control process {children} to end after its server",
        )
    finally:
        assert server.proc is not None
        kill_session(server.proc.pid)

    # The database file as the crash left it (WAL and all).
    db = server.data_dir / "teletherm.db"
    assert _integrity(db) == "ok"

    # Restart on the same data: healthy at once.
    server.start()
    assert _integrity(db) == "ok"
    with server.client() as api:
        detail = api.get(f"/api/sessions/{session['id']}").json()
        assert detail["state"] != "running", detail
        assert detail["state"] in ("interrupted", "aborted"), detail["state"]
        trials = api.get(f"/api/sessions/{session['id']}/trials").json()
        answered = [t for t in trials if t.get("response")]
        assert len(answered) == len(accepted), (answered, accepted)
        for trial, given in zip(answered, accepted, strict=True):
            assert trial["response"]["answer"] == given["answer"]
            assert trial["response"]["reaction_time_s"] == pytest.approx(given["reaction_time_s"])
        running = next(t for t in trials if t["id"] == running_trial_id)
        assert running["state"] == "interrupted", running
        assert not running.get("response"), "the open prompt was never answered"
        assert not any(t["state"] in ("preparing", "stimulus", "response") for t in trials)

        # Samples of the interrupted trial: up to at most the last second before the kill.
        r = api.get(f"/api/trials/{running_trial_id}/samples", params={"format": "csv"})
        assert r.status_code == 200, r.text
        samples = pd.read_csv(io.BytesIO(r.content))
        assert len(samples) > 0
        last_stored_s = float(samples["t_s"].iloc[-1])
        lost_s = t_kill_lower_s - last_stored_s
        print(f"kill -9 mid-trial: {len(samples)} samples kept, {lost_s:.3f} s lost (bound 1 s)")
        assert lost_s <= 1.0, f"{lost_s:.3f} s of samples lost before the kill (bound: 1 s)"
        # Nothing lost inside the recording: the loop's tick numbers run on without a jump (a
        # lost 5-sample batch would skip 5). Gaps in t_s with consecutive ticks are the loop
        # itself starved on a loaded machine (the tests run it at SCHED_OTHER), not lost data.
        jumps = samples["tick"].diff().dropna()
        assert (jumps == 1).all(), f"samples missing inside the recording: tick jumps {jumps.max()}"
        assert len(jumps) > 0.5 * RATE_HZ, f"only {len(jumps) + 1} samples in a 1 s+ trial"

        # The stale prompt is closed: answering it now is refused, never stored.
        stale = {"prompt_id": open_prompt["prompt_id"], "answer": "1"}
        r = httpx.post(f"{server.base}/api/subject/{code}/answer", json=stale, timeout=15)
        assert r.status_code in (404, 409), r.text

        # Usable at once: a new session starts.
        fresh = _post(
            api,
            "/api/sessions",
            {"subject_id": subject["id"], "protocol_id": proto["id"], "seed": 2},
            201,
        )
        _post(api, f"/api/sessions/{fresh['id']}/start")
        _post(api, f"/api/sessions/{fresh['id']}/abort", {"reason": "test over"})
