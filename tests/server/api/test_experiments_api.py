"""Experiment and subject routes in-process (httpx over ASGI), with a station double.

The routers are mounted on an app of our own; the station reports contact as soon as a virtual
object is presented, as the simulator's loop does. The real server is exercised in
test_experiments_e2e.py.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi import FastAPI

from server.api import errors as api_errors
from server.api import experiments as exp_api
from server.api import subject as subject_api
from server.experiments.service import ExperimentService
from server.storage import db

TOKEN = "api-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
DEF = {
    "kind": "identification",
    "name": "ident",
    "timing": {"stimulus_window_s": 0.05, "iti_s": 0.02},
    "prompt": {"question": "Which material?", "confidence": {"min": 1, "max": 4}},
    "items": [
        {
            "answer": "metal",
            "stimulus": {"type": "virtual", "material": "copper"},
            "repetitions": 2,
        },
        {"answer": "wood", "stimulus": {"type": "virtual", "material": "oak"}, "repetitions": 2},
    ],
}


class AutoContactStation:
    def __init__(self, service: ExperimentService) -> None:
        self.service = service
        self.calls: list[str] = []

    async def present(self, stimulus: Any) -> None:
        self.calls.append("present")
        runner = self.service.active()
        assert runner is not None
        asyncio.get_running_loop().call_later(
            0.005, lambda: asyncio.ensure_future(runner.on_contact(True))
        )

    async def withdraw(self) -> None:
        self.calls.append("withdraw")

    async def prepare(self, stimuli: list[Any]) -> None: ...

    async def declare_object_temperature(self, temp_c: float | None) -> None: ...

    async def set_display(self, temp_c: float) -> None: ...
    async def release_display(self) -> None: ...
    async def set_coupling(self, coupling: str) -> None: ...

    async def start_recording(self, session_id: int, trial_id: int) -> int | None:
        return None

    async def stop_recording(self) -> None: ...

    async def safe(self) -> None:
        self.calls.append("safe")

    def safety_state(self) -> dict[str, Any]:
        return {"state": "ok", "estop": False, "faults": []}

    def loop_progress(self) -> dict[str, Any]:
        return {"state": "ok", "reasons": []}


@pytest.fixture
async def client(tmp_path: Path) -> AsyncIterator[httpx.AsyncClient]:
    engine, factory = db.open_database(f"sqlite:///{tmp_path / 'api.db'}")
    app = FastAPI()
    api_errors.install(app)
    app.state.token = TOKEN
    app.state.runtime = None  # no loop: sessions are "sim"
    app.state.session_factory = factory
    service = ExperimentService(factory, lambda: AutoContactStation(service), tick_s=0.005)
    app.state.experiments = service
    app.include_router(exp_api.router)
    app.include_router(subject_api.router)
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
        yield c
    await service.close()
    engine.dispose()


pytestmark = pytest.mark.anyio


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


async def make_session(c: httpx.AsyncClient, definition: dict[str, Any] = DEF) -> dict[str, Any]:
    subj = await c.post("/api/subjects", json={"code": f"S{len(definition)}x"}, headers=AUTH)
    if subj.status_code == 409:
        subj_id = (await c.get("/api/subjects", headers=AUTH)).json()[0]["id"]
    else:
        subj_id = subj.json()["id"]
    proto = (await c.post("/api/protocols", json={"definition": definition}, headers=AUTH)).json()
    r = await c.post(
        "/api/sessions",
        json={"subject_id": subj_id, "protocol_id": proto["id"], "seed": 1},
        headers=AUTH,
    )
    assert r.status_code == 201, r.text
    return {**r.json(), "protocol": proto}


async def test_every_experimenter_route_needs_the_token(client: httpx.AsyncClient) -> None:
    session = await make_session(client)
    code = session["join_code"]
    routes = [
        ("GET", "/api/subjects"),
        ("POST", "/api/subjects"),
        ("GET", "/api/protocols"),
        ("POST", "/api/protocols"),
        ("GET", "/api/sessions"),
        ("POST", "/api/sessions"),
        ("GET", f"/api/sessions/{session['id']}"),
        ("POST", f"/api/sessions/{session['id']}/start"),
        ("POST", f"/api/sessions/{session['id']}/abort"),
        ("GET", f"/api/sessions/{session['id']}/export?format=csv"),
        ("GET", f"/api/sessions/{session['id']}/trials"),
        ("GET", "/api/trials/1/samples"),
        ("GET", f"/api/sessions/{session['id']}/report"),
    ]
    for method, path in routes:
        for headers in ({}, {"Authorization": f"Bearer {code}"}):  # the join code is no key
            r = await client.request(method, path, headers=headers, json={})
            assert r.status_code == 401, (method, path, r.status_code)


async def test_crud_conflicts_and_validation(client: httpx.AsyncClient) -> None:
    r = await client.post("/api/subjects", json={"code": "P01", "consent": True}, headers=AUTH)
    assert r.status_code == 201 and r.json()["consent_at"] is not None
    assert (
        await client.post("/api/subjects", json={"code": "P01"}, headers=AUTH)
    ).status_code == 409
    r = await client.post("/api/subjects", json={"code": "P02", "age": 30}, headers=AUTH)
    assert r.status_code == 422 and "age" in r.text
    bad = await client.post(
        "/api/protocols", json={"definition": {**DEF, "items": [DEF["items"][0]]}}, headers=AUTH
    )
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"][:2] == ["body", "definition"]
    assert bad.json()["detail"][0]["loc"][-1] == "items"
    yaml_text = "kind: method_of_limits\nname: qst\nramp_rate_c_per_s: 1.5\n"
    r = await client.post("/api/protocols", json={"definition_text": yaml_text}, headers=AUTH)
    assert r.status_code == 201 and r.json()["definition"]["ramp_rate_c_per_s"] == 1.5
    r2 = await client.post("/api/protocols", json={"definition_text": yaml_text}, headers=AUTH)
    assert r2.json()["version"] == 2
    r = await client.put(
        f"/api/protocols/{r2.json()['id']}",
        json={"definition_text": yaml_text.replace("1.5", "2")},
        headers=AUTH,
    )
    assert r.status_code == 200 and r.json()["definition"]["ramp_rate_c_per_s"] == 2
    schema = (await client.get("/api/protocols/schema", headers=AUTH)).json()
    assert "method_of_limits" in str(schema)
    session = await make_session(client)
    r = await client.delete(f"/api/protocols/{session['protocol']['id']}", headers=AUTH)
    assert r.status_code == 409
    r = await client.delete(f"/api/subjects/{session['subject_id']}", headers=AUTH)
    assert r.status_code == 409
    # A body field naming a row that does not exist is a 422 naming that field (docs/api.md).
    r = await client.post("/api/sessions", json={"subject_id": 999, "protocol_id": 1}, headers=AUTH)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "subject_id"]


async def test_subject_runs_a_session_over_http(client: httpx.AsyncClient) -> None:
    session = await make_session(client)
    sid, code = session["id"], session["join_code"]
    assert (await client.get("/api/subject/AAAAAAAA")).status_code == 404
    assert (await client.get("/api/subject/short")).status_code == 404
    first = (await client.get(f"/api/subject/{code.lower()}")).json()
    assert first["type"] == "wait"
    r = await client.post(f"/api/sessions/{sid}/start", headers=AUTH)
    assert r.status_code == 200 and r.json()["state"] == "running"
    assert (await client.post(f"/api/sessions/{sid}/start", headers=AUTH)).status_code == 409
    other = await make_session(client)
    r = await client.post(f"/api/sessions/{other['id']}/start", headers=AUTH)
    assert r.status_code == 409 and "one at a time" in r.text
    r = await client.put(
        f"/api/protocols/{session['protocol']['id']}", json={"definition": DEF}, headers=AUTH
    )
    assert r.status_code == 409  # used: immutable
    version, answered = 0, 0
    for _ in range(200):
        msg = (
            await client.get(f"/api/subject/{code}/next", params={"after": version, "timeout": 2})
        ).json()
        version = msg["version"]
        assert set(msg) <= {
            "type",
            "version",
            "prompt_id",
            "question",
            "choices",
            "confidence",
            "trial_number",
            "message",
        }
        if msg["type"] == "done":
            break
        if msg["type"] != "prompt":
            continue
        assert [c["value"] for c in msg["choices"]] == ["metal", "wood"]
        bad = await client.post(
            f"/api/subject/{code}/answer", json={"prompt_id": msg["prompt_id"], "answer": "plastic"}
        )
        assert bad.status_code == 422
        bad = await client.post(
            f"/api/subject/{code}/answer",
            json={"prompt_id": msg["prompt_id"], "answer": "metal", "confidence": 7},
        )
        assert bad.status_code == 422
        ok = await client.post(
            f"/api/subject/{code}/answer",
            json={
                "prompt_id": msg["prompt_id"],
                "answer": "metal",
                "reaction_time_s": 0.4,
                "confidence": 4,
            },
        )
        assert ok.status_code == 200, ok.text
        again = await client.post(
            f"/api/subject/{code}/answer", json={"prompt_id": msg["prompt_id"], "answer": "wood"}
        )
        assert again.status_code == 409
        answered += 1
    assert answered == 4
    detail = (await client.get(f"/api/sessions/{sid}", headers=AUTH)).json()
    assert detail["state"] == "complete"
    report = (await client.get(f"/api/sessions/{sid}/report", headers=AUTH)).json()
    assert report["confusion"]["labels"] == ["metal", "wood"]
    assert report["confusion"]["matrix"] == [[2, 0], [2, 0]]  # always answered "metal"
    assert report["percent_correct"]["metal"]["p"] == 1.0
    assert report["percent_correct"]["wood"]["p"] == 0.0
    csv = await client.get(f"/api/sessions/{sid}/export", params={"format": "csv"}, headers=AUTH)
    assert csv.status_code == 200 and csv.text.count("\n") == 5
    assert (await client.get("/api/sessions/999/export", headers=AUTH)).status_code == 404
    trials = (await client.get(f"/api/sessions/{sid}/trials", headers=AUTH)).json()
    assert all(t["response"]["answer"] == "metal" for t in trials)
    r = await client.get(f"/api/trials/{trials[0]['id']}/samples", headers=AUTH)
    assert r.status_code == 404  # the double records nothing
    assert (await client.post(f"/api/sessions/{sid}/pause", headers=AUTH)).status_code == 409


async def test_abort_tells_the_subject(client: httpx.AsyncClient) -> None:
    session = await make_session(client)
    sid, code = session["id"], session["join_code"]
    await client.post(f"/api/sessions/{sid}/start", headers=AUTH)
    r = await client.post(f"/api/sessions/{sid}/abort", json={"reason": "test"}, headers=AUTH)
    assert r.status_code == 200 and r.json()["state"] == "aborted"
    assert (await client.get(f"/api/subject/{code}")).json()["type"] == "done"
    events = (await client.get(f"/api/sessions/{sid}/events?kind=action", headers=AUTH)).json()
    assert [e["name"] for e in events] == ["start", "abort"] and events[1]["message"] == "test"


STAIRS = {
    "kind": "staircase",
    "name": "stairs",
    "timing": {"stimulus_window_s": 0.02, "iti_s": 0.01, "interval_gap_s": 0.0},
    "template": {"type": "virtual", "material": "pine", "effusivity": 100.0},
    "reference": {"type": "virtual", "effusivity": 20.0},
    # issue 14 item 7: 100 -> 50 -> 0 in steps of 50 killed the session
    "staircases": [{"name": "s", "start_val": 100.0, "step_sizes": [50.0], "n_reversals": 20}],
}


async def _answer_right(client: httpx.AsyncClient, sid: int, n: int) -> list[dict[str, Any]]:
    """Enter `n` right answers on the subject's behalf as their prompts open; the answers."""
    out: list[dict[str, Any]] = []
    for _ in range(2000):
        if len(out) == n:
            return out
        live = (await client.get(f"/api/sessions/{sid}/live", headers=AUTH)).json()
        trial = live["trial"]
        if live["state"] != "running" or trial is None or trial["state"] != "response":
            await asyncio.sleep(0.005)
            continue
        r = await client.post(
            f"/api/sessions/{sid}/answer", json={"answer": trial["correct_answer"]}, headers=AUTH
        )
        assert r.status_code == 200, r.text
        out.append(r.json())
    raise AssertionError(f"only {len(out)} of {n} prompts came")


async def test_a_staircase_that_would_leave_the_range_is_clipped_and_keeps_running(
    client: httpx.AsyncClient,
) -> None:
    bad = {**STAIRS, "staircases": [{**STAIRS["staircases"][0], "step_sizes": [-5.0]}]}
    r = await client.post("/api/protocols", json={"definition": bad}, headers=AUTH)
    assert r.status_code == 422 and "step_sizes" in r.json()["detail"][0]["loc"], r.text
    session = await make_session(client, STAIRS)
    stored = session["protocol"]["definition"]["staircases"][0]
    assert (stored["min_val"], stored["max_val"]) == (10.0, 100_000.0)  # says where it clips
    sid = session["id"]
    assert (await client.post(f"/api/sessions/{sid}/start", headers=AUTH)).status_code == 200
    answers = await _answer_right(client, sid, 5)
    # item 19: the experimenter's answer is {accepted, trial_index}, as docs/api.md says
    assert all(set(a) == {"accepted", "trial_index"} and a["accepted"] for a in answers)
    trials = (await client.get(f"/api/sessions/{sid}/trials", headers=AUTH)).json()
    levels = [t["intensity"] for t in trials if t["response"]]
    assert levels[:4] == [100.0, 50.0, 10.0, 10.0], levels
    live = (await client.get(f"/api/sessions/{sid}", headers=AUTH)).json()
    assert live["state"] == "running" and live["live"]["error"] is None

    # item 18: the report's thresholds are live, and a level answered 1/1 has a d' above 0
    report = (await client.get(f"/api/sessions/{sid}/report", headers=AUTH)).json()
    assert report["adaptive_live"] is True
    handler = report["adaptive"][0]["handlers"]["s"]
    assert handler["intensities"][:4] == [100.0, 50.0, 10.0, 10.0]
    assert report["percent_correct"]["100"] == {**report["percent_correct"]["100"], "n": 1}
    assert report["dprime"]["100"] == pytest.approx(0.9539, abs=1e-3)  # log-linear: z(0.75)*√2

    # item 18: restarting the running session says so (not "one at a time per station")
    r = await client.post(f"/api/sessions/{sid}/start", headers=AUTH)
    assert r.status_code == 409 and "already running" in r.text and "one at a time" not in r.text
    await client.post(f"/api/sessions/{sid}/abort", headers=AUTH)
