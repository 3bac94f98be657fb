"""The session report in the console for a method-of-constant-stimuli session (issue 7).

A scripted observer answers a 2AFC constant-stimuli protocol (virtual objects of five
effusivities against a 1,000 W s^0.5 m^-2 K^-1 reference) through the subject's real REST
endpoints; the console's Report tab must then show what the server's analysis says — percent
correct from the stored answers, the psychometric points and the fitted curve's parameters, a
trial table — and replay a stored trial's samples on the plots.
"""

from __future__ import annotations

import time
from typing import Any

import pytest

from tests.web.conftest import Server, station_story

pytestmark = pytest.mark.browser


@pytest.fixture
def server(session_station: Server) -> Server:
    """This module's sessions run on the 200 Hz station (tests/web/conftest.py)."""
    return session_station


LEVELS = [300.0, 1000.0, 3000.0, 10000.0, 30000.0]
PROTOCOL = {
    "name": "browser-test constant stimuli",
    "kind": "constant_stimuli",
    "timing": {"stimulus_window_s": 0.2, "iti_s": 0.0, "interval_gap_s": 0.1},
    "prompt": {"question": "Which felt colder?"},
    "parameter": "effusivity",
    "template": {"type": "virtual", "material": "glass", "temp_c": 23.0},
    "reference": {"type": "virtual", "effusivity": 1000.0, "temp_c": 23.0},
    "correct_if": "higher",
    "levels": LEVELS,
    "repetitions": 2,
}
DEADLINE_S = 60.0


def _observer(server: Server, session_id: int, code: str) -> None:
    """Answer every prompt: right for the three highest levels, wrong/right alternately below."""
    wrong_next = True
    t_end = time.monotonic() + DEADLINE_S
    while time.monotonic() < t_end:
        msg = server.request("GET", f"/api/subject/{code}", auth=False)
        if msg["type"] == "done":
            return
        if msg["type"] != "prompt":
            time.sleep(0.05)
            continue
        live = server.request("GET", f"/api/sessions/{session_id}/live")
        trial = live["trial"]
        level = next(
            t["intensity"]
            for t in server.request("GET", f"/api/sessions/{session_id}/trials")
            if t["id"] == trial["id"]
        )
        right = trial["correct_answer"]
        wrong = "1" if right == "2" else "2"
        if level >= 3000.0:
            answer = right
        else:
            answer = wrong if wrong_next else right
            wrong_next = not wrong_next
        server.request(
            "POST",
            f"/api/subject/{code}/answer",
            {"prompt_id": msg["prompt_id"], "answer": answer, "reaction_time_s": 0.5},
            auth=False,
        )
    story = station_story(server, session_id)
    raise AssertionError(f"the session did not finish in time:\n{story}\n{server.log()}")


def test_report_of_a_constant_stimuli_session(console_100hz: Any, server: Server) -> None:
    session = server.new_session(PROTOCOL, "SREPORT1")
    sid = session["id"]
    server.request("POST", f"/api/sessions/{sid}/start", {})
    _observer(server, sid, session["join_code"])
    report = server.request("GET", f"/api/sessions/{sid}/report")
    trials = server.request("GET", f"/api/sessions/{sid}/trials")
    n = len(LEVELS) * 2
    assert len(trials) == n

    page = console_100hz
    page.click("button[data-tab=report]")
    # The Report tab opens on the newest session: this one.
    # (the server's report fits the psychometric function with a 100-sample bootstrap: on a
    # loaded machine that takes a while)
    page.wait_for_function(f"document.body.dataset.reportSession === '{sid}'", timeout=45_000)
    summary = page.text_content("[data-testid=report-summary]") or ""
    # Percent correct, counted by hand from the stored answers: 3 levels x 2 right, and half of
    # the 2 x 2 answers below.
    k = sum(1 for t in trials if t["response"]["correct"])
    assert k == 6 + 2
    assert f"{100 * k / n:.1f} %" in summary
    assert f"{n} / {n}" in summary
    # The psychometric panel draws the server's points and names its fit's parameters.
    fit = report.get("psychometric_fit") or {}
    text = page.text_content("#psy-fit") or ""
    if "alpha" in fit:
        assert fit["family"] in text
        assert f"{fit['threshold']:.3f}" in text
    else:
        assert "fit" in text
    points = page.evaluate(
        "(() => { const u = document.querySelector('#psychometric .u-over'); return !!u; })()"
    )
    assert points
    assert page.locator("#report-trials tbody tr").count() == n

    # Replay a stored trial's samples on the live plots.
    page.locator("#report-trials tbody tr button.replay").first.click()
    page.wait_for_selector("#replay-banner:not([hidden])")
    view = page.evaluate("window.teletherm.stats()")
    assert view["view"]["mode"] == "replay"
    assert view["xMax"] > view["xMin"]
    page.click("#replay-exit")
    page.wait_for_function("window.teletherm.stats().view.mode === 'live'")
