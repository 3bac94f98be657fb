"""A clipped stimulus is visible: in the console at once, in the report and in the trial's export
(issue 15 item 4), in headless Chromium against the real server.

A virtual aluminum block at 48 C under the experiments' default coupling (flux-temperature)
drives the display toward the object's temperature; near the display's 43 C limit the
supervisor's fade-out clips the rendering (`teletherm simulate --coupling flux-temperature
--material aluminum --object-temp 48 --contact-at 1 --duration 4 --rate 200 --json`: one
`limited` stretch of ~0.5 s starting ~2 s into the contact), so a 4 s stimulus window is clipped.
"""

from __future__ import annotations

import csv
import io
import time
import urllib.request
from typing import Any

import pytest

from tests.web.conftest import Server, told_on_failure

pytestmark = pytest.mark.browser

PROTOCOL = {
    "name": "browser-test clipped stimulus",
    "kind": "identification",
    "timing": {"stimulus_window_s": 4.0, "iti_s": 0.0},
    "prompt": {"question": "Which material?"},
    "items": [
        {
            "answer": "metal",
            "stimulus": {"type": "virtual", "material": "aluminum", "temp_c": 48.0},
            "repetitions": 1,
        },
        {  # a second answer the protocol needs; not presented (a hot block is enough)
            "answer": "wood",
            "stimulus": {"type": "virtual", "material": "pine", "temp_c": 30.0},
            "repetitions": 1,
        },
    ],
    "design": {"randomize": False},
}


@pytest.fixture
def server(session_station: Server) -> Server:
    """The 200 Hz session station (tests/web/conftest.py)."""
    return session_station


def _answer_all(server: Server, code: str, deadline_s: float = 90.0) -> None:
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        msg = server.request("GET", f"/api/subject/{code}", auth=False)
        if msg["type"] == "done":
            return
        if msg["type"] == "prompt":
            body = {"prompt_id": msg["prompt_id"], "answer": "metal", "reaction_time_s": 0.4}
            server.request("POST", f"/api/subject/{code}/answer", body, auth=False)
        time.sleep(0.05)  # the poll's interval, not a wait for a condition
    raise AssertionError("the session did not finish in time")


def _export_rows(server: Server, session_id: int) -> list[dict[str, str]]:
    req = urllib.request.Request(f"{server.base_url}/api/sessions/{session_id}/export?format=csv")
    req.add_header("Authorization", f"Bearer {server.token}")
    with urllib.request.urlopen(req, timeout=30) as res:
        return list(csv.DictReader(io.StringIO(res.read().decode())))


def test_a_clipped_stimulus_is_shown_flagged_and_exported(
    console_100hz: Any, server: Server, safe_reset: None
) -> None:
    session = server.new_session(PROTOCOL, "SCLIP1")
    sid = session["id"]
    page = console_100hz
    with told_on_failure(server, sid):
        page.click("button[data-tab=session]")
        page.evaluate(f"window.teletherm.selectSession({sid})")
        server.request("POST", f"/api/sessions/{sid}/start", {})
        # the console says so while the stimulus is on, from the loop's own `limited` event
        page.wait_for_selector("[data-testid=limited-note]:not([hidden])", timeout=60_000)
        note = page.text_content("[data-testid=limited-note]") or ""
        assert "clipped" in note and "fade_out" in note, note
        _answer_all(server, session["join_code"])

        trial, _pine = server.request("GET", f"/api/sessions/{sid}/trials")
        events = server.request("GET", f"/api/sessions/{sid}/events?kind=limited")
        items = events.get("items", events) if isinstance(events, dict) else events
        assert trial["metrics"].get("limited_events", 0) >= 1, (trial, _pine, items)
        assert trial["metrics"]["limited_s"] > 0.0, (trial, items)
        assert any(e["trial_id"] == trial["id"] and e["name"] == "fade_out" for e in items)

        row = _export_rows(server, sid)[0]
        assert int(row["limited_events"]) == trial["metrics"]["limited_events"]
        assert float(row["limited_s"]) == pytest.approx(trial["metrics"]["limited_s"])

        report = server.request("GET", f"/api/sessions/{sid}/report")
        assert [t["trial_id"] for t in report["limited_trials"]] == [trial["id"]]
        page.click("button[data-tab=report]")
        page.wait_for_function(f"document.body.dataset.reportSession === '{sid}'", timeout=45_000)
        page.wait_for_selector("#report-trials tbody tr.clipped [data-testid=clipped]")
        assert "clipped trials" in (page.text_content("[data-testid=report-summary]") or "")
