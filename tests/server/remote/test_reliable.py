"""Commands over a lossy, reordering link: each applied once and in order (reliable.py).

A seeded lossy channel between a real `CommandSender` and `CommandReceiver`, stepped by hand
(no clock): whatever is lost or reordered, the receiver releases every command exactly once in
the order it was sent, and an e-stop ahead of a gap is flagged for at once.
"""

from __future__ import annotations

import random

import pytest

from server.remote.reliable import (
    MAX_PENDING,
    RTO_MAX_S,
    RTO_MIN_S,
    RTO_UNKNOWN_S,
    CommandReceiver,
    CommandSender,
    rto_s,
)


def msg(kind: str, fields: dict[str, object]) -> dict[str, object]:
    return {"type": kind, **fields}


def test_every_command_arrives_once_and_in_order_through_loss_and_reordering() -> None:
    rng = random.Random(17)
    tx, rx = CommandSender(), CommandReceiver()
    kinds = ["touch", "release", "control", "reset", "prepare"]
    wire: list[dict[str, object]] = []  # in flight to the receiver
    applied: list[int] = []
    now = 0.0
    for i in range(200):
        wire.append(msg(kinds[i % len(kinds)], tx.new(kinds[i % len(kinds)], {"n": i}, now)))
    while tx.pending and now < 1000.0:
        now += 0.1
        wire += [msg(k, f) for k, f in tx.due(now, 0.3)]
        rng.shuffle(wire)  # reordered
        delivered, wire = wire[: len(wire) // 2 + 1], wire[len(wire) // 2 + 1 :]
        for m in delivered:
            if rng.random() < 0.4:  # lost
                continue
            released, _ = rx.accept(m)
            applied += [int(r["n"]) for r in released]  # type: ignore[call-overload]
            if rng.random() < 0.6:  # the ack may be lost too
                tx.ack(rx.delivered)
    assert applied == list(range(200))
    assert tx.pending == 0 and tx.retransmitted > 0 and rx.duplicates > 0 and rx.held_total > 0


def test_an_estop_ahead_of_a_gap_is_applied_at_once_and_again_in_its_place() -> None:
    tx, rx = CommandSender(), CommandReceiver()
    reset = msg("reset", tx.new("reset", {}, 0.0))
    estop = msg("estop", tx.new("estop", {"reason": "pressed"}, 0.0))
    released, early = rx.accept(estop)  # the reset before it was lost
    assert released == [] and early
    released, early = rx.accept(reset)  # its retransmission: the reset, then the e-stop again
    assert [m["type"] for m in released] == ["reset", "estop"] and not early


def test_a_duplicate_is_not_applied_twice_and_a_command_without_an_id_never() -> None:
    tx, rx = CommandSender(), CommandReceiver()
    touch = msg("touch", tx.new("touch", {"material": "copper"}, 0.0))
    assert len(rx.accept(touch)[0]) == 1
    assert rx.accept(touch) == ([], False) and rx.duplicates == 1
    assert rx.accept({"type": "release"}) == ([], False)
    assert rx.accept({"type": "release", "cid": True}) == ([], False)
    assert rx.accept({"type": "release", "cid": 2 + MAX_PENDING}) == ([], False)
    assert rx.refused == 3


def test_the_retransmission_timeout_follows_the_round_trip_within_bounds() -> None:
    assert rto_s(float("nan")) == RTO_UNKNOWN_S
    assert rto_s(0.0) == RTO_MIN_S
    assert rto_s(0.4) > 0.4
    assert rto_s(10.0) == RTO_MAX_S


def test_only_commands_are_numbered() -> None:
    with pytest.raises(ValueError, match="not a command"):
        CommandSender().new("sig", {}, 0.0)
