"""Control endpoints: coupling and gains, neutral setpoint, safety limits, e-stop, simulator.

Thin routes (STYLE principle 11): validate, send one command to the loop, answer with what the
loop says. The limits are validated here against the supervisor's own declaration
(`SafetyLimits.with_operating`, server/control/limits.py) and again by the loop; an invalid
value is a 422 whose `detail[0].loc` names the field, in FastAPI's own error shape.

    GET  /api/control                 coupling, gains, neutral_c, limits (+ their ranges)
    PUT  /api/control/coupling        {"coupling": "flux-temperature", "gains": {...}?}
    PUT  /api/control/gains           {"gains": {"master_temp": {"kp": 1.0}, ...}}
    PUT  /api/control/neutral         {"neutral_c": 32.0}
    GET  /api/control/limits          every limit with unit and allowed range
    PUT  /api/control/limits          {"display_max_c": 42.0, ...}
    POST /api/control/estop           (server/api/estop.py: no credentials needed)
    POST /api/control/reset           clear a latched trip (when the supervisor allows it)
    POST /api/sim/touch               {"material": "aluminum", "object_temp_c": 23.0}
    POST /api/sim/release

Every route here needs the experimenter's token. The e-stop is the exception, in its own
module (server/api/estop.py): it is never refused, whoever sends it. Only the experimenter can
reset.
"""

from __future__ import annotations

import math
from typing import Any

from fastapi import APIRouter, HTTPException, Request
from pydantic import BaseModel, Field

from drivers.sim.materials import MATERIALS
from server.api.deps import Experimenter, RuntimeDep
from server.control.limits import FIELDS, LimitsError, SafetyLimits, check_neutral
from server.control.schemes import COUPLING_CHOICES
from server.runtime.service import Runtime

router = APIRouter(tags=["control"])


class CouplingIn(BaseModel):
    coupling: str = Field(description=f"one of {', '.join(COUPLING_CHOICES)}")
    gains: dict[str, Any] | None = Field(None, description="per loop: {kp, ki, kd, tau_d_s}")


class GainsIn(BaseModel):
    gains: dict[str, Any]


class GuardIn(BaseModel):
    on: bool = Field(description="the exergy passivity guard on (true) or off (false)")


class NeutralIn(BaseModel):
    neutral_c: float = Field(description="neutral (adaptation) temperature, C, 29-35")


class TouchIn(BaseModel):
    material: str = Field(description="a name from the material catalogue")
    object_temp_c: float = Field(23.0, description="the object's temperature, C")


def _unprocessable(field: str | None, message: str) -> HTTPException:
    loc = ["body", field] if field is not None else ["body"]  # "" is a (bad) field name too
    return HTTPException(422, detail=[{"loc": loc, "msg": message, "type": "value_error"}])


async def send_command(runtime: Runtime, op: str, **args: Any) -> dict[str, Any]:
    """The loop's reply; a refusal propagates to server.api.errors (the status codes)."""
    reply = await runtime.command(op, **args)
    reply.pop("id", None)
    return reply


def _current_limits(runtime: Runtime) -> SafetyLimits:
    control = runtime.status().get("control") or {}
    values = control.get("limits") or {}
    try:
        return SafetyLimits(**values)
    except (LimitsError, TypeError):
        return SafetyLimits()


def _couplings(request: Request) -> tuple[str, ...]:
    """The couplings this station runs: a station of two also splits `model-mediated`."""
    if request.app.state.link is not None:
        from server.remote.coupling import STATION_COUPLINGS

        return STATION_COUPLINGS
    return COUPLING_CHOICES


@router.get("/api/control", summary="Coupling, gains, neutral setpoint and limits in force")
def get_control(request: Request, runtime: RuntimeDep, _: Experimenter) -> dict[str, Any]:
    status = runtime.status()
    out = dict(status.get("control") or {})
    out["couplings"] = list(_couplings(request))
    out["safety"] = status.get("safety")
    out["mode"] = status.get("mode")
    return out


@router.put("/api/control/coupling", summary="Select the coupling scheme (and its gains)")
async def put_coupling(
    body: CouplingIn, request: Request, runtime: RuntimeDep, _: Experimenter
) -> dict[str, Any]:
    known = _couplings(request)
    if body.coupling not in known:
        raise _unprocessable(
            "coupling", f"unknown coupling {body.coupling!r}; known: {', '.join(known)}"
        )
    args: dict[str, Any] = {"coupling": body.coupling}
    if body.gains is not None:
        args["gains"] = body.gains
    return await send_command(runtime, "set_control", **args)


@router.put("/api/control/gains", summary="Change the current coupling's gains")
async def put_gains(body: GainsIn, runtime: RuntimeDep, _: Experimenter) -> dict[str, Any]:
    for loop, values in body.gains.items():
        if not isinstance(values, dict):
            raise _unprocessable("gains", f"{loop}: expected an object of gains")
        for name, value in values.items():
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise _unprocessable("gains", f"{loop}.{name}: must be a finite number")
    return await send_command(runtime, "set_control", gains=body.gains)


@router.put("/api/control/neutral", summary="Set the neutral (adaptation) setpoint")
async def put_neutral(body: NeutralIn, runtime: RuntimeDep, _: Experimenter) -> dict[str, Any]:
    try:
        neutral_c = check_neutral(body.neutral_c)
    except LimitsError as exc:
        raise _unprocessable("neutral_c", str(exc)) from exc
    return await send_command(runtime, "set_control", neutral_c=neutral_c)


@router.put("/api/control/guard", summary="Switch a station's exergy passivity guard")
async def put_guard(body: GuardIn, runtime: RuntimeDep, _: Experimenter) -> dict[str, Any]:
    """On a station of two the guard is on both halves of the split coupling; the master
    forwards the switch to the slave with its coupling (docs/remote.md). 409 on one host."""
    return await send_command(runtime, "set_control", guard=body.on)


@router.get("/api/control/limits", summary="Every safety limit with its unit and range")
def get_limits(runtime: RuntimeDep, _: Experimenter) -> dict[str, Any]:
    return _current_limits(runtime).describe()


@router.put("/api/control/limits", summary="Change operating safety limits")
async def put_limits(
    body: dict[str, float], runtime: RuntimeDep, _: Experimenter
) -> dict[str, Any]:
    for name in body:
        if name not in FIELDS:
            raise _unprocessable(name, f"{name} is not a safety limit")
    try:
        _current_limits(runtime).with_operating(**body)
    except LimitsError as exc:
        raise _unprocessable(exc.field, str(exc)) from exc
    return await send_command(runtime, "set_limits", **body)


@router.post("/api/control/reset", summary="Clear a latched e-stop or trip")
async def reset(runtime: RuntimeDep, _: Experimenter) -> dict[str, Any]:
    reply = await send_command(runtime, "reset")
    if not reply.get("reset"):
        raise HTTPException(409, detail=f"the supervisor refused to reset ({reply.get('state')})")
    return reply


@router.post("/api/sim/touch", summary="Simulator: the slave touches a material")
async def touch(body: TouchIn, runtime: RuntimeDep, _: Experimenter) -> dict[str, Any]:
    if body.material not in MATERIALS:
        raise _unprocessable(
            "material", f"unknown material {body.material!r}; known: {', '.join(MATERIALS)}"
        )
    lo, hi = FIELDS["robot_min_c"].minimum, FIELDS["robot_max_c"].maximum
    if not (math.isfinite(body.object_temp_c) and lo <= body.object_temp_c <= hi):
        raise _unprocessable("object_temp_c", f"must be {lo:g}..{hi:g} C")
    return await send_command(
        runtime, "touch", material=body.material, object_temp_c=body.object_temp_c
    )


@router.post("/api/sim/release", summary="Simulator: the slave lets go of the object")
async def release(runtime: RuntimeDep, _: Experimenter) -> dict[str, Any]:
    return await send_command(runtime, "release")
