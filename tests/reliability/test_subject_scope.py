"""The subject's scope: one session's current prompt, nothing else (real server process).

A subject holds only the session's join code. With it — as a path, a query, a bearer token or a
cookie — every experimenter route (enumerated from the app, as in test_security) refuses; the
subject routes answer only for their own session; another session's prompt cannot be answered
with this code; and join codes are unguessable (8 symbols of a 31-symbol alphabet drawn with
`secrets`, ~40 bits: 4e11 guesses on average) and stop working when replaced or expired.
"""

from __future__ import annotations

import datetime as dt
import math
import time
from typing import Any

import httpx
import pytest

from tests.reliability.test_security import PUBLIC, _app_routes, _fill
from tests.support.server import ServerProcess
from tests.support.station import start_session, tend
from tests.support.wait import wait_until

PROTOCOL = {
    "kind": "nafc",
    "timing": {"stimulus_window_s": 0.2, "iti_s": 0.1, "interval_gap_s": 0.1},
    "conditions": [
        {
            "name": "cu-oak",
            "target": {"type": "virtual", "material": "copper", "temp_c": 24},
            "foils": [{"type": "virtual", "material": "oak", "temp_c": 24}],
            "repetitions": 3,
        }
    ],
}


def _session(server: ServerProcess, name: str) -> dict[str, Any]:
    with server.client() as api:
        subject = api.post("/api/subjects", json={"code": f"S-{name}-{time.monotonic_ns()}"})
        proto = api.post(
            "/api/protocols", json={"definition": {**PROTOCOL, "name": f"{name}-{time.time_ns()}"}}
        )
        assert subject.status_code == 201 and proto.status_code == 201, (subject.text, proto.text)
        r = api.post(
            "/api/sessions",
            json={"subject_id": subject.json()["id"], "protocol_id": proto.json()["id"]},
        )
        assert r.status_code == 201, r.text
        return dict(r.json())


def _subject_routes(path: str) -> bool:
    return path.startswith("/api/subject/") or path.startswith("/ws/subject/")


def test_the_join_code_opens_no_experimenter_route(shared_server, tmp_path) -> None:
    session = _session(shared_server, "scope")
    code = session["join_code"]
    http, _ws = _app_routes(tmp_path)
    as_credentials = {
        "bearer": {"Authorization": f"Bearer {code}"},
        "cookie": {"Cookie": f"teletherm_login={code}"},
    }
    failures = []
    with httpx.Client(base_url=shared_server.base, timeout=10) as client:
        for method, path in http:
            if (method, path) in PUBLIC or _subject_routes(path) or path.endswith("/estop"):
                continue
            url = _fill(path).replace("999999", str(session["id"]))
            for label, headers in as_credentials.items():
                r = client.request(method, url, headers=headers, params={"code": code}, json={})
                if r.status_code not in (401, 403) and not (
                    not path.startswith("/api/") and r.status_code in (302, 303, 307)
                ):
                    failures.append(f"{method} {path} [{label}] -> {r.status_code}")
    assert not failures, "the subject's code opened:\n" + "\n".join(failures)


def test_subject_sees_only_its_own_prompt_and_cannot_answer_another_session(
    shared_server,
) -> None:
    mine, other = _session(shared_server, "mine"), _session(shared_server, "other")
    base = shared_server.base
    with shared_server.client() as api:
        # The shared server's 1 kHz SCHED_OTHER loop may have latched `loop_overrun` on a busy
        # machine (a start is then a 409): started, and held trials tended, as an operator would.
        start_session(shared_server, other["id"])
        try:
            # the other session's prompt, as its own subject sees it
            def other_prompt() -> dict[str, Any] | None:
                msg = httpx.get(f"{base}/api/subject/{other['join_code']}", timeout=10).json()
                if msg["type"] == "prompt":
                    return dict(msg)
                tend(shared_server, other["id"])
                return None

            prompt = wait_until(other_prompt, what="the other session's prompt")
            # my code sees my session (not started: wait), never the other's prompt
            mine_msg = httpx.get(f"{base}/api/subject/{mine['join_code']}", timeout=10).json()
            assert mine_msg["type"] == "wait"
            assert prompt["prompt_id"] not in str(mine_msg)
            # answering the other session's prompt with my code is refused, and not stored
            r = httpx.post(
                f"{base}/api/subject/{mine['join_code']}/answer",
                json={"prompt_id": prompt["prompt_id"], "answer": "1"},
                timeout=10,
            )
            assert r.status_code in (404, 409, 422), r.text
            trials = api.get(f"/api/sessions/{other['id']}/trials").json()
            assert not any(t.get("response") for t in trials), "a foreign answer was stored"
            # a wrong code is a 404 that says nothing
            bad = httpx.get(f"{base}/api/subject/ZZZZZZZZ", timeout=10)
            assert bad.status_code == 404
        finally:
            api.post(f"/api/sessions/{other['id']}/abort", json={"reason": "test over"})


def test_join_codes_come_from_secrets(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every character of a join code is drawn by `secrets` (the OS's CSPRNG), not `random`."""
    import secrets

    from server.experiments import service

    drawn: list[str] = []
    real_choice = secrets.choice

    def choice(seq: str) -> str:
        assert seq == service.JOIN_ALPHABET
        drawn.append(real_choice(seq))
        return drawn[-1]

    monkeypatch.setattr(service.secrets, "choice", choice)
    code = service.new_join_code()
    assert code == "".join(drawn) and len(drawn) == service.JOIN_LENGTH


def test_join_codes_are_unguessable_and_expire(shared_server) -> None:
    from server.experiments import service

    sessions = [_session(shared_server, f"code{i}") for i in range(4)]
    codes = [s["join_code"] for s in sessions]
    assert len(set(codes)) == len(codes)
    for code in codes:
        assert len(code) == service.JOIN_LENGTH
        assert all(c in service.JOIN_ALPHABET for c in code)
    bits = service.JOIN_LENGTH * math.log2(len(service.JOIN_ALPHABET))
    assert bits >= 39, f"join codes carry only {bits:.1f} bits"
    # expiry is set and bounded
    now = dt.datetime.now(dt.UTC)
    for s in sessions:
        expires = dt.datetime.fromisoformat(s["join_expires_at"].replace("Z", "+00:00"))
        if expires.tzinfo is None:
            expires = expires.replace(tzinfo=dt.UTC)
        assert now < expires <= now + dt.timedelta(hours=12, minutes=5), expires
    # a replaced code stops working at once
    first = sessions[0]
    with shared_server.client() as api:
        r = api.post(f"/api/sessions/{first['id']}/join-code")
        assert r.status_code == 200, r.text
        new_code = r.json()["join_code"]
    assert new_code != first["join_code"]
    assert httpx.get(f"{shared_server.base}/api/subject/{first['join_code']}").status_code == 404
    assert httpx.get(f"{shared_server.base}/api/subject/{new_code}").status_code == 200
    # an ended session's code expires within minutes, not hours
    second = sessions[1]
    with shared_server.client() as api:
        api.post(f"/api/sessions/{second['id']}/start")
        api.post(f"/api/sessions/{second['id']}/abort", json={"reason": "test over"})
        row = api.get(f"/api/sessions/{second['id']}").json()
    expires = dt.datetime.fromisoformat(str(row["join_expires_at"]).replace("Z", "+00:00"))
    if expires.tzinfo is None:
        expires = expires.replace(tzinfo=dt.UTC)
    assert expires <= dt.datetime.now(dt.UTC) + dt.timedelta(minutes=11), expires
