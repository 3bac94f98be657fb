"""What an operator does to a real station on this shared machine before and during a session.

Test servers run their loop at SCHED_OTHER (tests/conftest.py). On a busy 2-core machine
(load 15-25) such a loop can miss half its deadlines for a second, and the loop's overrun rule
then latches `loop_overrun` — rightly: that is the product's safety rule, tested on its own in
tests/reliability/test_overrun.py and tests/server/control/test_overrun_watch.py. A latched trip
refuses a session's start (409, "the supervisor is tripped (...)") and holds a running session
(paused, `hold.kind == "safety"`). Tests about something else (crash recovery, the subject's
scope) do what the experimenter would: reset the supervisor and start again, or resume. Only a
refusal that names the trip is retried; any other answer fails the test.

`server` is a `tests.support.server.ServerProcess` (its `request` returns (status, body)).
"""

from __future__ import annotations

from typing import Any

from tests.support.server import ServerProcess
from tests.support.wait import wait_until

#: How long a loaded machine may keep the loop tripping before the test gives up, s.
READY_TIMEOUT_S = 120.0


def reset_until_ok(server: ServerProcess, timeout_s: float = READY_TIMEOUT_S) -> None:
    """Reset until the supervisor is `ok` (a reset is refused while the trip condition holds)."""

    def ok() -> bool:
        if server.health()["safety"]["state"] == "ok":
            return True
        server.request("POST", "/api/control/reset", {})
        return False

    wait_until(ok, timeout_s=timeout_s, interval_s=0.3, what="the supervisor reset to ok")


def _refused_for_a_trip(status: int, body: Any) -> bool:
    detail = str(body.get("detail") if isinstance(body, dict) else body)
    return status == 409 and "tripped" in detail


def start_session(server: ServerProcess, session_id: int) -> None:
    """Start a session on a fit station: reset first; a start refused because the loop tripped
    in between (409 naming the trip) is retried after another reset, anything else fails."""

    def started() -> bool:
        reset_until_ok(server)
        status, body = server.request("POST", f"/api/sessions/{session_id}/start", {})
        if status == 200:
            return True
        assert _refused_for_a_trip(status, body), (status, body)
        return False

    wait_until(started, timeout_s=READY_TIMEOUT_S, interval_s=0.2, what="the session started")


def tend(server: ServerProcess, session_id: int) -> dict[str, Any]:
    """The session's live snapshot; a safety hold the test did not cause (the loop tripping on
    lost deadlines) is reset and resumed first, as the operator would. Returns the snapshot
    seen before tending, so a caller knows a hold happened (`hold` is not None)."""
    live = dict(server.get(f"/api/sessions/{session_id}/live"))
    hold = live.get("hold")
    if live.get("state") == "paused" and hold and hold.get("cause") == "loop_overrun":
        reset_until_ok(server)
        # a 409 says the station is still unfit (tripped again, not ticking): tended next call
        status, body = server.request("POST", f"/api/sessions/{session_id}/resume", {})
        assert status in (200, 409), (status, body)
    return live
