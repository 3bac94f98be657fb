"""The report's machine confusion matrix beside the subject's, for an identification protocol
(issue 9: "the report can show machine and human confusion matrices side by side").

Two virtual objects, copper (answer "metal") and cork (answer "cork"), twice each, presented by
the simulator; a scripted subject answers "metal" every time through the subject's REST
endpoints (so the human matrix is [[2, 0], [2, 0]]). The identifier's answers are stored with the
trials; physics says what they must be: copper's effusivity (~37 000, Incropera Table A.1) is a
metal's (which metal is not separable, and any metal maps to the "metal" answer by its group),
cork's (~160, Table A.3) is cork's — so the machine's matrix must be the diagonal [[2, 0], [0, 2]],
which the human one is not: the panel cannot be a copy of the subject's.
"""

from __future__ import annotations

import json
import time
import urllib.error
from typing import Any

import pytest

from tests.support.station import start_session, tend
from tests.web.conftest import Server, told_on_failure

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def server(session_station: Server) -> Server:
    """The 200 Hz station of the session tests (tests/web/conftest.py): at load 11-16 the
    shared 1 kHz SCHED_OTHER loop beside Chromium tripped `loop_overrun`, which holds the
    session (paused until an operator resets), and it never finished."""
    return session_station


PROTOCOL = {
    "name": "browser-test identification",
    "kind": "identification",
    "timing": {"stimulus_window_s": 1.2, "iti_s": 0.2},
    "prompt": {"question": "What is it?"},
    "items": [
        {
            "answer": "metal",
            "stimulus": {"type": "virtual", "material": "copper", "temp_c": 23.0},
            "repetitions": 2,
        },
        {
            "answer": "cork",
            "stimulus": {"type": "virtual", "material": "cork", "temp_c": 23.0},
            "repetitions": 2,
        },
    ],
}
#: The session's budget in the loop's own time (its ticks / its rate), not the wall clock's: four
#: 1.4 s trials and the subject's answers take ~10 s of it; a starved loop takes longer.
LOOP_BUDGET_S = 90.0


def _loop_s(server: Server) -> float:
    """The loop's own time, s: the ticks it ran at its rate."""
    loop = server.request("GET", "/api/health")["loop"]
    return float(loop["ticks"]) / float(loop["rate_hz"])


def _identified(server: Server, session_id: int, trial_id: int) -> bool:
    events = server.request("GET", f"/api/sessions/{session_id}/events?kind=info")
    return any(e["name"] == "identification" and e["trial_id"] == trial_id for e in events)


def _observer(server: Server, session_id: int, code: str) -> None:
    """Answer "metal" to every prompt, once the trial's identification is stored (so it cannot
    be attributed to the next trial)."""
    t_end = _loop_s(server) + LOOP_BUDGET_S
    while _loop_s(server) < t_end:
        msg = server.request("GET", f"/api/subject/{code}", auth=False)
        if msg["type"] == "done":
            return
        if msg["type"] != "prompt":
            tend(server.proc, session_id)  # a loop_overrun hold: reset and resume, as an operator
            time.sleep(0.05)
            continue
        trial = server.request("GET", f"/api/sessions/{session_id}/live")["trial"]
        if trial is None:  # held between the two requests: its prompt is closed
            continue
        trial_id = trial["id"]
        # the identifier answers by its deadline (TELETHERM_IDENT_DEADLINE_S, 10 s here) at the
        # latest: wait for that answer, on the loop's time, before ending the trial
        wait_end = _loop_s(server) + 15.0
        while not _identified(server, session_id, trial_id) and _loop_s(server) < wait_end:
            time.sleep(0.1)
        try:
            server.request(
                "POST",
                f"/api/subject/{code}/answer",
                {"prompt_id": msg["prompt_id"], "answer": "metal", "reaction_time_s": 0.5},
                auth=False,
            )
        except urllib.error.HTTPError as exc:  # a hold closed the prompt: not booked, comes again
            if exc.code != 409 or not tend(server.proc, session_id).get("hold"):
                raise
    raise AssertionError("the session did not finish in time")


def test_machine_confusion_beside_the_subjects(console_100hz: Any, server: Server) -> None:
    session = server.new_session(PROTOCOL, "SMACHINE1")
    sid = session["id"]
    start_session(server.proc, sid)  # on a reset station (a latched trip refuses a start)
    with told_on_failure(server, sid):
        _observer(server, sid, session["join_code"])
    report = server.request("GET", f"/api/sessions/{sid}/report")
    assert report["confusion"]["labels"] == ["metal", "cork"]
    assert report["confusion"]["matrix"] == [[2, 0], [2, 0]]

    page = console_100hz
    page.click("button[data-tab=report]")
    page.wait_for_function(f"document.body.dataset.reportSession === '{sid}'", timeout=45_000)
    page.wait_for_selector("#machine-confusion-box:not([hidden])")
    page.wait_for_function("document.querySelector('#confusion-machine').dataset.matrix")
    canvas = page.locator("[data-testid=confusion-machine]")
    labels = json.loads(canvas.get_attribute("data-labels") or "null")
    matrix = json.loads(canvas.get_attribute("data-matrix") or "null")
    assert labels == ["metal", "cork"], (labels, matrix)
    assert matrix == [[2, 0], [0, 2]], (labels, matrix)
    assert "machine: 4 / 4 correct (100.0 %), 4 decided" in (
        page.text_content("[data-testid=machine-summary]") or ""
    )
    painted = page.evaluate(
        "(() => { const c = document.querySelector('[data-testid=confusion-machine]');"
        " const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;"
        " let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i]) n++; return n; })()"
    )
    assert painted > 1000
