"""Commands the server sends to the running loop, applied between two ticks.

Each command runs at the start of a tick, before the boards are read, so an e-stop received
during tick k is in force for tick k's drive command (the reply carries that tick's index).
Ops and their arguments (the server's REST layer validates first; this layer validates again,
because the loop is what touches the hardware):

- `estop` {reason}: latch the supervisor's e-stop.
- `reset` {}: clear a latched trip if the supervisor allows it -> {"reset": bool}; on success
  the controller (and a display hold) restart from zero, so no integrator carries over a trip.
- `set_control` {coupling?, gains?, neutral_c?}: a new coupling builds a fresh controller
  (integrators start from zero); gains or the neutral setpoint alone update the current one.
- `set_limits` {field: value, ...}: new operating limits (start-up-only fields refused).
- `touch` {material, object_temp_c} / `release` {}: the simulated slave's object.
- `display_setpoint` {temp_c: float | null}: hold the display face at temp_c (inside the
  supervisor's display limits in force; the caller ramps it), null hands it back to the
  coupling (whose neutral regulation ramps from where the display is). server.control.hold.

Failures raise `CommandError` with the offending field, turned into a 422/409 by the API.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from drivers.sim.materials import Material
from server.control.hold import DEFAULT_HOLD_GAINS, DisplayHold
from server.control.limits import LimitsError, check_neutral
from server.runtime.parts import build_controller

if TYPE_CHECKING:
    from server.runtime.control_process import ControlRuntime


class CommandError(Exception):
    """A command the loop refused. `status` is the HTTP status the API should answer with."""

    def __init__(self, message: str, field: str | None = None, status: int = 422) -> None:
        super().__init__(message)
        self.field = field
        self.status = status


def apply_command(rt: ControlRuntime, op: str, args: dict[str, Any]) -> dict[str, Any] | None:
    handler = _HANDLERS.get(op)
    if handler is None:
        raise CommandError(f"unknown command {op!r}", field="op", status=400)
    return handler(rt, args)


def _estop(rt: ControlRuntime, args: dict[str, Any]) -> dict[str, Any]:
    reason = str(args.get("reason") or "e-stop")
    rt.loop.supervisor.estop(reason)  # first: whatever follows, the e-stop holds
    cause = args.get("cause")  # optional: also latch this fault cause (shown in safety.faults)
    trip = getattr(rt.loop.supervisor, "trip", None)
    if cause is not None and trip is not None:
        try:
            trip(None, str(cause), reason)
        except ValueError as exc:
            raise CommandError(f"unknown fault cause {cause!r}", field="cause") from exc
    rt.event("estop", reason=reason, tick=rt.loop.ticks + 1)
    return {"reason": reason}


def _reset(rt: ControlRuntime, args: dict[str, Any]) -> dict[str, Any]:
    sup = rt.loop.supervisor
    ok = bool(sup.reset())
    if ok:  # integrators must not carry over the trip
        reset_ctl = getattr(rt.loop.controller, "reset", None)
        if reset_ctl is not None:
            reset_ctl()
        hold = rt.loop.master_override
        if isinstance(hold, DisplayHold):
            hold.reset()
    rt.event("reset", ok=ok, tick=rt.loop.ticks + 1)
    return {"reset": ok, "state": str(getattr(sup.state, "value", sup.state))}


def _set_control(rt: ControlRuntime, args: dict[str, Any]) -> dict[str, Any]:
    coupling = args.get("coupling", rt.coupling)
    gains = args.get("gains")
    neutral_c = rt.neutral_c
    if args.get("neutral_c") is not None:
        try:
            neutral_c = check_neutral(args["neutral_c"])
        except LimitsError as exc:
            raise CommandError(str(exc), field="neutral_c") from exc
    if coupling != rt.coupling:
        try:
            ctl = build_controller(rt.spec, coupling, gains or rt.gains, neutral_c)
        except (ValueError, TypeError, KeyError) as exc:
            raise CommandError(str(exc), field="coupling" if gains is None else "gains") from exc
        rt.loop.controller = ctl
        rt.coupling = coupling
    else:
        ctl = rt.loop.controller
        if gains is not None:
            try:
                ctl.set_gains(gains)
            except (ValueError, TypeError, KeyError) as exc:
                raise CommandError(str(exc), field="gains") from exc
        if neutral_c != rt.neutral_c:
            ctl.set_neutral(neutral_c)
    if gains is not None:
        rt.gains = gains
    rt.neutral_c = neutral_c
    state = rt.control_state()
    rt.event("mode", **state)
    return {"control": state}


def _set_limits(rt: ControlRuntime, args: dict[str, Any]) -> dict[str, Any]:
    sup = rt.loop.supervisor
    try:
        new = sup.limits.with_operating(**args)
        sup.set_limits(new)
    except LimitsError as exc:
        raise CommandError(str(exc), field=exc.field) from exc
    rt.event("limits", limits=new.as_dict())
    return {"limits": new.as_dict()}


def _sim_board(rt: ControlRuntime) -> Any:
    for board in rt.boards:
        if hasattr(board, "touch") and hasattr(board, "release"):
            return board
    raise CommandError("touch/release exist only on the simulator", field="mode", status=409)


def _touch(rt: ControlRuntime, args: dict[str, Any]) -> dict[str, Any]:
    board = _sim_board(rt)
    material = args.get("material")
    temp_c = args.get("object_temp_c", 23.0)
    if isinstance(material, dict):  # a virtual object of any effusivity (docs/interfaces.md)
        try:
            material = Material(
                name=str(material["name"]),
                conductivity=float(material["conductivity"]),
                density=float(material["density"]),
                specific_heat=float(material["specific_heat"]),
                group=str(material.get("group", "virtual")),
                source="set by an experiment protocol",
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise CommandError(f"bad material properties: {exc}", field="material") from exc
    try:
        board.touch(material, float(temp_c))
    except KeyError as exc:
        raise CommandError(f"unknown material {material!r}", field="material") from exc
    except (ValueError, TypeError) as exc:
        raise CommandError(str(exc), field="object_temp_c") from exc
    name = material.name if isinstance(material, Material) else str(material)
    rt.event("touch", material=name, object_temp_c=float(temp_c))
    return {"material": name, "object_temp_c": float(temp_c)}


def _release(rt: ControlRuntime, args: dict[str, Any]) -> dict[str, Any]:
    _sim_board(rt).release()
    rt.event("release")
    return {}


def _display_setpoint(rt: ControlRuntime, args: dict[str, Any]) -> dict[str, Any]:
    temp_c = args.get("temp_c")
    loop = rt.loop
    if temp_c is None:
        if loop.master_override is not None:
            loop.master_override = None
            rt.display_hold_c = None
            reset_ctl = getattr(loop.controller, "reset", None)
            if reset_ctl is not None:  # neutral regulation ramps from the display's temperature
                reset_ctl()
            rt.event("display_setpoint", temp_c=None)
        return {"temp_c": None}
    if isinstance(temp_c, bool) or not isinstance(temp_c, int | float) or not math.isfinite(temp_c):
        raise CommandError(f"temp_c must be a finite number or null, got {temp_c!r}", "temp_c")
    limits = loop.supervisor.limits
    lo, hi = float(limits.display_min_c), float(limits.display_max_c)
    if not lo <= temp_c <= hi:
        raise CommandError(
            f"{temp_c:g} C is outside the display limits in force {lo:g}-{hi:g} C", "temp_c"
        )
    hold = loop.master_override
    if isinstance(hold, DisplayHold):
        hold.set(temp_c)
    else:
        gains = getattr(getattr(loop.controller, "gains", None), "master_temp", DEFAULT_HOLD_GAINS)
        loop.master_override = DisplayHold(temp_c, rt.spec.rate_hz, gains)
        rt.event("display_setpoint", temp_c=float(temp_c))
    rt.display_hold_c = float(temp_c)
    return {"temp_c": float(temp_c)}


_HANDLERS = {
    "estop": _estop,
    "reset": _reset,
    "set_control": _set_control,
    "set_limits": _set_limits,
    "touch": _touch,
    "release": _release,
    "display_setpoint": _display_setpoint,
}
