"""The control runtime driven tick by tick on a real socket, with the real parts (SimBoard,
Supervisor, make_controller): replies and events survive a full socket, the display hold follows
`display_setpoint` through the supervisor, a reset resets the controller, bad arguments are
refused naming them. No scheduler: each test calls `ControlRuntime.tick` itself with its own
clock, so nothing here depends on how loaded the machine is."""

from __future__ import annotations

import socket
from typing import Any

import numpy as np
import pytest

from drivers.base import DriveMode, Side
from drivers.sim.board import SimBoard
from server.control.schemes import make_controller
from server.runtime import wire
from server.runtime.control_process import ControlRuntime
from server.runtime.parts import LoopSpec

RATE_HZ = 500.0
DT_S = 1.0 / RATE_HZ


def small_pair() -> tuple[socket.socket, socket.socket]:
    """A seqpacket pair with small buffers, so a few batches fill it (as a starved server does)."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    for s in (a, b):
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8192)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8192)
    return a, b


class Driver:
    """A ControlRuntime with a hand-advanced clock and the server's end of its socket."""

    def __init__(self, **kw: Any) -> None:
        self.ours, theirs = small_pair()
        self.rt = ControlRuntime(theirs, LoopSpec(rate_hz=RATE_HZ, realtime=False, **kw))
        self.rt.build()
        self.rt.hello()
        self.k = 0
        self.ids = 0
        self.now = self.rt.t0
        self.received: list[tuple[str, Any]] = []

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            self.k += 1
            self.now = self.rt.t0 + self.k * DT_S
            self.rt.tick(self.k, self.now, self.now, 0.0)

    def command(self, op: str, **args: Any) -> int:
        self.ids += 1
        packet = wire.encode_json("command", {"id": self.ids, "op": op, "args": args})
        self.ours.send(packet)
        return self.ids

    def drain(self) -> None:
        ncols = len(self.rt.loop.columns)
        while True:
            try:
                packet = self.ours.recv(1 << 16, socket.MSG_DONTWAIT)
            except BlockingIOError:
                return
            self.received.append(wire.decode(packet, ncols))

    def replies(self) -> list[dict[str, Any]]:
        return [m for kind, m in self.received if kind == "reply"]

    def events(self, name: str) -> list[dict[str, Any]]:
        return [m for kind, m in self.received if kind == "event" and m["event"] == name]

    def close(self) -> None:
        self.ours.close()
        self.rt.sock.close()


def test_replies_and_events_wait_for_room_in_a_full_socket_in_order() -> None:
    d = Driver()
    try:
        n_rounds = 60
        for _ in range(n_rounds):  # the server reads nothing all this time
            d.command("estop", reason="full")
            d.command("reset")
            d.tick(10)  # one sample batch per 10 ticks at 500 Hz, 20 ms
        assert d.rt.dropped_batches > 0  # the socket was full: samples were dropped (by design)
        for _ in range(2000):  # the server catches up; the loop flushes on later ticks
            d.drain()
            d.tick()
            if len(d.replies()) >= 2 * n_rounds:
                break
        d.drain()
        replies = d.replies()
        assert [r["id"] for r in replies] == list(range(1, 2 * n_rounds + 1))
        assert [r["op"] for r in replies[:4]] == ["estop", "reset", "estop", "reset"]
        assert all(r["ok"] for r in replies)
        assert len(d.events("estop")) == n_rounds and len(d.events("reset")) == n_rounds
        ticks = [m["tick"] for kind, m in d.received if kind == "event" and "tick" in m]
        assert ticks == sorted(ticks)  # in order
        loop = d.rt.status()["loop"]
        assert loop["dropped_messages"] == 0 and loop["queued_messages"] == 0
    finally:
        d.close()


def test_outbox_overflow_is_bounded_and_counted(monkeypatch: pytest.MonkeyPatch) -> None:
    from server.runtime import control_process

    monkeypatch.setattr(control_process, "OUTBOX_MAX", 5)
    d = Driver()
    try:
        for _ in range(40):
            d.command("estop", reason="x")
            d.tick(10)
        loop = d.rt.status()["loop"]
        assert loop["queued_messages"] == 5 and loop["dropped_messages"] > 0
    finally:
        d.close()


def test_display_setpoint_holds_the_display_through_the_supervisor() -> None:
    d = Driver()
    try:
        d.tick(5)
        hold_c = 27.0
        d.command("display_setpoint", temp_c=hold_c)
        d.tick(int(10 * RATE_HZ))  # 10 s of simulated time, the display starts at 32 C
        board = d.rt.boards[0]
        assert isinstance(board, SimBoard)
        assert board.plant.truth().T_display_c == pytest.approx(hold_c, abs=0.05)
        d.drain()
        (reply,) = d.replies()
        assert reply["ok"] and reply["temp_c"] == hold_c
        assert reply["control"]["display_setpoint_c"] == hold_c
        # out of the display limits in force: refused, naming the field, the hold unchanged
        d.command("display_setpoint", temp_c=50.0)
        d.command("display_setpoint", temp_c="warm")
        d.tick()
        d.drain()
        bad = d.replies()[1:]
        assert [r["ok"] for r in bad] == [False, False]
        assert {r["field"] for r in bad} == {"temp_c"}
        assert {r["reason"] for r in bad} == {"invalid_argument"}
        assert "15-43" in bad[0]["error"]
        # the supervisor still has the last word: e-stop turns the held display off
        d.command("estop", reason="hold")
        d.tick(3)
        assert board.commands[Side.MASTER].mode is DriveMode.OFF
        d.command("reset")
        d.command("display_setpoint", temp_c=None)
        d.tick(2)
        assert d.rt.loop.master_override is None
        d.drain()
        assert d.replies()[-1]["control"]["display_setpoint_c"] is None
        assert [e["temp_c"] for e in d.events("display_setpoint")] == [hold_c, None]
    finally:
        d.close()


def test_reset_after_a_trip_restarts_the_controller() -> None:
    """After reset the controller answers exactly as a fresh one would to the same readings."""
    d = Driver(coupling="flux-temperature", neutral_c=30.0)
    try:
        d.tick(int(3 * RATE_HZ))  # the neutral PI integrates (display at 32 C, neutral 30 C)
        d.command("estop", reason="trip")
        d.tick(int(1 * RATE_HZ))
        d.command("reset")
        d.tick()  # applies the reset, then runs the tick
        m, s = d.rt.loop.last_readings[Side.MASTER], d.rt.loop.last_readings[Side.SLAVE]
        # the reset controller has seen one reading since (the reset tick's); so must `fresh`
        fresh = make_controller("flux-temperature", rate_hz=RATE_HZ, neutral_c=30.0)
        fresh.update(m, s)
        want = fresh.update(m, s)
        got = d.rt.loop.controller.update(m, s)
        assert abs(want[0].value) > 0.0
        assert np.isclose(got[0].value, want[0].value) and np.isclose(got[1].value, want[1].value)
    finally:
        d.close()


@pytest.mark.parametrize(
    ("op", "args", "reason", "field"),
    [
        ("no_such_op", {}, "unknown_command", "op"),
        ("set_control", {"coupling": "telepathy"}, "invalid_argument", "coupling"),
        ("set_control", {"neutral_c": 40.0}, "invalid_argument", "neutral_c"),
        ("set_control", {"gains": {"master_temp": {"kp": -1}}}, "invalid_argument", "gains"),
        ("set_control", {"gains": [1, 2]}, "invalid_argument", "gains"),
        ("set_control", {"couplng": "flux-flux"}, "invalid_argument", "couplng"),
        ("set_limits", {"display_max_c": "hot"}, "invalid_argument", "display_max_c"),
        ("set_limits", {"display_max_c": 99.0}, "invalid_argument", "display_max_c"),
        ("set_limits", {"absolute_max_c": 45.0}, "invalid_argument", "absolute_max_c"),
        ("touch", {"material": "unobtainium"}, "invalid_argument", "material"),
        (
            "touch",
            {"material": "pine", "object_temp_c": "warm"},
            "invalid_argument",
            "object_temp_c",
        ),
        ("touch", {"material": {"name": "x"}}, "invalid_argument", "material"),
        ("display_setpoint", {"temp_c": True}, "invalid_argument", "temp_c"),
        ("estop", {"cause": "gremlins"}, "invalid_argument", "cause"),
    ],
)
def test_bad_commands_are_refused_naming_the_argument_and_change_nothing(
    op: str, args: dict[str, Any], reason: str, field: str
) -> None:
    d = Driver(coupling="flux-flux")
    try:
        d.tick(2)
        before = d.rt.session.control_state()
        d.command(op, **args)
        d.tick()
        d.drain()
        (reply,) = d.replies()
        assert reply["ok"] is False and reply["reason"] == reason and reply["field"] == field
        assert reply["error"]  # a sentence, not a code
        assert d.rt.session.control_state() == before
        # e-stop latches even when its cause is refused; nothing else trips
        assert d.rt.session.supervisor.estopped is (op == "estop")
    finally:
        d.close()


def test_touch_and_release_reach_the_simulated_object() -> None:
    d = Driver()
    try:
        d.command("touch", material="copper", object_temp_c=20.0)
        for _ in range(int(0.2 * RATE_HZ)):  # the pressure switch's debounce
            d.tick()
            d.drain()
        assert d.rt.loop.last_readings[Side.SLAVE].contact
        d.command("release")
        for _ in range(int(0.2 * RATE_HZ)):
            d.tick()
            d.drain()
        assert not d.rt.loop.last_readings[Side.SLAVE].contact
        assert [r["ok"] for r in d.replies()] == [True, True]
        assert d.replies()[0]["material"] == "copper"
        assert [e["material"] for e in d.events("touch")] == ["copper"]
        assert len(d.events("release")) == 1
    finally:
        d.close()
