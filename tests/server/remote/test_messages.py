"""The link's codec: what a station sends decodes to the same fields; anything else is refused."""

from __future__ import annotations

import math

import orjson
import pytest

from server.remote import messages
from server.remote.messages import MessageError, decode, encode


def test_a_signal_round_trips() -> None:
    data = encode(
        "sig", 7, t_s=1.5, temp_c=31.2, plate_c=30.0, flux_w=-0.4, current_a=0.2,
        voltage_v=0.5, contact=True, faults=0,
    )  # fmt: skip
    msg = decode(data)
    assert msg["type"] == "sig" and msg["seq"] == 7 and msg["contact"] is True
    assert msg["temp_c"] == 31.2


@pytest.mark.parametrize(
    "raw",
    [
        b"not json",
        b"[1, 2]",
        b'{"type": "drive", "seq": 1}',  # no such message: a peer cannot invent a command
        b'{"type": "ping", "seq": -1, "t1": 0}',
        b'{"type": "ping", "seq": 1}',
        b'{"type": "ping", "seq": 1, "t1": true}',  # a bool is no time
        b'{"type": "ping", "seq": 1, "t1": "0"}',
        b'{"type": "touch", "seq": 1, "material": "wood", "object_temp_c": null, "cid": 1}',
        b'{"type": "release", "seq": 1}',  # a command without its id cannot be acknowledged
        b'{"type": "reset", "seq": 1, "cid": "1"}',
    ],
)
def test_malformed_messages_are_refused(raw: bytes) -> None:
    with pytest.raises(MessageError):
        decode(raw)


def test_non_finite_numbers_are_refused() -> None:
    with pytest.raises(ValueError):
        encode("ping", 1, t1=math.nan)
    with pytest.raises(MessageError):
        decode(b'{"type": "ping", "seq": 1, "t1": Infinity}')


def test_oversized_messages_are_refused() -> None:
    big = orjson.dumps({"type": "estop", "seq": 1, "reason": "x" * messages.MAX_BYTES})
    with pytest.raises(MessageError, match="exceeds"):
        decode(big)


def test_a_touch_carries_a_catalogue_name_or_a_virtual_objects_properties() -> None:
    props = {"name": "v-1200", "conductivity": 0.5, "density": 1200.0, "specific_heat": 2400.0,
             "group": "virtual"}  # fmt: skip
    wood = encode("touch", 1, material="wood", object_temp_c=24.0, cid=1)
    assert decode(wood)["material"] == "wood"
    assert (
        decode(encode("touch", 2, material=props, object_temp_c=24.0, cid=2))["material"] == props
    )
    for bad in ({**props, "density": -1.0}, {**props, "conductivity": None}, {"name": "x"}, 3):
        with pytest.raises(MessageError):
            decode(orjson.dumps({"type": "touch", "seq": 3, "material": bad, "object_temp_c": 1,
                                        "cid": 3}))  # fmt: skip


def test_a_prepare_carries_the_next_objects_within_its_bound() -> None:
    props = {"name": "v-800", "conductivity": 0.3, "density": 900.0, "specific_heat": 1800.0}
    msg = decode(encode("prepare", 4, materials=["copper", props], cid=1))
    assert msg["materials"] == ["copper", props]
    too_many = ["copper"] * (messages.MAX_PREPARE + 1)
    for bad in (too_many, [{"name": "x"}], "copper", None):
        with pytest.raises(MessageError):
            decode(orjson.dumps({"type": "prepare", "seq": 5, "materials": bad, "cid": 1}))
