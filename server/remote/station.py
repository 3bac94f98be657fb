"""One station's end of the link: the session with its peer, its watchdog, and what it reports.

`LinkStation` is attached to the station's `Runtime` (server/app.py): it hears every sample
batch (and sends its own side's latest signals as `sig`, one per batch, ~200 Hz), every loop
event (forwarding the experimenter's e-stop, reset, coupling and the simulated object to the
slave), and runs one `serve(peer)` at a time — the slave for a master that dialled in
(server/api/link.py), the master for the connection it dialled (server/remote/client.py).

In a session, both ends run the same tasks: receive (decode, count, act), ping (the clock
exchange every `ping_period_s`), signals, status (safety state and identified material), the
watchdog, and the commands' retransmitter and applier: commands (e-stop, reset, coupling,
touch, release, prepare) are numbered, acknowledged and retried until delivered, and applied
once, in order (server/remote/reliable.py); the signals are best-effort. The peer's `sig`
goes, mapped onto the local loop's clock with the estimated offset, into the control process
(server/remote/feed.py), where `RemoteSideBoard` is the peer's side.

Link loss (no message for `watchdog_s`, or the connection ends): the state becomes `lost`, the
station latches its own e-stop ("link lost: ..."), and the loss is kept in `status()` with the
times it took (`detected_after_s`: last message to detection; `drive_off_after_s`: last message
to the loop's first safe tick, from the loop's own event times). The control process does not
wait for this: its remote board goes stale after the same time and the supervisor trips on its
own. A new connection carries signals again, but the drives stay off until the experimenter
resets (the master's reset is forwarded to the slave): reconnection never resumes by itself.

Clocks: a station's clock is its loop's sample time (`time.monotonic() - runtime.t0_monotonic_s`),
so the offset maps the peer's sample times onto the local samples' axis directly.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from server.remote import messages
from server.remote.clock import ClockEstimator
from server.remote.feed import OUT, Estimate, FeedReceiver, FeedSample, FeedSender
from server.remote.gaps import GapLog
from server.remote.quality import LinkQuality
from server.remote.reliable import COMMAND_TYPES, CommandReceiver, CommandSender, rto_s
from server.remote.transport import Peer, PeerClosed

log = logging.getLogger("teletherm.link")

#: Each station's own side in the sample row: (temp, plate, flux, current, voltage, contact).
SIDE_COLUMNS: dict[str, tuple[str | None, ...]] = {
    # the finger's presence on the display is no sample column: the master sends no contact
    "master": (
        "T_display_c",
        "T_display_plate_c",
        "phi_master_w",
        "i_master_a",
        "v_master_v",
        None,
    ),
    "slave": ("T_robot_c", "T_robot_plate_c", "phi_slave_w", "i_slave_a", "v_slave_v", "contact"),
}
#: What each role acts on from its peer (anything else is counted as refused, never applied).
ACCEPTS = {
    "master": frozenset({"sig", "est", "ping", "pong", "status", "estop", "ack"}),
    "slave": frozenset(
        {
            "sig",
            "est",
            "ping",
            "pong",
            "status",
            "ack",
            "estop",
            "reset",
            "control",
            "touch",
            "release",
            "prepare",
        }
    ),
}
#: The reason prefix of an e-stop applied for the peer (never echoed back).
PEER_PREFIX = "peer: "
LOST_PREFIX = "link lost: "


class LinkBusy(Exception):
    """A second peer while one session runs (the slave serves one master at a time)."""


class LinkStation:
    """The link of one station (`role` "master" or "slave") to its peer."""

    #: The column a station's recordings add (`augment`): when the peer's columns of that row
    #: were sampled, on this station's axis (s).
    PEER_T_COLUMN = "peer_t_s"

    def __init__(
        self,
        runtime: Any,
        role: str,
        token: str,
        feed: str,
        *,
        watchdog_s: float = 0.3,
        ping_period_s: float = 0.2,
        status_period_s: float = 0.25,
        material: Callable[[], str | None] = lambda: None,
    ) -> None:
        if role not in SIDE_COLUMNS:
            raise ValueError(f"role must be master or slave, got {role!r}")
        self.runtime = runtime
        self.role = role
        self._token = token.encode()
        self.watchdog_s = float(watchdog_s)
        self.ping_period_s = ping_period_s
        self.status_period_s = status_period_s
        self.material = material
        self.feed = FeedSender(feed)
        #: the loop's coupling half's extras, out of the control process (server/remote/coupling.py)
        self.out_feed = FeedReceiver(feed + OUT)
        self.estimate: Estimate | None = None  # this station's latest, to send
        self.peer_estimate: dict[str, Any] | None = None
        self._est_reader = False
        self.state = "connecting" if role == "master" else "waiting"
        self.peer: Peer | None = None
        self.peer_name = ""
        self.sessions = 0
        self.refused = 0  # handshakes refused (bad token, busy)
        self.connect_errors = 0  # the master's failed dials
        self.last_connect_error = ""
        self.bad_messages = 0
        self.stalls = 0  # watchdog wake-ups so late that this process, not the link, was silent
        self._new_gap_logs()
        self.ignored = 0  # well-formed messages this role does not act on
        self.stale_sigs = 0  # sig older than the one already used (reordered on the way)
        self.unsynced_sigs = 0  # sig before the first clock exchange (no offset yet)
        self.sent = 0
        self.clock_est = ClockEstimator()
        self.quality = LinkQuality()
        #: commands both ways, per session: numbered, acknowledged, retried (reliable.py)
        self.tx_cmds = CommandSender()
        self.rx_cmds = CommandReceiver()
        self._apply_q: asyncio.Queue[dict[str, Any]] = asyncio.Queue()
        self._applying = False
        self.last_rx_s = math.nan
        self.last_sig_seq = -1
        self.peer_status: dict[str, Any] = {}
        self.peer_signal: dict[str, Any] | None = None  # the latest, on the local clock
        self.last_loss: dict[str, Any] | None = None
        self.losses = 0
        self.peer_samples: deque[tuple[float, float, float, bool]] = deque(maxlen=12_000)
        #: (arrival, the sample's own time), both on the local axis, for `augment`: ~5 s at 200 Hz
        self._arrivals: deque[tuple[float, float]] = deque(maxlen=1000)
        self._seq = 0
        self._latest: np.ndarray | None = None
        self._sig_ready = asyncio.Event()
        self._send_lock = asyncio.Lock()
        self._tasks: set[asyncio.Task[Any]] = set()
        self._safe_times: deque[float] = deque(maxlen=64)  # loop times of trips / e-stops
        #: the master's simulated object: touched (True), released (False), never (None)
        self.object_touched: bool | None = None
        self._cols: tuple[int | None, ...] = ()
        self.closing = False

    def _new_gap_logs(self) -> None:
        """Gaps in the signals received and sent, and in this process's wake-ups: kept across
        sessions (a loss's own gap is what explains it; each entry has its time)."""
        threshold = min(0.1, self.watchdog_s / 4.0)
        self.gaps = {name: GapLog(threshold) for name in ("sig_in", "sig_out", "loop_lag")}

    # -- clock ---------------------------------------------------------------------------------
    def clock(self) -> float:
        """This station's clock: its loop's sample time, s."""
        return time.monotonic() - float(self.runtime.t0_monotonic_s)

    def check_token(self, token: str | None) -> bool:
        ok = token is not None and hmac.compare_digest(token.encode(), self._token)
        if not ok:
            self.refused += 1
        return ok

    # -- runtime listeners (on the event loop, must not block) --------------------------------
    def _on_out_feed(self) -> None:
        """The control process's estimates (readable socket): keep the latest, send it."""
        self.out_feed.drain()
        for event in self.out_feed.events:
            if event.get("event") == "prepare" and self.role == "master" and self.state == "up":
                materials = event.get("materials")
                if isinstance(materials, list):
                    self._spawn(self._send_command("prepare", materials=materials))
            if event.get("event") == "touch":
                self.object_touched = True
            if event.get("event") == "touch" and self.role == "master" and self.state == "up":
                self._spawn(
                    self._send_command(
                        "touch",
                        material=event.get("material"),
                        object_temp_c=float(event.get("object_temp_c", math.nan)),  # type: ignore[arg-type]
                    )
                )
        self.out_feed.events.clear()
        est = self.out_feed.estimate
        if est is None or est is self.estimate:
            return
        self.estimate = est
        if self.peer is not None and self.state == "up":
            self._spawn(
                self._send(
                    "est",
                    t_s=est.time_mono_s - float(self.runtime.t0_monotonic_s),
                    object_temp_c=est.object_temp_c if math.isfinite(est.object_temp_c) else None,
                    effusivity=est.effusivity if math.isfinite(est.effusivity) else None,
                    exergy_in_j=est.exergy_in_j if math.isfinite(est.exergy_in_j) else 0.0,
                )
            )

    def on_samples(self, rows: np.ndarray) -> None:
        if len(rows):
            self._latest = rows[-1]
            self._sig_ready.set()

    def augment(self, rows: np.ndarray) -> np.ndarray:
        """`rows` with `PEER_T_COLUMN` appended: for each row, the sampling time (local axis) of
        the peer's signal the loop held at that row's tick, i.e. the latest one that had arrived
        by the row's `t_s` (the control process drains the feed at its next tick: within one
        tick of the arrival the server saw). NaN before the first signal. So a recording shows
        both sides on one axis: the peer's columns belong at `peer_t_s`, the local ones at
        `t_s`; `t_s - peer_t_s` is the age of the peer's signal in that row (the delay)."""
        peer_t = np.full((rows.shape[0], 1), np.nan)
        if self._arrivals and rows.shape[0]:
            arr = np.asarray(self._arrivals)
            t_rows = rows[:, self._t_index()]
            idx = np.searchsorted(arr[:, 0], t_rows, side="right") - 1
            ok = idx >= 0
            peer_t[ok, 0] = arr[idx[ok], 1]
        return np.hstack((rows, peer_t))

    def _t_index(self) -> int:
        return list(self.runtime.columns).index("t_s")

    def on_event(self, msg: dict[str, Any]) -> None:
        name = msg.get("event")
        if name == "safety" and msg.get("kind") in ("trip", "estop"):
            t = msg.get("time_s")
            if isinstance(t, float | int):
                self._safe_times.append(float(t) - float(self.runtime.t0_monotonic_s))
        if name == "estop":
            self._safe_times.append(float(msg.get("t_s", self.clock())))
        if name == "release":  # (also while the link is down: sent at the next session's start)
            self.object_touched = False
        if self.peer is None or self.state != "up":
            return
        if name == "estop":
            reason = str(msg.get("reason", ""))
            if not reason.startswith((PEER_PREFIX, LOST_PREFIX)):
                self._spawn(self._send_command("estop", reason=reason[:400]))
        if self.role != "master":
            return
        if name == "reset":
            self._spawn(self._send_command("reset"))
        elif name == "mode":
            self._spawn(
                self._send_command(
                    "control",
                    coupling=msg.get("coupling"),
                    gains=msg.get("gains"),
                    neutral_c=msg.get("neutral_c"),
                    guard=msg.get("guard"),
                )
            )
        elif name == "release":  # (a touch goes with its properties: `_on_out_feed`)
            self._spawn(self._send_command("release"))

    # -- a session -----------------------------------------------------------------------------
    async def serve(self, peer: Peer, name: str = "") -> str:
        """Run one session with `peer` until it is lost; returns why it ended."""
        if self.peer is not None:
            self.refused += 1
            raise LinkBusy("a peer is already connected")
        self.peer = peer
        self.peer_name = name
        self.sessions += 1
        self.state = "up"
        self.clock_est = ClockEstimator()
        self.quality = LinkQuality()
        self.tx_cmds = CommandSender()
        self.rx_cmds = CommandReceiver()
        self._apply_q = asyncio.Queue()
        self.last_sig_seq = -1
        self.last_rx_s = self.clock()
        if not self._est_reader:
            asyncio.get_running_loop().add_reader(self.out_feed.sock.fileno(), self._on_out_feed)
            self._est_reader = True
        log.info("link up with %s (session %d)", name or "peer", self.sessions)
        if self.role == "master":  # the slave's halves follow the master's, even after a loss
            if self.object_touched is False:  # a release given while the link was down
                self._spawn(self._send_command("release"))  # (letting go is always safe)
            control = (self.runtime.status().get("control") or {}) if self.runtime else {}
            self._spawn(
                self._send_command(
                    "control",
                    coupling=control.get("coupling"),
                    gains=None,
                    neutral_c=control.get("neutral_c"),
                    guard=control.get("guard"),
                )
            )
        tasks = [
            asyncio.create_task(self._receive(peer)),
            asyncio.create_task(self._pinger()),
            asyncio.create_task(self._signals()),
            asyncio.create_task(self._status()),
            asyncio.create_task(self._watchdog()),
            asyncio.create_task(self._retransmitter()),
            asyncio.create_task(self._applier()),
        ]
        reason = "ended"
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for task in done:
                exc = task.exception()
                reason = str(exc) or type(exc).__name__ if exc is not None else str(task.result())
                break
        finally:
            for task in tasks:
                task.cancel()
            for task in tasks:
                with contextlib.suppress(BaseException):
                    await task
            self.peer = None
            if not self.closing:
                await self._lost(reason)
            await peer.close(1011 if not self.closing else 1001, reason[:100])
        return reason

    async def _lost(self, reason: str) -> None:
        t = self.clock()
        self.state = "lost"
        self.losses += 1
        safety = (self.runtime.status().get("safety") or {}) if self.runtime else {}
        self.last_loss = {
            "t_s": t,
            "reason": reason,
            "last_rx_t_s": self.last_rx_s,
            "detected_after_s": t - self.last_rx_s,
            "safety_at_detection": safety.get("state"),
        }
        log.warning("link lost (%s): e-stop", reason)
        with contextlib.suppress(Exception):
            self.runtime.publish_event({"event": "link", "state": "lost", "reason": reason})
        try:
            await self.runtime.command("estop", reason=f"{LOST_PREFIX}{reason}"[:400])
        except Exception as exc:  # the loop's own stale trip still holds the drive off
            log.error("could not e-stop on link loss: %s", exc)

    async def _send(self, kind: str, **fields: Any) -> None:
        peer = self.peer
        if peer is None:
            return
        self._seq += 1
        data = messages.encode(kind, self._seq, **fields)
        async with self._send_lock:
            await peer.send(data)
        self.sent += 1

    async def _send_command(self, kind: str, **fields: Any) -> None:
        """A command: numbered and remembered until the peer acknowledges it (reliable.py)."""
        if self.peer is None:
            return
        await self._send(kind, **self.tx_cmds.new(kind, fields, self.clock()))

    async def _retransmitter(self) -> str:
        """Send again every command the peer has not acknowledged within the RTO."""
        while True:
            await asyncio.sleep(0.05)
            rto = rto_s(self.clock_est.rtt_stats()["p50"] if self.clock_est.count else math.nan)
            for kind, fields in self.tx_cmds.due(self.clock(), rto):
                await self._send(kind, **fields)

    async def _applier(self) -> str:
        """The peer's commands, one at a time in their order (each awaited by the loop)."""
        while True:
            msg = await self._apply_q.get()
            self._applying = True
            try:
                await self._apply(msg)
            finally:
                self._applying = False

    async def _receive(self, peer: Peer) -> str:
        while True:
            try:
                data = await peer.recv()
            except PeerClosed as exc:
                return f"connection closed: {exc}"
            t = self.clock()
            try:
                msg = messages.decode(data)
            except messages.MessageError:
                self.bad_messages += 1
                continue
            self.last_rx_s = t
            self.quality.seen(msg["seq"])
            await self._handle(msg, t)

    async def _handle(self, msg: dict[str, Any], t: float) -> None:
        kind = msg["type"]
        if kind in COMMAND_TYPES:
            self._on_command(msg)
            return
        if kind not in ACCEPTS[self.role]:
            self.ignored += 1
            return
        if kind == "sig":
            self._on_sig(msg, t)
        elif kind == "est":
            self._on_est(msg)
        elif kind == "ping":  # answered beside the receiver, which never waits on a send
            self._spawn(self._send("pong", t1=msg["t1"], t2=t, t3=self.clock()))
        elif kind == "pong":
            self.clock_est.add(msg["t1"], msg["t2"], msg["t3"], t)
        elif kind == "status":
            self.peer_status = {k: msg[k] for k in ("safety", "material", "role")}
        elif kind == "ack":
            self.tx_cmds.ack(msg["cid"])

    def _on_command(self, msg: dict[str, Any]) -> None:
        """A command from the peer: acknowledged, then applied once, in order (reliable.py).
        One this role does not act on is acknowledged too (and counted as ignored), so the
        peer's sequence goes on."""
        released, early = self.rx_cmds.accept(msg)
        self._spawn(self._send("ack", cid=self.rx_cmds.delivered))
        if early or (
            msg["type"] == "estop" and released and (self._applying or not self._apply_q.empty())
        ):  # stopping waits for nothing; it is applied again in its place in the order
            self._spawn(self._apply(msg))
        for m in released:
            if m["type"] in ACCEPTS[self.role]:
                self._apply_q.put_nowait(m)
            else:
                self.ignored += 1

    async def _apply(self, msg: dict[str, Any]) -> None:
        kind = msg["type"]
        if kind == "estop":
            await self._command("estop", reason=f"{PEER_PREFIX}{msg['reason']}"[:400])
        elif kind == "reset":
            await self._command("reset")
        elif kind == "control":
            keys = ("coupling", "gains", "neutral_c", "guard")
            args = {k: msg[k] for k in keys if msg.get(k) is not None}
            args.pop("gains", None)  # the gains in force on the master are the master's own
            if args:
                await self._command("set_control", **args)
        elif kind == "touch":
            args = {"material": msg["material"], "object_temp_c": msg["object_temp_c"]}
            await self._command("touch", **args)
        elif kind == "release":
            await self._command("release")
        elif kind == "prepare":
            await self._command("prepare", materials=msg["materials"])

    def _on_sig(self, msg: dict[str, Any], t: float) -> None:
        if msg["seq"] <= self.last_sig_seq:
            self.stale_sigs += 1
            return
        self.last_sig_seq = msg["seq"]
        self.gaps["sig_in"].mark(t)
        offset = self.clock_est.offset_s
        self.quality.transit(t, msg["t_s"], offset)
        if not math.isfinite(offset):
            self.unsynced_sigs += 1
            return
        t_local = msg["t_s"] - offset
        self.peer_signal = {
            "t_s": t_local,
            "temp_c": msg["temp_c"],
            "flux_w": msg["flux_w"],
            "contact": msg["contact"],
        }
        self.peer_samples.append((t_local, msg["temp_c"], msg["flux_w"], msg["contact"]))
        self._arrivals.append((t, t_local))
        self.feed.send(
            FeedSample(
                t_local + float(self.runtime.t0_monotonic_s),
                msg["temp_c"],
                msg["plate_c"],
                msg["flux_w"],
                msg["current_a"],
                msg["voltage_v"],
                msg["contact"],
                msg["faults"],
                msg["seq"],
            )
        )

    def _on_est(self, msg: dict[str, Any]) -> None:
        offset = self.clock_est.offset_s
        if not math.isfinite(offset):
            return
        t_local = msg["t_s"] - offset
        self.peer_estimate = {k: msg[k] for k in ("object_temp_c", "effusivity", "exergy_in_j")}
        self.peer_estimate["t_s"] = t_local

        def nan(v: Any) -> float:
            return math.nan if v is None else float(v)

        self.feed.send(
            Estimate(
                t_local + float(self.runtime.t0_monotonic_s),
                nan(msg["object_temp_c"]),
                nan(msg["effusivity"]),
                float(msg["exergy_in_j"]),
            )
        )

    async def _command(self, op: str, **args: Any) -> None:
        try:
            await self.runtime.command(op, **args)
        except Exception as exc:
            log.warning("the peer's %s was not applied: %s", op, exc)

    async def _pinger(self) -> str:
        while True:
            await self._send("ping", t1=self.clock())
            await asyncio.sleep(self.ping_period_s)

    async def _status(self) -> str:
        while True:
            safety = (self.runtime.status().get("safety") or {}) if self.runtime else {}
            await self._send(
                "status",
                safety={"state": safety.get("state"), "estop": bool(safety.get("estop"))},
                material=self.material(),
                role=self.role,
            )
            await asyncio.sleep(self.status_period_s)

    async def _signals(self) -> str:
        cols = self._columns()
        while True:
            await self._sig_ready.wait()
            self._sig_ready.clear()
            row = self._latest
            if row is None:
                continue
            values = [float(row[i]) if i is not None else 0.0 for i in cols]
            if not all(math.isfinite(v) for v in values):
                continue  # never send what the peer would refuse; its watchdog judges silence
            temp, plate, flux, cur, volt, contact = values
            await self._send(
                "sig",
                t_s=float(row[self._t_col]),
                temp_c=temp,
                plate_c=plate,
                flux_w=flux,
                current_a=cur,
                voltage_v=volt,
                contact=contact != 0.0,
                faults=0,
            )
            self.gaps["sig_out"].mark(self.clock())

    def _columns(self) -> tuple[int | None, ...]:
        columns = list(self.runtime.columns)
        self._t_col = columns.index("t_s")
        return tuple(
            columns.index(name) if name is not None else None for name in SIDE_COLUMNS[self.role]
        )

    async def _watchdog(self) -> str:
        """Return (the session is lost) once no message has arrived for `watchdog_s`.

        Only while this process was awake to hear: after the event loop itself was stalled
        (a wake-up later than half the watchdog time: a starved server, a long GC), messages
        may be waiting in the socket, so the receiver gets a turn before silence is judged.
        The drive does not depend on this: the control process's own stale rule
        (server/remote/board.py) trips on the missing signals, starved server or not."""
        period = min(0.02, self.watchdog_s / 5.0)
        last_wake = self.clock()
        while True:
            await asyncio.sleep(period)
            now = self.clock()
            self.gaps["loop_lag"].add(now, max(0.0, now - last_wake - period))
            stalled = now - last_wake > self.watchdog_s / 2.0
            last_wake = now
            if stalled:
                self.stalls += 1
                continue
            age = now - self.last_rx_s
            if age > self.watchdog_s:
                return f"no message from the peer for {age:.3f} s (watchdog {self.watchdog_s:g} s)"

    def _spawn(self, coro: Any) -> None:
        async def quiet() -> None:
            with contextlib.suppress(PeerClosed):  # the session's end is the receiver's news
                await coro

        task = asyncio.get_running_loop().create_task(quiet())
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def close(self) -> None:
        self.closing = True
        peer = self.peer
        if peer is not None:
            await peer.close(1001, "station stopping")
        for task in list(self._tasks):
            task.cancel()
        if self._est_reader:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self.out_feed.sock.fileno())
        self.feed.close()
        self.out_feed.close()

    # -- what health shows -------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        """The link's figures for /api/health (non-finite numbers as null)."""
        return _finite_or_none(self._status_raw())

    def _status_raw(self) -> dict[str, Any]:
        est = self.clock_est
        q = self.quality
        best = est.best()
        rtts = est.rtt_stats()
        loss = dict(self.last_loss) if self.last_loss is not None else None
        if loss is not None:
            after = [t for t in self._safe_times if t >= loss["last_rx_t_s"]]
            if after:
                loss["drive_off_t_s"] = min(after)
                loss["drive_off_after_s"] = min(after) - loss["last_rx_t_s"]
            else:
                loss["drive_off_t_s"] = None
                loss["drive_off_after_s"] = None
        return {
            "role": self.role,
            "state": self.state,
            "peer": self.peer_name,
            "watchdog_s": self.watchdog_s,
            "t0_monotonic_s": float(self.runtime.t0_monotonic_s),
            "sessions": self.sessions,
            "losses": self.losses,
            "last_rx_age_s": self.clock() - self.last_rx_s if self.peer is not None else None,
            "clock": {
                "offset_s": est.offset_s,
                "error_bound_s": est.error_bound_s,
                "rtt_s": est.rtt_s,
                "rtt_min_s": rtts["min"],
                "rtt_p50_s": rtts["p50"],
                "rtt_max_s": rtts["max"],
                "exchanges": est.count,
                "rejected": est.rejected,
                "best_at_s": best.t4_s if best is not None else None,
            },
            "delay_s": q.delay_s,
            "delay": q.delay_stats(),
            "jitter_s": q.jitter_s,
            "loss_fraction": q.loss_fraction,
            "received": q.as_dict(),
            "sent": self.sent,
            "commands": {"out": self.tx_cmds.as_dict(), "in": self.rx_cmds.as_dict()},
            "stale_sigs": self.stale_sigs,
            "unsynced_sigs": self.unsynced_sigs,
            "bad_messages": self.bad_messages,
            "stalls": self.stalls,
            "gaps": {name: log.as_dict() for name, log in self.gaps.items()},
            "ignored": self.ignored,
            "refused": self.refused,
            "connect_errors": self.connect_errors,
            "last_connect_error": self.last_connect_error,
            "feed": {"sent": self.feed.sent, "dropped": self.feed.dropped},
            "peer_safety": self.peer_status.get("safety"),
            "peer_material": self.peer_status.get("material"),
            "peer_signal": self.peer_signal,
            "peer_estimate": self.peer_estimate,
            "last_loss": loss,
        }


def _finite_or_none(value: Any) -> Any:
    """JSON has no NaN: non-finite floats become None, recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_or_none(v) for v in value]
    return value
