"""The control process: the bilateral loop in its own interpreter, at real-time priority.

Why a separate process (docs/architecture.md has the measurements): in the server's process the
loop shares the GIL with uvicorn, the websocket fan-out and the recorder, and a full garbage
collection of the web server's heap holds the GIL for 20-25 ms (REFERENCES.md section 7). Here
the loop owns an interpreter with a small heap, frozen after start-up (`gc.freeze()`), runs at
SCHED_FIFO where permitted, alone on a CPU with its memory locked (server.runtime.realtime),
and sleeps to a spin window before each deadline (chosen from its measured wake-ups, at most
`spin_us`), then spins.

It talks to the server over one SOCK_SEQPACKET socket (server.runtime.wire): sample batches and
stats out, commands in, polled without blocking once per tick. It never blocks on that socket:
when the server does not drain it, sample batches and stats are dropped and counted; replies and
events are never dropped for that reason — they wait, in order, in a bounded outbox (`OUTBOX_MAX`
messages, ~minutes of events; overflow drops the oldest, counted as `dropped_messages` in the
stats) that is flushed without blocking at every tick. (This host's `net.unix.max_dgram_qlen`
is 10: the server falling ten packets behind is enough to fill the socket.) When the socket
reports EOF (the server died) or on SIGTERM or a `stop` command, the loop ends and both sides
are put in the safe state (`safe_off`) before the boards are closed — in a `finally`, whatever
happened.

Run as `python -m server.runtime.control_process FD SPEC_JSON` (the server does it), or in a
thread of the calling process with `run(sock, spec)` (`runner="thread"`, for comparison benches).
"""

from __future__ import annotations

import contextlib
import gc
import os
import signal
import socket
import sys
import threading
import time
from collections import deque
from typing import Any

import orjson

from drivers.base import Board, BoardError, Side
from server.control import ticktrace as tt
from server.control.errors import ControlError
from server.control.loop import LatencyStats, SchedulerCounters, SpinWindow, run_periodic
from server.control.session import ControlSession
from server.control.ticktrace import TickTrace
from server.runtime import realtime, wire
from server.runtime.commands import apply_command
from server.runtime.cpu import CpuWindow
from server.runtime.errors import BadArgument, CommandCrashed, CommandRefused
from server.runtime.parts import LoopSpec, build_supervisor, resolve, station_mode
from server.runtime.tracefile import TraceFile

#: Replies and events waiting for room in the socket. Generous (a trip or a contact is a few
#: messages; a reply one per command) but bounded: a server that never drains cannot grow us.
OUTBOX_MAX = 20_000


class ControlRuntime:
    """One run of the loop on a socket: build, hello, tick until stopped, go safe, bye."""

    def __init__(self, sock: socket.socket, spec: LoopSpec) -> None:
        self.sock = sock
        self.spec = spec
        self.stop_requested = False
        self.peer_gone = False
        self.sent_batches = 0
        self.dropped_batches = 0
        self.dropped_samples = 0
        self.tick_errors = 0
        self.publish_errors = 0
        self.last_error = ""
        self.policy = "SCHED_OTHER"
        self.realtime: dict[str, Any] = {}
        self._faults0 = 0
        self.boards: list[Board] = []
        self._built = False  # session, loop, stats and packer exist
        self._pending_replies: list[dict[str, Any]] = []
        self._outbox: deque[bytes] = deque()
        self.dropped_messages = 0
        self._contact = False
        self._state = ""
        self._next_stats = 0.0
        self.t0 = time.monotonic()

    # -- messages ------------------------------------------------------------------------------
    def send(self, packet: bytes | memoryview) -> bool:
        """Send without blocking; False (and counted by the caller) when the socket is full."""
        try:
            self.sock.send(packet, socket.MSG_DONTWAIT)
            return True
        except BlockingIOError:
            return False
        except OSError:  # EPIPE / ECONNRESET: the server is gone
            self.peer_gone = True
            return False

    def send_json(self, kind: str, body: dict[str, Any]) -> None:
        """Best effort (hello, stats, bye): dropped when the socket is full."""
        self.send(wire.encode_json(kind, body))

    def send_reliable(self, kind: str, body: dict[str, Any]) -> None:
        """A reply or an event: queued behind any earlier one, sent as soon as there is room."""
        if len(self._outbox) >= OUTBOX_MAX:
            self._outbox.popleft()
            self.dropped_messages += 1
        self._outbox.append(wire.encode_json(kind, body))
        self.flush_outbox()

    def flush_outbox(self) -> None:
        """Send queued replies and events, oldest first, until the socket is full. Never blocks."""
        box = self._outbox
        while box and not self.peer_gone:
            if not self.send(box[0]):
                return
            box.popleft()

    def event(self, name: str, **data: Any) -> None:
        self.send_reliable("event", {**data, "event": name, "t_s": time.monotonic() - self.t0})

    def poll_commands(self) -> None:
        while True:
            try:
                packet = self.sock.recv(65536, socket.MSG_DONTWAIT)
            except BlockingIOError:
                return
            except OSError:
                self.peer_gone = True
                return
            if not packet:
                self.peer_gone = True
                return
            try:
                kind, msg = wire.decode(packet, 0)
            except ValueError:
                continue
            if kind == "command":
                self._handle(msg)

    def _handle(self, msg: dict[str, Any]) -> None:
        op = str(msg.get("op", ""))
        reply: dict[str, Any] = {"id": msg.get("id"), "op": op, "ok": True}
        try:
            if op == "stop":
                self.stop_requested = True
            else:
                args = msg.get("args") or {}
                if not isinstance(args, dict):
                    raise BadArgument(f"args must be an object, got {args!r}", "args")
                reply.update(apply_command(self.session, op, args))
        except CommandRefused as exc:
            reply.update(ok=False, error=str(exc), field=exc.field, reason=exc.reason)
        except Exception as exc:  # a bad command must never stop the loop
            reply.update(
                ok=False, error=f"{type(exc).__name__}: {exc}", reason=CommandCrashed.reason
            )
        self._pending_replies.append(reply)

    # -- the loop ------------------------------------------------------------------------------
    def build(self) -> None:
        spec = self.spec
        self.boards = list(resolve(spec.boards_factory)(spec))
        for board in self.boards:
            board.connect()
        self.session = ControlSession(
            self.boards,
            build_supervisor(spec),
            rate_hz=spec.rate_hz,
            coupling=spec.coupling,
            gains=spec.gains,
            neutral_c=spec.neutral_c,
            controller_factory=resolve(spec.controller_factory),
            on_event=self.event,
            guard=spec.guard,
        )
        self.loop = self.session.loop
        self.stats = LatencyStats(spec.rate_hz, spec.stats_window_s)
        cpu_clock = time.thread_time if self.spec_thread else time.process_time
        self.cpu = CpuWindow(spec.stats_window_s, cpu=cpu_clock)
        self.counters = SchedulerCounters()
        self.spin = SpinWindow(spec.spin_us * 1e-6, spec.rate_hz, adapt=spec.spin_adapt)
        self.trace = self._make_trace()
        self.loop.trace = self.trace
        per_batch = max(1, round(spec.publish_period_s * spec.rate_hz))
        self.packer = wire.BatchPacker(len(self.loop.columns), per_batch)
        self._compute_col = self.loop.columns.index("compute_us")
        self._contact_col = self.loop.columns.index("contact")
        self._built = True

    def _make_trace(self) -> TickTrace:
        spec = self.spec
        capacity = max(1, round(spec.trace_s * spec.rate_hz))
        late_us = spec.trace_late_us if spec.trace_late_us is not None else 1e5 / spec.rate_hz
        if spec.trace_path:
            f = TraceFile.create(spec.trace_path, capacity, spec.rate_hz, late_us)
            return TickTrace(spec.rate_hz, f.ring, late_us=late_us, header=f.header)
        return TickTrace(spec.rate_hz, capacity=capacity, late_us=late_us)

    def hello(self) -> None:
        self._state = self.session.supervisor.state.value
        self.send_json(
            "hello",
            {
                "columns": list(self.loop.columns),
                "rate_hz": self.spec.rate_hz,
                "t0_monotonic_s": self.t0,
                "mode": station_mode(self.spec, self.boards),
                "policy": self.policy,
                "realtime": self.realtime,
                "pid": os.getpid(),
                "boards": [_board_info(b) for b in self.boards],
                "control": self.session.control_state(),
                "safety": self.session.safety(),
                "links": {_board_name(b, i): _link_stats(b) for i, b in enumerate(self.boards)},
                "trace": {"path": self.spec.trace_path, "late_us": self.trace.late_us},
            },
        )

    def tick(self, k: int, deadline: float, now: float, lateness_us: float) -> None:
        marks = self.trace.row
        self.poll_commands()
        marks[tt.M_COMMANDS] = time.monotonic()
        try:
            row = self.loop.tick(now, now - self.t0, lateness_us)
        except Exception as exc:  # a board or controller failure: trip, go safe, keep measuring
            self.tick_errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            self.loop.safe_off()
            with contextlib.suppress(Exception):
                self.session.supervisor.estop(f"loop error: {self.last_error}")
            if self.tick_errors == 1 or self.tick_errors % 1000 == 0:
                self.event("loop_error", error=self.last_error, count=self.tick_errors)
            row = None
        try:  # publishing must never stop the loop: count the failure and go on
            if row is not None:
                row[self._compute_col] = (time.monotonic() - now) * 1e6
                if self.packer.add(row):
                    self.flush()
                self._watch(row)
            for reply in self._pending_replies:
                reply["tick"] = self.loop.ticks
                reply["safety"] = self.session.safety()
                reply["control"] = self.session.control_state()
                self.send_reliable("reply", reply)
            self.flush_outbox()
        except Exception as exc:
            self.publish_errors += 1
            self.last_error = f"publish: {type(exc).__name__}: {exc}"
        finally:
            self._pending_replies.clear()
            marks[tt.M_PUBLISH] = time.monotonic()

    def flush(self) -> None:
        n = self.packer.n
        if n == 0:
            return
        if self.send(self.packer.take()):
            self.sent_batches += 1
        else:
            self.dropped_batches += 1
            self.dropped_samples += n

    def _watch(self, row: list[float]) -> None:
        """Events for contact changes, safety-state changes and the supervisor's own events."""
        contact = row[self._contact_col] != 0.0
        if contact != self._contact:
            self._contact = contact
            self.event("contact", contact=contact, tick=self.loop.ticks)
        sup = self.session.supervisor
        state = sup.state.value
        if state != self._state:
            self.event("safety_state", state=state, previous=self._state, tick=self.loop.ticks)
            self._state = state
            self._next_stats = 0.0  # health should show it now, not in 250 ms
        for ev in sup.pop_events():
            # A clip of the rendering (server/control/limiting.py) is its own event, for the
            # console and the trial; trips, e-stops and resets are `safety` events.
            self.event("limited" if ev.kind == "limited" else "safety", **ev.as_dict())

    def after_tick(self, slack_s: float) -> None:
        now = time.monotonic()
        # In a tick's slack; but never more than 1 s overdue, even when every tick is tight.
        if now >= self._next_stats and (
            slack_s > 0.6 / self.spec.rate_hz or now >= self._next_stats + 1.0
        ):
            self._next_stats = now + self.spec.stats_period_s
            self.spin.update()
            self.send_json("stats", self.status())

    def status(self) -> dict[str, Any]:
        snap = self.stats.snapshot()
        elapsed = time.monotonic() - self.t0
        return {
            "loop": {
                "rate_hz": self.spec.rate_hz,
                "ticks": self.counters.ticks,
                "missed_deadlines": self.counters.missed_deadlines,
                "overruns": self.counters.overruns,
                "lateness_us": snap["lateness_us"],
                "compute_us": snap["compute_us"],
                "window_s": snap["window_s"],
                "since_start": snap["since_start"],
                "policy": self.policy,
                "spin_us": self.spin.s * 1e6,
                "spin": self.spin.snapshot(),
                "realtime": self.realtime,
                "minor_faults": realtime.minor_faults() - self._faults0,
                "cpu_percent": self.cpu.percent(),
                "uptime_s": elapsed,
                "tick_errors": self.tick_errors,
                "publish_errors": self.publish_errors,
                "pid": os.getpid(),
                "last_error": self.last_error,
                "dropped_batches": self.dropped_batches,
                "dropped_samples": self.dropped_samples,
                "queued_messages": len(self._outbox),
                "dropped_messages": self.dropped_messages,
                "trace": {"late_us": self.trace.late_us, "since_start": self.trace.counts()},
            },
            "links": {_board_name(b, i): _link_stats(b) for i, b in enumerate(self.boards)},
            "safety": self.session.safety(),
            "control": self.session.control_state(),
        }

    spec_thread = False

    def run(self) -> int:
        """Build, run until stopped, go safe. Returns a process exit status."""
        self.t0 = time.monotonic()
        try:
            # Real-time first: threads the boards start (a serial reader) inherit the policy,
            # so the loop's own I/O is not starved by the machine's other work.
            spec = self.spec
            if self.spec_thread:  # a thread of the server: its process is not ours to change
                self.realtime = realtime.check()
            else:
                self.realtime = realtime.setup(spec.cpu, spec.realtime, spec.rt_priority)
            self.policy = self.realtime["policy"]
            try:
                self.build()
            except (BoardError, ControlError, OSError, ImportError, ValueError, TypeError) as exc:
                self.send_json("hello", {"error": f"{type(exc).__name__}: {exc}"})
                return 1
            # built: what it maps from now on is small; a loop that is not real-time (tests on a
            # shared machine) keeps its memory unlocked
            if spec.mlock and not self.spec_thread and self.policy == "SCHED_FIFO":
                refused = realtime.lock_memory()
                warnings = self.realtime["warnings"] + ([refused] if refused else [])
                self.realtime = realtime.check(warnings)
            self.trace.install_gc()
            gc.collect()
            gc.freeze()  # the start-up heap is never scanned again (REFERENCES.md section 7)
            self.t0 = time.monotonic()
            self._faults0 = realtime.minor_faults()
            self.cpu.start()
            self._next_stats = self.t0 + self.spec.stats_period_s
            self.hello()
            run_periodic(
                self.spec.rate_hz,
                self.tick,
                lambda: self.stop_requested or self.peer_gone,
                spin_s=self.spec.spin_us * 1e-6,
                stats=self.stats,
                counters=self.counters,
                after_tick=(self.after_tick,),
                t0=self.t0,
                trace=self.trace,
                spin=self.spin,
            )
            return 0
        finally:
            self._shutdown()

    def _shutdown(self) -> None:
        if self._built:
            self.trace.uninstall_gc()
        for board in self.boards:
            with contextlib.suppress(Exception):
                board.safe_off()
        for board in self.boards:
            with contextlib.suppress(Exception):
                board.close()
        if self._built:
            self.flush()
        self._drain_outbox(1.0)
        if self._built:
            with contextlib.suppress(Exception):
                self.send_json("stats", self.status())
        self.send_json("bye", {"safe": True, "peer_gone": self.peer_gone})

    def _drain_outbox(self, timeout_s: float) -> None:
        """At the end (the drive is already off): give queued messages up to `timeout_s`."""
        end = time.monotonic() + timeout_s
        while self._outbox and not self.peer_gone and time.monotonic() < end:
            self.flush_outbox()
            if self._outbox:
                time.sleep(0.002)


def _board_name(board: Board, index: int) -> str:
    try:
        sides = "+".join(s.value for s in board.info.sides)
    except Exception:
        sides = str(index)
    return sides


def _board_info(board: Board) -> dict[str, Any]:
    info = board.info
    return {
        "board_id": info.board_id,
        "sides": [s.value for s in info.sides],
        "simulated": info.simulated,
        "firmware": info.firmware,
        "protocol_version": info.protocol_version,
    }


def _link_stats(board: Board) -> dict[str, Any]:
    try:
        return board.stats().as_dict()
    except Exception as exc:
        return {"error": str(exc)}


def run_in_thread(sock: socket.socket, spec: LoopSpec) -> threading.Thread:
    """The same runtime in a daemon thread of this process (for comparison only)."""
    rt = ControlRuntime(sock, spec)
    rt.spec_thread = True
    thread = threading.Thread(target=rt.run, name="teletherm-control", daemon=True)
    thread.start()
    return thread


def main(argv: list[str]) -> int:
    fd = int(argv[1])
    spec = LoopSpec.from_dict(orjson.loads(argv[2]))
    sock = socket.socket(fileno=fd)
    rt = ControlRuntime(sock, spec)

    def _term(_signum: int, _frame: Any) -> None:
        rt.stop_requested = True

    signal.signal(signal.SIGTERM, _term)
    # Ctrl-C reaches the whole process group: the server decides when the loop stops (and the
    # loop stops by itself when the server is gone), so the loop ignores SIGINT.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    return rt.run()


if __name__ == "__main__":
    sys.exit(main(sys.argv))

__all__ = ["ControlRuntime", "LoopSpec", "Side", "main", "run_in_thread"]
