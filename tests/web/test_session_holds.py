"""The console shows a held session and a stalled loop (issue 14 items 1 and 3), in headless
Chromium against the real server: the e-stop during a trial puts up the session's hold banner
(why, and what to do), Resume is refused until the reset and then clears it; a control process
stopped with SIGSTOP puts up the stall banner and the loop badge says STALLED."""

from __future__ import annotations

import os
import signal
from typing import Any

import pytest

from tests.web.conftest import Server, told_on_failure

pytestmark = pytest.mark.browser


@pytest.fixture
def server(session_station: Server) -> Server:
    """This module's sessions run on the 200 Hz station (tests/web/conftest.py)."""
    return session_station


PROTOCOL = {
    "name": "browser-test holds",
    "kind": "nafc",
    "timing": {"stimulus_window_s": 5.0, "iti_s": 0.0, "interval_gap_s": 0.2},
    "conditions": [
        {
            "name": "copper-vs-cork",
            "target": {"type": "virtual", "material": "copper", "temp_c": 23.0},
            "foils": [{"type": "virtual", "material": "cork", "temp_c": 23.0}],
            "repetitions": 2,
        }
    ],
}


def _select(page: Any, session: dict[str, Any]) -> None:
    page.click("button[data-tab=session]")
    page.evaluate(
        f"window.teletherm.selectSession && window.teletherm.selectSession({session['id']})"
    )
    code = session["join_code"]
    page.wait_for_function(
        f"document.querySelector('[data-testid=join-code]').textContent === '{code}'"
    )


def test_the_console_shows_a_safety_hold_and_resumes_after_the_reset(
    console_100hz: Any, server: Server, safe_reset: None
) -> None:
    page = console_100hz
    session = server.new_session(PROTOCOL, "SHOLD1", consent=False)
    with told_on_failure(server, session["id"]):
        _hold_and_resume(page, server, session)


def _hold_and_resume(page: Any, server: Server, session: dict[str, Any]) -> None:
    _select(page, session)
    page.click("[data-testid=trial-start]")
    page.wait_for_function(
        "document.querySelector('[data-testid=trial-state]').textContent.includes('stimulus')"
    )
    server.request("POST", "/api/control/estop", {"reason": "browser test"})
    page.wait_for_selector("[data-testid=session-hold]:not([hidden])")
    text = page.text_content("[data-testid=session-hold]") or ""
    assert "PAUSED" in text and "estop" in text and "presented again" in text, text
    assert "Reset" in text
    page.click("#trial-resume")  # refused: the e-stop is still engaged
    page.wait_for_function("document.querySelector('#run-answer').textContent.includes('e-stop')")
    assert page.is_visible("[data-testid=session-hold]")
    server.request("POST", "/api/control/reset", {})
    page.click("#trial-resume")
    page.wait_for_selector("[data-testid=session-hold]", state="hidden")
    server.request("POST", f"/api/sessions/{session['id']}/abort", {})


def test_the_console_shows_a_stalled_loop(
    console_100hz: Any, server: Server, safe_reset: None
) -> None:
    page = console_100hz
    pid = int(server.request("GET", "/api/health")["loop"]["pid"])
    os.kill(pid, signal.SIGSTOP)
    try:
        with told_on_failure(server):
            page.wait_for_selector("[data-testid=stall-banner]:not([hidden])", timeout=60_000)
            assert "STALLED" in (page.text_content("[data-testid=stall-banner]") or "")
            assert "STALLED" in (page.text_content("#loop-badge") or "")
    finally:
        os.kill(pid, signal.SIGCONT)
    with told_on_failure(server):
        page.wait_for_selector("[data-testid=stall-banner]", state="hidden", timeout=60_000)
