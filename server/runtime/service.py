"""The server's side of the control loop: start it, hear it, command it, stop it safely.

`Runtime` lives on the server's asyncio event loop. It starts the control process (or, for
comparison benches, a thread: `runner="thread"`), waits for its hello, then drains the socket
whenever it is readable: sample batches go into the 60 s `SampleRing` and to every sample
listener (the recorder); stats are kept for `/api/health`; events go to the websocket
broadcaster and to every event listener; replies resolve the awaiting `command()`.

Listeners are plain callables run on the event loop; they must not block (the recorder's
`offer` only puts into a bounded queue). Nothing here can stall the loop: it is another process,
and its socket never blocks the loop's side.

Stopping: `stop()` asks the loop to stop, which puts both sides in the safe state and closes the
boards before it says bye; a loop that does not answer in time is sent SIGTERM (same path), then
SIGKILL. If the server process itself dies, the loop sees EOF on the socket and goes safe alone.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import itertools
import logging
import os
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import orjson

from server.control import ticktrace as tt
from server.runtime import realtime, tracefile, wire
from server.runtime.errors import CommandRefused, LoopTimedOut, LoopUnavailable
from server.runtime.fanout import Broadcaster
from server.runtime.parts import LoopSpec
from server.runtime.progress import LoopProgress
from server.runtime.ring import SampleRing

log = logging.getLogger("teletherm.runtime")

SampleListener = Callable[[np.ndarray], None]
EventListener = Callable[[dict[str, Any]], None]


#: The longest a control process that keeps making progress is waited for at start-up, s.
START_CAP_S = 600.0


def _cpu_time_s(pid: int) -> float | None:
    """User + system CPU time of a process, s (Linux /proc; None elsewhere or once it is gone)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


class Runtime:
    """Owns the control process and everything the server hears from it."""

    def __init__(
        self,
        spec: LoopSpec,
        *,
        runner: str = "process",
        history_s: float = 60.0,
        ws_period_s: float = 0.02,
        ws_max_frames: int = 100,
        start_timeout_s: float = 60.0,
    ) -> None:
        if runner not in ("process", "thread"):
            raise ValueError(f"runner must be 'process' or 'thread', got {runner!r}")
        if spec.trace_path is None:  # the loop writes its tick trace there, we read it
            spec = dataclasses.replace(spec, trace_path=tracefile.new_path())
        self.spec = spec
        self.trace: tracefile.TraceFile | None = None
        self._trace_summary: tuple[float, dict[str, Any]] = (0.0, {})
        self.runner = runner
        #: the CPUs this server process was moved to, off the loop's (None: not pinned)
        self.server_cpus: list[int] | None = None
        self.history_s = history_s
        self.ws_period_s = ws_period_s
        self.ws_max_frames = ws_max_frames
        self.start_timeout_s = start_timeout_s
        self.hello: dict[str, Any] = {}
        self.columns: tuple[str, ...] = ()
        self.stats: dict[str, Any] = {}
        self.events: deque[dict[str, Any]] = deque(maxlen=200)
        self.sample_listeners: list[SampleListener] = []
        self.event_listeners: list[EventListener] = []
        self.running = False
        self.ended = False
        self.bye: dict[str, Any] | None = None
        self.samples_received = 0
        self.batches_received = 0
        self.bad_packets = 0
        self._ids = itertools.count(1)
        self._pending: dict[int, asyncio.Future[dict[str, Any]]] = {}
        self._sock: socket.socket | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._thread: threading.Thread | None = None
        self._flush_task: asyncio.Task[None] | None = None
        self._aloop: asyncio.AbstractEventLoop | None = None
        self.ring: SampleRing | None = None
        self.broadcaster: Broadcaster | None = None
        #: the loop's own tick progress against wall time (stalled? late?), for health/runner
        self.progress = LoopProgress(spec.rate_hz)
        self._tick_col = -1

    # -- start -----------------------------------------------------------------------------------
    async def _await_hello(self, sock: socket.socket) -> bytes:
        """The control process's first packet. A starting process that is making progress (its
        CPU time grows: imports on a loaded machine took 9-68 s here, issue 14 item 4) is waited
        for up to `START_CAP_S`; one that has made none for `start_timeout_s`, or has exited, is
        given up. A thread runner (no process to watch) gets `start_timeout_s`."""
        assert self._aloop is not None
        recv = asyncio.ensure_future(self._aloop.sock_recv(sock, 1 << 16))
        began = last_progress = time.monotonic()
        cpu = -1.0
        try:
            while True:
                done, _ = await asyncio.wait({recv}, timeout=1.0)
                if done:
                    return recv.result()
                now = time.monotonic()
                used = _cpu_time_s(self._proc.pid) if self._proc is not None else None
                if self._proc is not None and self._proc.poll() is not None:
                    raise OSError(f"exited with status {self._proc.returncode} during start-up")
                if used is not None and used > cpu:
                    cpu, last_progress = used, now
                if now - last_progress > self.start_timeout_s or now - began > START_CAP_S:
                    raise TimeoutError(
                        f"no hello after {now - began:.0f} s "
                        f"({now - last_progress:.0f} s without progress)"
                    )
        finally:
            recv.cancel()

    async def start(self) -> None:
        self._aloop = asyncio.get_running_loop()
        ours, theirs = wire.socketpair()
        self._sock = ours
        if self.runner == "process":
            fd = theirs.fileno()
            self._proc = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "server.runtime.control_process",
                    str(fd),
                    orjson.dumps(self.spec.to_dict()).decode(),
                ],
                pass_fds=(fd,),
                env={**os.environ, **(realtime.MALLOC_ENV if self.spec.mlock else {})},
            )
            theirs.close()
        else:
            from server.runtime.control_process import run_in_thread

            self._thread = run_in_thread(theirs, self.spec)
        ours.setblocking(False)
        try:
            packet = await self._await_hello(ours)
        except (TimeoutError, OSError) as exc:
            await self._reap(0.5)
            raise LoopUnavailable(f"the control loop did not start: {exc!r}") from exc
        if not packet:
            await self._reap(2.0)
            raise LoopUnavailable("the control loop exited during start-up")
        kind, hello = wire.decode(packet, 0)
        if kind != "hello" or "error" in hello:
            await self._reap(2.0)
            raise LoopUnavailable(f"the control loop could not start: {hello.get('error', kind)}")
        self.hello = hello
        rt = hello.get("realtime") or {}
        if (
            self.runner == "process"
            and rt.get("policy") == "SCHED_FIFO"
            and self.spec.cpu == "auto"
        ):
            cpus = rt.get("cpus") or []
            if len(cpus) == 1:  # the loop is alone on its CPU: keep this process off it
                self.server_cpus = realtime.pin_server(int(cpus[0]))
        with contextlib.suppress(OSError, ValueError):
            self.trace = tracefile.TraceFile.open(str(self.spec.trace_path))
        # Both ends have it mapped: its name can go now, so a server or a loop that dies
        # (SIGKILL) leaves nothing behind in /dev/shm.
        tracefile.remove(self.spec.trace_path)
        self.columns = tuple(hello["columns"])
        self._tick_col = self.columns.index("tick") if "tick" in self.columns else -1
        ncols = len(self.columns)
        self.ring = SampleRing(int(self.history_s * self.spec.rate_hz) + 1, ncols)
        self.broadcaster = Broadcaster(
            self.ring, self.columns, self.spec.rate_hz, self.ws_period_s, self.ws_max_frames
        )
        self.running = True
        self._aloop.add_reader(ours.fileno(), self._on_readable)
        self._flush_task = asyncio.create_task(self.broadcaster.run(), name="telemetry-flush")
        log.info(
            "control loop running: %s Hz, %s, %s, pid %s",
            self.spec.rate_hz,
            hello.get("mode"),
            hello.get("policy"),
            hello.get("pid"),
        )
        if self.spec.realtime and hello.get("policy") != "SCHED_FIFO":
            log.warning(
                "SCHED_FIFO was refused (it needs root, CAP_SYS_NICE or an rtprio limit): the "
                "control loop runs at %s and can miss deadlines on a busy machine",
                hello.get("policy"),
            )
        for warning in rt.get("warnings") or []:
            log.warning("control loop real-time set-up: %s", warning)
        log.info(
            "control loop: %s %s on CPUs %s, %s MiB locked; server on CPUs %s",
            rt.get("policy"),
            rt.get("priority"),
            rt.get("cpus"),
            int(rt.get("locked_kb") or 0) // 1024,
            self.server_cpus or "any",
        )

    # -- receive ---------------------------------------------------------------------------------
    def _on_readable(self) -> None:
        sock = self._sock
        assert sock is not None
        ncols = len(self.columns)
        for _ in range(1000):  # bounded: never starve the event loop
            try:
                packet = sock.recv(1 << 16)
            except BlockingIOError:
                return
            except OSError:
                packet = b""
            if not packet:
                self._ended("control loop closed its socket")
                return
            try:
                kind, msg = wire.decode(packet, ncols)
            except ValueError:
                self.bad_packets += 1
                continue
            if kind == "samples":
                self._on_samples(msg)
            elif kind == "stats":
                self.stats = msg
                loop = msg.get("loop") or {}
                with contextlib.suppress(KeyError, TypeError, ValueError):
                    self.progress.observe_stats(
                        time.monotonic(), int(loop["ticks"]), int(loop["missed_deadlines"])
                    )
            elif kind == "event":
                self._on_event(msg)
            elif kind == "reply":
                if self.stats:  # the reply carries the state the command left behind
                    for key in ("safety", "control"):
                        if isinstance(msg.get(key), dict):
                            self.stats[key] = msg[key]
                fut = self._pending.pop(int(msg.get("id") or 0), None)
                if fut is not None and not fut.done():
                    fut.set_result(msg)
            elif kind == "bye":
                self.bye = msg

    def _on_samples(self, rows: np.ndarray) -> None:
        assert self.ring is not None
        self.ring.append(rows)
        self.samples_received += rows.shape[0]
        self.batches_received += 1
        if self._tick_col >= 0 and rows.shape[0]:
            self.progress.observe_tick(time.monotonic(), int(rows[-1, self._tick_col]))
        for listener in self.sample_listeners:
            try:
                listener(rows)
            except Exception:
                log.exception("sample listener failed")

    def _on_event(self, msg: dict[str, Any]) -> None:
        self.events.append(msg)
        if self.broadcaster is not None:
            self.broadcaster.event(msg)
        for listener in self.event_listeners:
            try:
                listener(msg)
            except Exception:
                log.exception("event listener failed")

    def publish_event(self, msg: dict[str, Any]) -> None:
        """Publish an event made in the server, not the loop (e.g. a material identification):
        kept in `events`, sent to the websocket clients and to every event listener, exactly as
        the loop's own events. Call on the event loop."""
        self._on_event(msg)

    def _ended(self, why: str) -> None:
        if self.ended:
            return
        self.ended = True
        self.running = False
        if self._aloop is not None and self._sock is not None:
            with contextlib.suppress(Exception):
                self._aloop.remove_reader(self._sock.fileno())
        for fut in self._pending.values():
            if not fut.done():
                fut.set_exception(LoopUnavailable(why))
        self._pending.clear()
        self._on_event({"event": "loop_ended", "reason": why, "bye": self.bye})

    # -- command ---------------------------------------------------------------------------------
    async def command(self, op: str, timeout_s: float = 2.0, **args: Any) -> dict[str, Any]:
        """Send a command; the reply (with the tick it took effect at).

        Raises LoopUnavailable, LoopTimedOut or the CommandRefused the loop replied with."""
        if not self.running or self._sock is None or self._aloop is None:
            raise LoopUnavailable("the control loop is not running")
        cid = next(self._ids)
        fut: asyncio.Future[dict[str, Any]] = self._aloop.create_future()
        self._pending[cid] = fut
        try:
            self._sock.send(wire.encode_json("command", {"id": cid, "op": op, "args": args}))
        except OSError as exc:
            self._pending.pop(cid, None)
            raise LoopUnavailable(f"the control loop is not reachable: {exc}") from exc
        try:
            reply = await asyncio.wait_for(fut, timeout_s)
        except TimeoutError as exc:
            self._pending.pop(cid, None)
            raise LoopTimedOut("the control loop did not answer in time") from exc
        if not reply.get("ok"):
            raise CommandRefused.from_reply(reply)
        return reply

    # -- status ----------------------------------------------------------------------------------
    @property
    def t0_monotonic_s(self) -> float:
        return float(self.hello.get("t0_monotonic_s", 0.0))

    def status(self) -> dict[str, Any]:
        stats = self.stats or {}
        loop = dict(stats.get("loop") or {"rate_hz": self.spec.rate_hz})
        # before the loop's first stats (~250 ms after start): the same keys, no figures yet
        loop.setdefault("ticks", self.samples_received)
        loop.setdefault("pid", self.hello.get("pid"))
        loop.setdefault("policy", self.hello.get("policy"))
        loop.setdefault("missed_deadlines", 0)
        loop.setdefault("overruns", 0)
        loop.setdefault("uptime_s", 0.0)  # the loop's own clock: none of it counted yet
        for key in ("lateness_us", "compute_us"):
            loop.setdefault(key, {"p50": None, "p99": None, "max": None})
        loop["samples_received"] = self.samples_received
        loop["runner"] = self.runner
        loop["server_cpus"] = self.server_cpus
        loop["server_sched"] = realtime.this_process()
        loop["running"] = self.running
        loop["progress"] = self.progress.assess(time.monotonic())
        loop["trace"] = {**(loop.get("trace") or {}), **self.trace_summary()}
        bc = self.broadcaster
        return {
            "mode": self.hello.get("mode", "sim" if self.spec.simulated else "hardware"),
            "loop": loop,
            "links": stats.get("links", self.hello.get("links", {})),
            "safety": stats.get("safety", self.hello.get("safety", {"state": "unknown"})),
            "control": stats.get("control", self.hello.get("control", {})),
            "telemetry": {
                "clients": len(bc.subscribers) if bc else 0,
                "dropped_frames": sum(s.dropped_frames for s in bc.subscribers) if bc else 0,
                "per_client": [
                    {
                        "rate_hz": self.spec.rate_hz / s.step,
                        "format": s.fmt,
                        "sent_frames": s.sent_frames,
                        "queued_frames": len(s.frames),
                        "dropped_frames": s.dropped_frames,
                        "dropped_samples": s.dropped_samples,
                    }
                    for s in (bc.subscribers if bc else ())
                ],
            },
        }

    def trace_rows(self) -> np.ndarray:
        """The loop's tick trace as it is now (server.control.ticktrace.COLUMNS), oldest first;
        read from shared memory: the loop is not asked."""
        if self.trace is None:
            return np.empty((0, tt.NCOLS))
        return self.trace.rows()

    def trace_summary(self, window_s: float = 5.0, max_age_s: float = 0.2) -> dict[str, Any]:
        """The trace of the last `window_s`, summarized (ticktrace.summarize), at most every
        `max_age_s` (a few ms of numpy on the server's side)."""
        now = time.monotonic()
        at, cached = self._trace_summary
        if self.trace is None or now - at < max_age_s:
            return cached
        rows = self.trace.rows(last=max(1, round(window_s * self.spec.rate_hz)))
        summary = {
            "window_s": window_s,
            **tt.summarize(rows, 1e6 / self.spec.rate_hz, self.trace.late_us),
        }
        self._trace_summary = (now, summary)
        return summary

    # -- stop ------------------------------------------------------------------------------------
    async def stop(self, timeout_s: float = 3.0) -> None:
        """Stop the loop (it goes safe and closes the boards), then release everything."""
        if self._flush_task is not None:
            self._flush_task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._flush_task
            self._flush_task = None
        if self._sock is not None and not self.ended:
            with contextlib.suppress(OSError):
                self._sock.send(wire.encode_json("command", {"id": 0, "op": "stop", "args": {}}))
        deadline = time.monotonic() + timeout_s
        while not self.ended and self.bye is None and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        await self._reap(max(0.1, deadline - time.monotonic()))
        self._ended("stopped")
        if self.broadcaster is not None:
            self.broadcaster.close()
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    async def _reap(self, timeout_s: float) -> None:
        """Wait for the control process/thread to end; SIGTERM then SIGKILL if it does not."""
        if self._proc is not None:
            proc = self._proc
            for action in (None, proc.terminate, proc.kill):
                if action is not None and proc.poll() is None:
                    action()
                end = time.monotonic() + timeout_s
                while proc.poll() is None and time.monotonic() < end:
                    await asyncio.sleep(0.01)
                if proc.poll() is not None:
                    break
            if proc.poll() is None:
                proc.wait(1.0)
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, timeout_s)
        tracefile.remove(self.spec.trace_path)  # our mapping stays readable

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None
