"""A session's holds: why a running session is paused for safety, and when it may resume.

Holds (issue 14 items 1 and 3): an e-stop, any supervisor trip or loop error (the loop's safety
events, `SessionRunner.on_safety`), or a control loop that stops ticking
(`Station.loop_progress()` "stalled", or a command the loop did not answer, `StationTimeout`)
PAUSES the session at once — it never goes on as if the stimulus had been rendered, and a stall
no longer aborts it:

- the live trial, unless it is already in its inter-trial interval (stimulus rendered, answer or
  timeout booked: it completes as it was), ends `aborted` with outcome `safety_stop` (or
  `loop_stalled`) and the cause in its transition; it is not scored, and its plan is presented
  again, as a new trial with `repeat_of_id`, when the session resumes;
- the subject's page shows "please wait" (nothing about why), the station goes safe;
- every safety event of the loop is stored (`events` kind "safety", with the live trial), and so
  is the hold itself (kind "safety", name "hold"); the snapshot's `hold` says why.
Only the experimenter resumes (`resume`), and only once the supervisor is reset and the loop
ticks: until then `resume` is a 409 that says what is still wrong.

This module decides (the cause of an event, the stopped trial's fate, the hold's record, the
station's fitness); `server/experiments/runner.py` carries the hold out (state, storage, the
subject's page, the station's teardown) in its own sequence.
"""

from __future__ import annotations

from typing import Any

from server.experiments.errors import Conflict
from server.experiments.station import Station
from server.experiments.trial import TrialMachine
from server.states import TrialState

#: Causes that only name the supervisor's state (its `safety_state` event comes first).
STATE_NAMES = frozenset({"tripped", "estop", "station"})


class Holds:
    """The hold of one session (`current`: None while it is not held) and the station checks
    that gate starting, answering and resuming."""

    def __init__(self, station: Station) -> None:
        self.station = station
        #: why the session is held (a safety stop or a stalled loop), None when it is not
        self.current: dict[str, Any] | None = None

    def problem(self) -> str | None:
        """What keeps the station from rendering a stimulus now, in words (None: nothing)."""
        why = _stalled(self.station.loop_progress(), "it does not tick")
        if why is not None:  # then its last safety state is stale too
            return f"the control loop is stalled ({why})"
        safety = self.station.safety_state()
        if safety.get("estop"):
            return "the e-stop is engaged: reset it first (POST /api/control/reset)"
        state = str(safety.get("state", "ok"))
        if state not in ("ok", "unknown"):
            faults = ", ".join(str(f) for f in safety.get("faults") or []) or state
            return f"the supervisor is {state} ({faults}): reset it first"
        return None

    def stall(self) -> str | None:
        """Why a session that is not held yet must be held for a stalled loop (None: it ticks)."""
        if self.current is not None:
            return None
        return _stalled(self.station.loop_progress(), "the loop stopped ticking")

    def take(
        self,
        kind: str,
        cause: str,
        message: str,
        machine: TrialMachine | None,
        trial_id: int | None,
        now_ns: int,
        since: str,
    ) -> bool:
        """Hold for a safety stop (`kind` "safety") or a stalled loop ("stall"): end the live
        trial (see the module's docstring) and keep the record. True when the stopped trial's
        plan is to be presented again on resume."""
        repeat = False
        if machine is not None and not machine.done:
            why = f"{kind}: {cause}" + (f": {message}" if message else "")
            if machine.state is TrialState.INTER_TRIAL:
                machine.cut_short(now_ns, f"{why} (during the inter-trial interval)")
            else:
                repeat = True
                outcome = "safety_stop" if kind == "safety" else "loop_stalled"
                machine.abort(now_ns, why, outcome)
        self.current = {
            "kind": kind,
            "cause": cause,
            "message": message,
            "trial_id": trial_id,
            "trial_outcome": None if machine is None else machine.outcome,
            "trial_repeated": repeat,
            "since": since,
        }
        return repeat

    def refine(self, cause: str, message: str) -> bool:
        """A hold taken on the supervisor's state change takes the cause its own event names
        (True: the event is accounted for, no new hold)."""
        hold = self.current
        if hold is not None and hold["kind"] == "safety" and hold["cause"] in STATE_NAMES:
            hold["cause"], hold["message"] = cause, message
            return True
        return False

    def release(self) -> str:
        """End the hold for `resume`: a `Conflict` that says what is still wrong while the
        station is unfit; else the resume's message (the hold's cause)."""
        assert self.current is not None
        problem = self.problem()
        if problem is not None:
            raise Conflict(f"{problem}; the session stays paused")
        message = f"after a hold: {self.current['cause']}"
        self.current = None
        return message


def safety_cause(msg: dict[str, Any]) -> tuple[str | None, str]:
    """(the cause, when the event takes the drive off — else None; a message in words)."""
    name = msg.get("event")
    if name == "estop":
        return "estop", str(msg.get("reason") or "e-stop")
    if name == "safety":
        kind = str(msg.get("kind"))
        text = str(msg.get("message") or "")
        return (str(msg.get("cause") or kind) if kind in ("trip", "estop") else None), text
    if name == "safety_state":
        state = str(msg.get("state"))
        return (None if state == "ok" else state), f"safety state {state}"
    if name == "loop_error":
        return "loop_error", str(msg.get("error") or "")
    if name == "loop_ended":
        return "loop_ended", str(msg.get("reason") or "the control loop ended")
    if name == "reset":
        return None, "reset " + ("done" if msg.get("ok") else "refused")
    return None, str(msg.get("message") or "")


def _stalled(progress: dict[str, Any], default: str) -> str | None:
    """The loop's reasons when `Station.loop_progress()` says it is stalled (None: it ticks)."""
    if progress.get("state") != "stalled":
        return None
    return "; ".join(progress.get("reasons") or []) or default
