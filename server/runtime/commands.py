"""The command table: op names from the wire onto `ControlSession` methods, arguments checked.

Each command runs at the start of a tick, before the boards are read, so an e-stop received
during tick k is in force for tick k's drive command (the reply carries that tick's index).
Ops and their arguments (the server's REST layer validates first; this layer validates again,
because the loop is what touches the hardware):

- `estop` {reason?, cause?}: `session.estop`; `cause` (a `server.control.events.Cause` value)
  also latches that fault.
- `reset` {}: `session.reset` -> {"reset": bool, "state"}.
- `set_control` {coupling?, gains?, neutral_c?, guard?}: `session.set_control` -> {"control"}
  (`guard`: a station's exergy passivity guard on/off, docs/remote.md).
- `set_limits` {field: value, ...}: `session.set_limits` (start-up-only fields refused).
- `touch` {material, object_temp_c?} / `release` {}: the simulated slave's object; `material` is a
  catalogue name or {name, conductivity, density, specific_heat, group?} (a virtual object).
- `display_setpoint` {temp_c: float | null}: `session.hold_display`.
- `stop` {}: handled by the runtime itself (the loop ends).

A refusal raises a `server.runtime.errors.CommandRefused` kind (`BadArgument`,
`CommandNotSupported`, `UnknownCommand`) with the offending `field`; nothing was changed. Its
`reason` word names it on the wire; HTTP codes are the API's business (server/api/errors.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

from drivers.sim.materials import Material
from server.control.errors import ControlError, InvalidArgument, NotSupported
from server.control.session import ControlSession
from server.runtime.errors import BadArgument, CommandNotSupported, UnknownCommand

Reply = dict[str, Any]
Op = Callable[[ControlSession, dict[str, Any]], Reply]


def _only(args: Mapping[str, Any], *allowed: str) -> None:
    unknown = sorted(set(args) - set(allowed))
    if unknown:
        known = ", ".join(allowed) or "none"
        raise InvalidArgument(
            f"unknown argument(s) {unknown}; this command takes: {known}", unknown[0]
        )


def _number(args: Mapping[str, Any], name: str, default: float | None = None) -> float | None:
    value = args.get(name, default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InvalidArgument(f"{name} must be a finite number, got {value!r}", name)
    return float(value)


def _text(args: Mapping[str, Any], name: str, default: str | None = None) -> str | None:
    value = args.get(name, default)
    if value is None or isinstance(value, str):
        return value
    raise InvalidArgument(f"{name} must be a string, got {value!r}", name)


def _estop(session: ControlSession, args: dict[str, Any]) -> Reply:
    """Never refused for its arguments' form (extra ones are ignored): the e-stop latches first,
    then an unknown `cause` is reported."""
    reason = args.get("reason")
    cause = args.get("cause")
    session.estop(str(reason) if reason else "e-stop", None if cause is None else str(cause))
    return {"reason": str(reason) if reason else "e-stop"}


def _reset(session: ControlSession, args: dict[str, Any]) -> Reply:
    _only(args)
    ok = session.reset()
    return {"reset": ok, "state": session.supervisor.state.value}


def _set_control(session: ControlSession, args: dict[str, Any]) -> Reply:
    _only(args, "coupling", "gains", "neutral_c", "guard")
    gains = args.get("gains")
    if gains is not None and not isinstance(gains, Mapping):
        raise InvalidArgument(f"gains must be an object of loops, got {gains!r}", "gains")
    guard = args.get("guard")
    if guard is not None and not isinstance(guard, bool):
        raise InvalidArgument(f"guard must be true or false, got {guard!r}", "guard")
    session.set_control(
        coupling=_text(args, "coupling"),
        gains=gains,
        neutral_c=_number(args, "neutral_c"),
        guard=guard,
    )
    return {"control": session.control_state()}


def _set_limits(session: ControlSession, args: dict[str, Any]) -> Reply:
    fields: dict[str, float] = {}
    for name, value in args.items():
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            raise InvalidArgument(f"{name} must be a finite number, got {value!r}", name)
        fields[name] = float(value)
    new = session.set_limits(**fields)
    return {"limits": new.as_dict()}


def _material(value: Any) -> Material | str:
    if isinstance(value, str):
        return value
    if isinstance(value, Mapping):  # a virtual object of any effusivity (docs/interfaces.md)
        try:
            return Material(
                name=str(value["name"]),
                conductivity=float(value["conductivity"]),
                density=float(value["density"]),
                specific_heat=float(value["specific_heat"]),
                group=str(value.get("group", "virtual")),
                source="set by an experiment protocol",
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidArgument(f"bad material properties: {exc}", "material") from exc
    raise InvalidArgument(
        f"material must be a catalogue name or an object of properties, got {value!r}", "material"
    )


def _touch(session: ControlSession, args: dict[str, Any]) -> Reply:
    _only(args, "material", "object_temp_c")
    material = _material(args.get("material"))
    temp_c = _number(args, "object_temp_c", 23.0)
    assert temp_c is not None
    name = session.touch(material, temp_c)
    return {"material": name, "object_temp_c": temp_c}


#: The most objects one `prepare` may announce (a protocol's distinct objects are 2-20).
MAX_PREPARE = 64


def _prepare(session: ControlSession, args: dict[str, Any]) -> Reply:
    _only(args, "materials")
    materials = args.get("materials")
    if not isinstance(materials, list) or len(materials) > MAX_PREPARE:
        raise InvalidArgument(
            f"materials must be a list of at most {MAX_PREPARE} objects", "materials"
        )
    parsed = [_material(m) for m in materials]
    return {"queued": session.prepare(parsed)}


def _release(session: ControlSession, args: dict[str, Any]) -> Reply:
    _only(args)
    session.release()
    return {}


def _display_setpoint(session: ControlSession, args: dict[str, Any]) -> Reply:
    _only(args, "temp_c")
    value = args.get("temp_c")
    if value is not None and (
        isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value)
    ):
        raise InvalidArgument(f"temp_c must be a finite number or null, got {value!r}", "temp_c")
    session.hold_display(None if value is None else float(value))
    return {"temp_c": session.display_hold_c}


COMMANDS: dict[str, Op] = {
    "estop": _estop,
    "reset": _reset,
    "set_control": _set_control,
    "set_limits": _set_limits,
    "touch": _touch,
    "prepare": _prepare,
    "release": _release,
    "display_setpoint": _display_setpoint,
}


def apply_command(session: ControlSession, op: str, args: dict[str, Any]) -> Reply:
    """Run one op on the session; CommandRefused (and nothing changed) when it is refused."""
    handler = COMMANDS.get(op)
    if handler is None:
        known = ", ".join(sorted(COMMANDS))
        raise UnknownCommand(f"unknown command {op!r}; known: {known}", "op")
    try:
        return handler(session, args)
    except NotSupported as exc:
        raise CommandNotSupported(str(exc), exc.field) from exc
    except ControlError as exc:  # InvalidArgument, and any refusal of no other kind
        raise BadArgument(str(exc), exc.field) from exc
