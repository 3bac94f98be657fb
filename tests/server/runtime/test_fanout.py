"""Ring buffer, wire packing, decimation and the drop-oldest per-client queue."""

from __future__ import annotations

import asyncio

import numpy as np
import orjson
import pytest

from server.runtime import wire
from server.runtime.fanout import Broadcaster, Subscriber, decode_binary, encode_samples
from server.runtime.ring import SampleRing

COLUMNS = ("t_s", "x", "tick")


def rows(first_tick: int, n: int) -> np.ndarray:
    ticks = np.arange(first_tick, first_tick + n, dtype=float)
    return np.column_stack((ticks * 1e-3, np.sin(ticks), ticks))


def test_ring_keeps_the_latest_rows_across_wraps() -> None:
    ring = SampleRing(capacity=10, ncols=3)
    reference: list[np.ndarray] = []
    tick = 1
    for n in (3, 4, 5, 7, 1, 12, 2):
        batch = rows(tick, n)
        ring.append(batch)
        reference.extend(batch)
        tick += n
    ref = np.array(reference)
    assert ring.total == len(ref)
    got, start = ring.since(0)
    assert start == len(ref) - 10
    np.testing.assert_array_equal(got, ref[-10:])
    got, start = ring.since(len(ref) - 4)
    np.testing.assert_array_equal(got, ref[-4:])
    got, _ = ring.since(len(ref) - 6, stop=len(ref) - 2)
    np.testing.assert_array_equal(got, ref[-6:-2])
    assert ring.since(len(ref))[0].shape == (0, 3)


def test_batch_packer_round_trips_through_the_wire_format() -> None:
    packer = wire.BatchPacker(ncols=3, capacity=4)
    data = rows(1, 4)
    full = [packer.add(list(r)) for r in data]
    assert full == [False, False, False, True]
    kind, got = wire.decode(bytes(packer.take()), 3)
    assert kind == "samples"
    np.testing.assert_array_equal(got, data)
    kind, body = wire.decode(wire.encode_json("event", {"kind": "trip", "x": float("nan")}), 3)
    assert kind == "event" and body == {"kind": "trip", "x": None}
    with pytest.raises(ValueError):
        wire.decode(b"S\x05\x00\x00\x00" + b"\x00" * 8, 3)
    with pytest.raises(ValueError):
        wire.decode(b"Zjunk", 3)


def test_binary_frames_are_column_major_float64() -> None:
    data = rows(5, 6)
    frame = encode_samples(data, COLUMNS, "binary")
    assert frame[:4] == b"TTS1" and len(frame) == 12 + data.size * 8
    n, ncols, cols = decode_binary(frame)
    assert (n, ncols) == (6, 3)
    np.testing.assert_array_equal(cols, data.T)
    msg = orjson.loads(encode_samples(data, COLUMNS, "json"))
    assert msg["type"] == "samples" and msg["data"]["tick"] == list(data[:, 2])


def test_decimation_keeps_multiples_of_the_step_and_history_joins_live() -> None:
    async def scenario() -> None:
        ring = SampleRing(1000, 3)
        bc = Broadcaster(ring, COLUMNS, rate_hz=1000.0)
        ring.append(rows(1, 95))
        bc.flush()
        sub, history = bc.subscribe(step=bc.step_for(100.0), history_s=0.05)
        assert bc.step_for(100.0) == 10
        assert list(history[:, 2]) == [50.0, 60.0, 70.0, 80.0, 90.0]  # the last 50 ms
        ring.append(rows(96, 30))
        bc.flush()
        kind, frame = await sub.next()  # type: ignore[misc]
        assert kind == "text"
        assert orjson.loads(frame)["data"]["tick"] == [100.0, 110.0, 120.0]
        with pytest.raises(ValueError):
            bc.step_for(2000.0)

    asyncio.run(scenario())


def test_a_full_queue_drops_the_oldest_and_says_so() -> None:
    async def scenario() -> None:
        sub = Subscriber(step=1, fmt="json", max_frames=3)
        for i in range(5):
            sub.offer(f"frame{i}".encode(), 10)
        assert sub.dropped_frames == 2 and sub.dropped_samples == 20
        _kind, notice = await sub.next()  # type: ignore[misc]
        assert orjson.loads(notice) == {
            "type": "dropped",
            "frames": 2,
            "total_frames": 2,
            "total_samples": 20,
        }
        got = [(await sub.next())[1] for _ in range(3)]  # type: ignore[index]
        assert got == [b"frame2", b"frame3", b"frame4"]  # the newest survive, in order
        sub.offer_event(b"event")
        sub.offer(b"frame5", 10)
        assert (await sub.next())[1] == b"event"  # type: ignore[index]  # events go first
        sub.close()
        assert await sub.next() is None

    asyncio.run(scenario())
