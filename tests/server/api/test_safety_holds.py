"""Safety holds and blindness on the real server (issue 14 items 1, 3 and 5).

A real `teletherm serve` on the simulator, a real N-AFC (or method-of-limits) session, a subject
answering over the real subject websocket:

- item 1: the subject's e-stop during a trial pauses the session; the trial is not scored, the
  stop is stored with the session and the trial, and the session goes on only after the
  experimenter's reset + resume, with the stopped trial presented again;
- item 3: the control process is actually stopped (SIGSTOP): health says `stalled` from the
  loop's own ticks, the session pauses instead of aborting, and after SIGCONT, reset and resume
  it completes;
- item 5: during a ramp, health without credentials and the subject's e-stop answer carry
  nothing about the stimulus; the experimenter's health still has the display setpoint.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from websockets.asyncio.client import connect

from tests.support.server import ServerProcess as Server

pytestmark = pytest.mark.process  # the real `teletherm serve` subprocess

RATE_HZ = 100.0  # the lowest rate: the shared machine loses fewer deadlines
NAFC = {
    "kind": "nafc",
    "name": "holds",
    "prompt": {"question": "Which felt colder?"},
    # a long window: the stop lands while the stimulus is on, however loaded the machine
    "timing": {"stimulus_window_s": 2.0, "iti_s": 0.1, "interval_gap_s": 0.1},
    "conditions": [
        {
            "name": "cu-oak",
            "target": {"type": "virtual", "material": "copper", "temp_c": 24},
            "foils": [{"type": "virtual", "material": "oak", "temp_c": 24}],
            "repetitions": 3,
        }
    ],
}
MOL = {
    "kind": "method_of_limits",
    "name": "ramp",
    "adapt_s": 0.2,
    "ramp_rate_c_per_s": 0.5,
    "timing": {"iti_s": 0.1},
    "ramps": [{"direction": "warm", "repetitions": 1}],
}
STIMULUS_WORDS = ("setpoint", "temp", '_c"', "material", "copper", "oak", "coupling", "gain")


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = Server(tmp_path_factory.mktemp("holds"), env={"TELETHERM_RATE": str(RATE_HZ)})
    srv.start()
    try:
        yield srv
    finally:
        srv.stop()
        srv.kill()


def post(server: Server, path: str, body: Any = None, want: int | None = 200, **kw: Any) -> Any:
    status, out = server.request("POST", path, body, **kw)
    if want is not None:
        assert status == want, (path, status, out, server.log()[-3000:])
    return out if want is not None else (status, out)


def poll(what: Callable[[], Any], deadline_s: float = 60.0, every_s: float = 0.05) -> Any:
    """`what()` once it is truthy; fails after `deadline_s` (generous: a busy machine)."""
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        value = what()
        if value:
            return value
        time.sleep(every_s)
    raise AssertionError(f"not within {deadline_s} s: {what}")


def new_session(server: Server, definition: dict[str, Any], code: str) -> dict[str, Any]:
    code = f"{code}-{time.monotonic_ns() % 10**9}"  # unique, also against a long-running server
    subject = post(server, "/api/subjects", {"code": code}, want=201)
    proto = post(server, "/api/protocols", {"definition": definition}, want=201)
    body = {"subject_id": subject["id"], "protocol_id": proto["id"], "seed": 7}
    return post(server, "/api/sessions", body, want=201)  # type: ignore[no-any-return]


def live(server: Server, sid: int) -> dict[str, Any]:
    return server.get(f"/api/sessions/{sid}")["live"]  # type: ignore[no-any-return]


def reset_until_ok(server: Server, deadline_s: float = 120.0) -> None:
    """The experimenter resets the supervisor (it refuses while a trip condition holds)."""

    def ok() -> bool:
        status, _ = server.request("POST", "/api/control/reset", {})
        return status == 200 and server.get("/api/health")["safety"]["state"] == "ok"

    poll(ok, deadline_s, every_s=0.3)


def start(server: Server, sid: int) -> None:
    """Start once the station is fit: a start is refused while the supervisor is tripped (on
    this shared machine the loop may trip on lost deadlines; the operator resets it)."""

    def started() -> bool:
        status, _ = server.request("POST", f"/api/sessions/{sid}/start", {})
        if status != 200:
            server.request("POST", "/api/control/reset", {})
        return status == 200

    poll(started, 120.0, every_s=0.2)


def tend(server: Server, sid: int, ours: str | None = None) -> dict[str, Any]:
    """What an operator does on this shared machine: a hold the test did not cause (the loop
    tripping on lost deadlines under load) is reset and resumed. The session's live snapshot
    (or its stored state once it is over)."""
    detail = server.get(f"/api/sessions/{sid}")
    snap = detail["live"] or {"state": detail["state"], "hold": None, "trial": None}
    hold = snap.get("hold")
    if snap["state"] == "paused" and hold and hold["cause"] != ours:
        reset_until_ok(server)
        server.request("POST", f"/api/sessions/{sid}/resume", {})
    return snap  # type: ignore[no-any-return]


async def subject(server: Server, code: str, seen: list[dict[str, Any]]) -> None:
    """Answer every prompt with "1" after ~50 ms, until the session is done."""
    async with connect(f"{server.ws}/ws/subject/{code}") as ws:
        while True:
            msg = json.loads(await asyncio.wait_for(ws.recv(), timeout=600))
            seen.append(msg)
            if msg["type"] == "done":
                return
            if msg["type"] == "prompt":
                await asyncio.sleep(0.05)
                await ws.send(
                    json.dumps({"type": "answer", "prompt_id": msg["prompt_id"], "answer": "1"})
                )


def run_with_subject(server: Server, code: str, scenario: Callable[[], None]) -> list[dict]:
    seen: list[dict[str, Any]] = []

    async def main() -> None:
        task = asyncio.create_task(subject(server, code, seen))
        await asyncio.sleep(0.3)
        try:
            await asyncio.to_thread(scenario)
            await asyncio.wait_for(task, timeout=300)
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task

    asyncio.run(main())
    return seen


def in_stimulus(server: Server, sid: int, index: int) -> dict[str, Any] | None:
    snap = tend(server, sid)
    trial = snap["trial"] if snap else None
    if trial and trial["index"] >= index and trial["state"] == "stimulus":
        return trial
    return None


@pytest.mark.timeout(600)
def test_an_estop_pauses_the_session_until_reset_and_resume(server: Server) -> None:
    session = new_session(server, NAFC, "S-estop")
    sid, code = session["id"], session["join_code"]
    stopped: dict[str, Any] = {}

    def scenario() -> None:
        start(server, sid)
        trial = poll(lambda: in_stimulus(server, sid, 1))  # the second trial's stimulus is on
        stopped.update(trial)
        reply = post(server, f"/api/control/estop?code={code}", {"reason": "too cold"}, auth=False)
        assert set(reply) <= {"ok", "op", "tick", "safety", "already_stopped"}, (
            reply
        )  # item 5: blind
        assert set(reply.get("safety") or {}) <= {"state", "estop"}, reply
        snap = poll(lambda: (s := live(server, sid))["state"] == "paused" and s["hold"] and s)
        assert snap["hold"]["kind"] == "safety" and snap["hold"]["cause"] == "estop"
        assert snap["hold"]["trial_id"] == trial["id"]
        assert snap["trial"] is None or snap["trial"]["state"] == "aborted"
        time.sleep(1.0)  # nothing goes on while held
        assert live(server, sid)["trial"] is None
        status, body = server.request("POST", f"/api/sessions/{sid}/resume", {})
        assert status == 409 and "e-stop" in str(body), body  # not before the reset
        reset_until_ok(server)
        assert live(server, sid)["state"] == "paused"  # a reset alone does not resume
        poll(lambda: server.request("POST", f"/api/sessions/{sid}/resume", {})[0] == 200)
        poll(lambda: tend(server, sid, "estop")["state"] == "complete", 300.0, every_s=0.3)

    seen = run_with_subject(server, code, scenario)
    detail = server.get(f"/api/sessions/{sid}")
    assert detail["state"] == "complete", detail
    trials = server.get(f"/api/sessions/{sid}/trials")
    by_id = {t["id"]: t for t in trials}
    halted = by_id[stopped["id"]]
    assert (halted["state"], halted["outcome"], halted["response"]) == (
        "aborted",
        "safety_stop",
        None,
    )
    again = halted  # presented again (and again, if a trip on this busy machine stopped it)
    while again["state"] != "complete":
        (again,) = [t for t in trials if t["repeat_of_id"] == again["id"]]
        assert again["stimulus"] == halted["stimulus"]  # the same plan
    assert sum(t["state"] == "complete" for t in trials) == 3  # every repetition, once
    safety = server.get(f"/api/sessions/{sid}/events?kind=safety")
    names = [e["name"] for e in safety]
    assert "estop" in names and "hold" in names and "reset" in names, names
    ours = [e for e in safety if e["name"] == "estop" or (e["data"] or {}).get("cause") == "estop"]
    assert ours and all(e["trial_id"] == halted["id"] for e in ours), ours
    estop = next(e for e in safety if e["name"] == "estop")
    assert "too cold" in estop["message"]
    report = server.get(f"/api/sessions/{sid}/report")
    assert report["n_scored"] == 3 and report["percent_correct"]["cu-oak"]["n"] == 3
    # the subject saw a wait during the hold, never anything about the stop or the stimulus
    assert any(m["type"] == "wait" for m in seen)
    for msg in seen:
        assert not any(w in json.dumps(msg).lower() for w in (*STIMULUS_WORDS, "stop")), msg


@pytest.mark.timeout(600)
def test_a_stopped_control_process_pauses_the_session_and_it_recovers(server: Server) -> None:
    session = new_session(server, NAFC, "S-stall")
    sid, code = session["id"], session["join_code"]
    loop_pid = int(server.get("/api/health")["loop"]["pid"])

    def scenario() -> None:
        start(server, sid)
        poll(lambda: in_stimulus(server, sid, 1))
        os.kill(loop_pid, signal.SIGSTOP)
        try:
            health = poll(
                lambda: (h := server.get("/api/health", auth=False))["status"] == "stalled" and h
            )
            assert health["loop"]["progress"]["state"] == "stalled"
            assert health["loop"]["running"] is True  # the process is alive: it just does not tick
            snap = poll(lambda: (s := live(server, sid))["state"] == "paused" and s["hold"] and s)
            assert snap["hold"]["kind"] == "stall" and snap["error"] is None
            status, body = server.request("POST", f"/api/sessions/{sid}/resume", {})
            assert status == 409 and "stalled" in str(body), body
        finally:
            os.kill(loop_pid, signal.SIGCONT)
        poll(lambda: server.get("/api/health")["status"] != "stalled")
        reset_until_ok(
            server
        )  # the loop may have tripped on the lost deadlines: the operator resets
        poll(
            lambda: server.request("POST", f"/api/sessions/{sid}/resume", {})[0] == 200, every_s=0.3
        )

    run_with_subject(server, code, scenario)
    detail = server.get(f"/api/sessions/{sid}")
    assert detail["state"] == "complete", detail  # paused, not aborted
    trials = server.get(f"/api/sessions/{sid}/trials")
    halted = [t for t in trials if t["outcome"] == "loop_stalled"]
    assert len(halted) == 1 and halted[0]["response"] is None
    assert sum(t["state"] == "complete" for t in trials) == 3
    holds = [
        e for e in server.get(f"/api/sessions/{sid}/events?kind=safety") if e["name"] == "hold"
    ]
    assert any(h["data"]["kind"] == "stall" for h in holds), holds


@pytest.mark.timeout(300)
def test_health_and_the_subjects_estop_answer_are_blind_during_a_ramp(server: Server) -> None:
    session = new_session(server, MOL, "S-blind")
    sid, code = session["id"], session["join_code"]
    start(server, sid)
    try:
        poll(lambda: in_stimulus(server, sid, 0))  # the display is ramping
        full = poll(lambda: (h := server.get("/api/health"))["control"]["display_setpoint_c"] and h)
        assert full["control"]["display_setpoint_c"] > 31.0  # the experimenter's view keeps it
        public = server.get("/api/health", auth=False)
        text = json.dumps(public).lower()
        assert not any(word in text for word in STIMULUS_WORDS), public
        assert set(public) <= {"status", "reasons", "version", "mode", "loop", "safety"}
        assert public["loop"]["ticks"] > 0 and public["status"] in ("ok", "degraded")
        reply = post(server, f"/api/control/estop?code={code}", auth=False)
        assert set(reply) <= {"ok", "op", "tick", "safety", "already_stopped"}, reply
        assert set(reply.get("safety") or {}) <= {"state", "estop"}, reply
        assert not any(word in json.dumps(reply).lower() for word in STIMULUS_WORDS)
    finally:
        server.request("POST", f"/api/sessions/{sid}/abort", {})
        reset_until_ok(server)
