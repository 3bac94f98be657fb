"""A session run from the console to the subject page and back, the report, and the subject
page's blindness to the stimulus (issue 7), in headless Chromium against the real server.

The protocol is a two-interval forced choice between two virtual objects (copper vs cork at
23 C: "which felt colder?"), so the simulator presents every stimulus and no one has to place
anything. The subject page runs in its own browser context (a tablet: no experimenter cookie);
everything it receives — HTTP bodies and websocket frames — and its final DOM are searched for
any word that would reveal the stimulus or the telemetry.
"""

from __future__ import annotations

import contextlib
import json
import re
from typing import Any

import pytest

from drivers.sim.materials import MATERIALS
from tests.web.conftest import Server, station_story

pytestmark = pytest.mark.browser


@pytest.fixture
def server(session_station: Server) -> Server:
    """This module's sessions run on the 200 Hz station (tests/web/conftest.py)."""
    return session_station


PROTOCOL = {
    "name": "browser-test 2AFC",
    "kind": "nafc",
    "description": "copper vs cork, virtual objects",
    "timing": {"stimulus_window_s": 0.3, "iti_s": 0.0, "interval_gap_s": 0.2},
    "design": {"randomize": True},
    "prompt": {
        "question": "Which felt colder?",
        "confidence": {"min": 1, "max": 4, "min_label": "guess", "max_label": "sure"},
    },
    "conditions": [
        {
            "name": "copper-vs-cork",
            "target": {"type": "virtual", "material": "copper", "temp_c": 23.0},
            "foils": [{"type": "virtual", "material": "cork", "temp_c": 23.0}],
            "repetitions": 2,
        }
    ],
}

#: Words and patterns that must never reach the subject page: every catalogue material, the
#: stimulus fields, the telemetry columns, temperatures.
FORBIDDEN = [
    *MATERIALS,
    "effusivity",
    "identification",  # the machine's guess at the stimulus (console/identify.js)
    "candidates",
    "temp_c",
    "T_display",
    "T_robot",
    "phi_master",
    "phi_slave",
    "stimulus",
    "correct_answer",
    "condition",
    "virtual",
    "°C",
]
TEMPERATURE = re.compile(r"\b[1-4]\d(\.\d+)?\s*(°|C\b)")


def _protocol_id(server: Server) -> int:
    created = server.request("POST", "/api/protocols", {"definition": PROTOCOL})
    return int(created["id"])


class Recorder:
    """Everything one page received: response bodies and websocket frames, and what it asked."""

    def __init__(self, page: Any) -> None:
        self.responses: list[Any] = []
        self.frames: list[str] = []
        self.urls: list[str] = []
        self.sockets: list[str] = []
        page.on("response", self._response)
        page.on("websocket", self._socket)

    def _response(self, response: Any) -> None:
        self.urls.append(response.url)
        self.responses.append(response)

    @property
    def bodies(self) -> list[str]:
        out = []
        for r in self.responses:
            with contextlib.suppress(Exception):  # a redirect has no body
                out.append(r.text())
        return out

    def _socket(self, ws: Any) -> None:
        self.sockets.append(ws.url)
        ws.on("framereceived", lambda payload: self.frames.append(str(payload)))


def _run_one_trial(server: Server, subject: Any, answer_index: int) -> None:
    """Wait for the prompt on the subject page and answer it (choice by key, confidence by tap)."""
    try:
        subject.wait_for_selector("#ask:not([hidden])", timeout=30_000)
    except Exception as exc:
        raise AssertionError(f"no prompt on the subject page: {station_story(server)}") from exc
    subject.keyboard.press(str(answer_index + 1))
    subject.wait_for_selector("#confidence:not([hidden])")
    subject.click("#confidence-choices button:nth-child(3)")
    subject.wait_for_selector("#wait:not([hidden]), #done:not([hidden])")


def test_session_console_to_subject_and_back(
    console_100hz: Any, browser: Any, server: Server, safe_reset: None
) -> None:
    protocol_id = _protocol_id(server)
    page = console_100hz
    page.click("button[data-tab=session]")
    page.fill("#subject-code", "SBROWSER1")
    page.click("#subject-form button[type=submit]")
    page.wait_for_function(
        "document.querySelector('#session-answer').textContent.includes('SBROWSER1')"
    )
    page.select_option("#session-protocol", str(protocol_id))
    page.click("[data-testid=create-session]")
    page.wait_for_function(
        "/^[A-Z0-9]{8}$/.test(document.querySelector('[data-testid=join-code]').textContent)"
    )
    code = page.text_content("[data-testid=join-code]")
    assert code
    qr_text = page.get_attribute("[data-testid=qr]", "data-text")
    assert qr_text == f"{server.base_url}/s/{code}"
    assert page.locator("[data-testid=qr] svg path").count() == 1

    # The subject's tablet: its own context, no experimenter cookie, joins through the QR URL.
    tablet = browser.new_context(viewport={"width": 1024, "height": 768})
    tablet.set_default_timeout(30_000)
    try:
        subject = tablet.new_page()
        seen = Recorder(subject)
        subject.goto(qr_text)
        subject.wait_for_selector("#wait:not([hidden])")

        page.click("[data-testid=trial-start]")
        n_trials = 2
        for k in range(n_trials):
            _run_one_trial(server, subject, answer_index=k % 2)
            # ... and the console shows the answer arrive.
            page.wait_for_function(
                f"document.querySelectorAll('[data-testid=answers] tbody tr').length >= {k + 1}",
                timeout=30_000,
            )
        subject.wait_for_selector("#done:not([hidden])", timeout=30_000)
        page.wait_for_function(
            "document.querySelector('[data-testid=trial-state]').textContent.startsWith('complete')",
            timeout=30_000,
        )
        rows = page.locator("[data-testid=answers] tbody tr")
        assert rows.count() == n_trials
        # The console (experimenter side) does name the stimuli.
        assert "copper" in (page.text_content("[data-testid=answers]") or "")

        # -- the subject page never held anything that reveals the stimulus ----------------
        dom = subject.evaluate("document.documentElement.outerHTML")
        storage = subject.evaluate("JSON.stringify(sessionStorage) + JSON.stringify(localStorage)")
        received = "\n".join([dom, storage, *seen.bodies, *seen.frames])
        # Case-sensitive: the server spells these in lower case; join codes are upper case.
        leaks = [w for w in FORBIDDEN if w in received]
        assert not leaks, f"the subject page received {leaks}"
        assert not TEMPERATURE.search(dom), TEMPERATURE.search(dom)
        # It never asked for telemetry or any experimenter endpoint.
        assert not any("/ws/telemetry" in u for u in seen.sockets)
        asked = [u.split(server.base_url, 1)[-1] for u in seen.urls]
        allowed = ("/s/", "/assets/", "/api/subject")
        assert all(a.startswith(allowed) for a in asked), asked
        # The prompts really did arrive (the check above is not vacuous).
        assert any("Which felt colder?" in b for b in seen.bodies + seen.frames)
        # And it cannot reach the telemetry even if it tried: no experimenter cookie.
        status = subject.evaluate("fetch('/api/control').then(r => r.status)")
        assert status == 401
    finally:
        tablet.close()

    # -- the report ------------------------------------------------------------------------
    page.click("button[data-tab=report]")
    page.wait_for_function(
        "document.querySelector('[data-testid=report-summary]')"
        ".textContent.includes('percent correct')",
        timeout=45_000,
    )
    summary = page.text_content("[data-testid=report-summary]") or ""
    trials = server.request("GET", f"/api/sessions/{_session_id(page)}/trials")
    items = trials.get("items", trials) if isinstance(trials, dict) else trials
    correct = sum(1 for t in items if t.get("response") and t["response"].get("correct"))
    expected_pc = 100.0 * correct / n_trials
    assert f"{expected_pc:.1f} %" in summary, summary
    assert f"{n_trials} / {n_trials}" in summary
    # The confusion matrix is drawn (non-blank canvas) and the trial table lists every trial.
    painted = page.evaluate(
        "(() => { const c = document.querySelector('[data-testid=confusion]');"
        " const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;"
        " let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i]) n++; return n; })()"
    )
    assert painted > 1000
    assert page.locator("#report-trials tbody tr").count() == n_trials
    # Export links point at the server's export endpoint, and the CSV has one row per trial.
    href = page.get_attribute("#exports a[data-format=csv]", "href")
    assert href and "/export?format=csv" in href
    csv_text = page.evaluate(f"fetch({json.dumps(href)}).then(r => r.text())")
    assert len([ln for ln in csv_text.strip().splitlines() if ln]) == n_trials + 1


def _session_id(page: Any) -> int:
    return int(page.evaluate("window.teletherm.currentSession()"))
