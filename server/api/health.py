"""`GET /api/health`: is the station working? No authentication (monitoring must reach it).

`status`:
- `error`: the loop is not running;
- `stalled`: the loop's process is alive but its ticks have not advanced for more than
  `loop.progress` allows (server.runtime.progress: judged from the loop's own tick numbers
  against the server's clock, not from whether the process exists);
- `degraded`: the loop ticks but is late (deadlines missed, rate low, a long gap), or the drive
  is held safe (e-stop, trip);
- `ok` otherwise. `reasons` says why in words (empty when `ok`).

The figures come from the control process's own measurement (server.control.loop): lateness is
how late each tick started after its deadline, over the last `window_s`.

Blindness (issue 14 item 5): without the experimenter's credentials the answer carries the
status, the mode, the loop's timing and the safety state only — nothing about the stimulus (no
setpoints, temperatures, gains, limits, faults' details, recordings or telemetry clients), since
a subject's device on the station's network can reach this route. With the token or the login
cookie it carries everything (`control`, `links`, `safety.faults`, `telemetry`, `recording`,
`link`: a two-station link's delay, jitter, loss, clock offset and the peer's safety state,
server/remote/station.py; without credentials only its role and state).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import orjson
from fastapi import APIRouter, Query, Request, Response

from server import __version__
from server.api.auth import is_experimenter
from server.api.deps import Experimenter, RuntimeDep
from server.control import ticktrace as tt

router = APIRouter(tags=["health"])

_NORMAL_STATES = {"ok", "normal", "running", "armed", "idle"}
#: Loop figures withheld from a caller without credentials (free text: it may name anything).
PRIVATE_LOOP_KEYS = frozenset({"last_error"})


def assess(body: dict[str, Any]) -> tuple[str, list[str]]:
    """(status, reasons) from a runtime status (the keys of `Runtime.status()`)."""
    loop = body.get("loop") or {}
    safety = body.get("safety") or {}
    if not loop.get("running"):
        return "error", ["the loop is not running"]
    progress = loop.get("progress") or {}
    starting = progress.get("state") == "starting"  # the first ticks are due any moment
    reasons = [] if starting else [str(r) for r in progress.get("reasons") or []]
    if progress.get("state") == "stalled":
        return "stalled", reasons
    if safety.get("estop"):
        reasons.append("e-stop engaged")
    elif str(safety.get("state")) not in _NORMAL_STATES:
        reasons.append(f"safety {safety.get('state')}")
    return ("degraded" if reasons else "ok"), reasons


@router.get("/api/health", summary="Station health: loop timing, board links, safety state")
def health(request: Request) -> dict[str, Any]:
    runtime = request.app.state.runtime
    recorder = request.app.state.recorder
    if runtime is None:
        return {
            "status": "error",
            "version": __version__,
            "detail": "the loop is not running",
            "reasons": ["the loop is not running"],
        }
    body = runtime.status()
    state, reasons = assess(body)
    if not is_experimenter(request):
        safety = body.get("safety") or {}
        public: dict[str, Any] = {
            "status": state,
            "reasons": reasons,
            "version": __version__,
            "mode": body.get("mode"),
            "loop": {
                k: v for k, v in (body.get("loop") or {}).items() if k not in PRIVATE_LOOP_KEYS
            },
            "safety": {"state": safety.get("state"), "estop": bool(safety.get("estop"))},
        }
        if request.app.state.link is not None:  # two stations: the link's role and state only
            public["link"] = _public_link(request.app.state.link)
        return public
    body["status"] = state
    body["reasons"] = reasons
    body["version"] = __version__
    body["recording"] = recorder.status() if recorder is not None else None
    # The identifier's worker: backlog, holes, abandoned contacts, decision latency (subscriber).
    identifier = getattr(request.app.state, "identifier", None)
    body["identification"] = identifier.status() if identifier is not None else None
    link = request.app.state.link
    body["link"] = link.status() if link is not None else None
    return body


def _public_link(link: Any) -> dict[str, Any] | None:
    """A station's link without credentials: its role and state only (None on one host)."""
    if link is None:
        return None
    return {"role": link.role, "state": link.state}


@router.get("/api/health/trace", summary="The loop's per-tick trace (experimenter only)")
def loop_trace(
    runtime: RuntimeDep,
    _: Experimenter,
    seconds: float = Query(60.0, gt=0, le=3600, description="the last seconds of ticks"),
    since_tick: int = Query(0, ge=0, description="only ticks after this one"),
) -> Response:
    """Every tick the loop traced (server.control.ticktrace; the loop keeps the last
    `LoopSpec.trace_s`): columns of numbers, `cause` as an index into `causes`, phases in us."""
    rows = runtime.trace_rows()
    rows = rows[rows[:, tt.C_TICK] > since_tick][-max(1, round(seconds * runtime.spec.rate_hz)) :]
    durations = tt.phase_durations_us(rows)
    t0 = runtime.t0_monotonic_s
    data: dict[str, np.ndarray] = {
        "tick": rows[:, tt.C_TICK].astype(np.int64),
        "t_s": rows[:, tt.C_DEADLINE] - t0,
        "woke_us": rows[:, tt.C_WOKE],
        "lateness_us": rows[:, tt.C_LATE],
        "missed": rows[:, tt.C_MISSED].astype(np.int64),
        "cause": rows[:, tt.C_CAUSE].astype(np.int64),
        "gc_us": rows[:, tt.C_GC],
        **{f"{p}_us": durations[:, j] for j, p in enumerate(tt.PHASES)},
    }
    data = {k: np.ascontiguousarray(v) for k, v in data.items()}
    late_us = runtime.trace.late_us if runtime.trace is not None else None
    body = {
        "rate_hz": runtime.spec.rate_hz,
        "late_us": late_us,
        "causes": list(tt.CAUSES),
        "phases": list(tt.PHASES),
        "n": int(rows.shape[0]),
        "data": data,
    }
    return Response(
        orjson.dumps(body, option=orjson.OPT_SERIALIZE_NUMPY), media_type="application/json"
    )
