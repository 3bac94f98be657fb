"""The link's messages and their codec: one JSON object per websocket message.

Every message has `type` and `seq` (the sender's counter, one sequence per link, so the receiver
counts loss, duplicates and reordering) and is stamped with the sender's clock where it matters.
A station's clock is its loop's sample time `t_s` (seconds since its loop started, the axis of
every sample it records), so the offset estimated between the two clocks maps a peer's samples
straight onto the local samples' axis.

    sig     t_s, temp_c, plate_c, flux_w, current_a, voltage_v, contact, faults     ~200 Hz
            the sender's side as its loop last read it (its sample's own t_s)
    est     t_s, object_temp_c, effusivity, exergy_in_j   ~50 Hz: the sender's coupling half's
            extras (server/control/remote.py: the slave's object model, the passivity guard's
            cumulative exergy); null when there is none
    ping    t1                          clock exchange, NTP's four timestamps (RFC 5905 s. 8):
    pong    t1, t2, t3                  t2 = peer's receive time, t3 = peer's send time
    status  safety {state, estop}, material, role      a few times a second
    ack     cid                         the highest command id accepted in order (cumulative)

The commands below carry `cid` (1, 2, ... per sender and session): acknowledged by `ack`, sent
again until they are, applied once and in cid order (server/remote/reliable.py). The messages
above are telemetry: a lost one is replaced by the next.

    estop   reason                      either way: the peer latches its e-stop too
    reset   -                           master -> slave: the experimenter's reset
    control coupling, gains, neutral_c, guard   master -> slave: the coupling in force (and
            its exergy passivity guard on/off; null: unchanged)
    touch   material, object_temp_c     master -> slave: the simulated slave touches an object
            (a catalogue name or the properties of a virtual one)
    release -
    prepare materials                   master -> slave: the next trials' objects (at most
            MAX_PREPARE), so the slave's simulator computes them off its tick (sim/prepare.py)

`decode` refuses anything else with `MessageError` (a bad message is counted and dropped, never
acted on): unknown types, missing or mistyped fields, non-finite numbers, oversized messages.
"""

from __future__ import annotations

import math
from typing import Any

import orjson

#: Longest message accepted, bytes (a `control` with gains is < 1 kB).
MAX_BYTES = 16_384

#: Required fields per type and their kinds: "f" finite float, "b" bool, "i" int, "s" string,
#: "s?" string or null, "d" object, "d?" object or null, "f?" finite float or null, "m" a
#: material: a catalogue name, or {name, conductivity, density, specific_heat, group?} with
#: positive finite numbers (a virtual object); "ml" a list of materials.
SCHEMA: dict[str, dict[str, str]] = {
    "sig": {
        "t_s": "f",
        "temp_c": "f",
        "plate_c": "f",
        "flux_w": "f",
        "current_a": "f",
        "voltage_v": "f",
        "contact": "b",
        "faults": "i",
    },
    "est": {"t_s": "f", "object_temp_c": "f?", "effusivity": "f?", "exergy_in_j": "f"},
    "ping": {"t1": "f"},
    "pong": {"t1": "f", "t2": "f", "t3": "f"},
    "status": {"safety": "d", "material": "s?", "role": "s"},
    "ack": {"cid": "i"},
    "estop": {"reason": "s", "cid": "i"},
    "reset": {"cid": "i"},
    "control": {"coupling": "s?", "gains": "d?", "neutral_c": "f?", "guard": "b?", "cid": "i"},
    "touch": {"material": "m", "object_temp_c": "f", "cid": "i"},
    "release": {"cid": "i"},
    "prepare": {"materials": "ml", "cid": "i"},
}
#: The most objects one `prepare` may carry (as the runtime's own command, runtime/commands.py).
MAX_PREPARE = 64


class MessageError(ValueError):
    """A message that is not one of the link's: dropped and counted by the session."""


def encode(kind: str, seq: int, **fields: Any) -> bytes:
    """One message as bytes. Checked like a received one, so a station never sends garbage."""
    msg = {"type": kind, "seq": seq, **fields}
    data = orjson.dumps(msg)
    decode(data)
    return data


def _ok(kind: str, value: Any) -> bool:
    if kind.endswith("?"):
        if value is None:
            return True
        kind = kind[:-1]
    if kind == "f":
        return (
            isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        )
    if kind == "b":
        return isinstance(value, bool)
    if kind == "i":
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == "s":
        return isinstance(value, str) and len(value) <= 500
    if kind == "d":
        return isinstance(value, dict)
    if kind == "ml":
        return (
            isinstance(value, list)
            and len(value) <= MAX_PREPARE
            and all(_ok("m", v) for v in value)
        )
    if kind == "m":
        if isinstance(value, str):
            return _ok("s", value)
        return (
            isinstance(value, dict)
            and _ok("s", value.get("name"))
            and all(
                _ok("f", value.get(k)) and value[k] > 0
                for k in ("conductivity", "density", "specific_heat")
            )
            and (value.get("group") is None or _ok("s", value.get("group")))
        )
    return False


def decode(data: bytes | str) -> dict[str, Any]:
    """The message as a dict (its `type` and `seq` checked, its fields typed); MessageError."""
    if len(data) > MAX_BYTES:
        raise MessageError(f"message of {len(data)} bytes exceeds {MAX_BYTES}")
    try:
        msg = orjson.loads(data)
    except orjson.JSONDecodeError as exc:
        raise MessageError(f"not JSON: {exc}") from None
    if not isinstance(msg, dict):
        raise MessageError("a message is a JSON object")
    kind = msg.get("type")
    if kind not in SCHEMA:
        raise MessageError(f"unknown message type {kind!r}")
    if not _ok("i", msg.get("seq")) or msg["seq"] < 0:
        raise MessageError("seq must be a non-negative integer")
    for name, expected in SCHEMA[kind].items():
        if not _ok(expected, msg.get(name)):
            raise MessageError(f"{kind}.{name} must be of kind {expected}, got {msg.get(name)!r}")
    return msg  # type: ignore[no-any-return]
