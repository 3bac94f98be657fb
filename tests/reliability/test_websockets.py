"""Websockets under bad input and slow or stuck clients, against the real server process.

Bad input (malformed JSON, unknown types, non-objects, binary where text is expected, a frame
over the size limit) must end in an error frame with the connection kept, or a clean close
(1000/1003/1007/1008/1009) — never an internal error (1011) or a traceback — and the server
must not notice: health answers and other clients keep streaming.

Slow clients (issue 8, the Foxglove lesson): 20 telemetry clients, 5 of which complete the
handshake and never read (raw sockets with a 4 kB receive buffer). The 15 readers must lose no
sample, the loop must keep its rate, the server's memory must stay flat while the stuck ones
fall behind, and a stuck client that finally reads is told how many frames it lost.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.reliability.wsraw import StuckClient, rss_bytes
from tests.support.server import ServerProcess, free_port

pytestmark = pytest.mark.process  # the real `teletherm serve` (or CLI) subprocess is the point

CLEAN_CLOSE = {1000, 1003, 1007, 1008, 1009}


def _subject_code(server: ServerProcess) -> str:
    with server.client() as api:
        subject = api.post("/api/subjects", json={"code": f"S-ws-{time.monotonic_ns()}"}).json()
        proto = api.post(
            "/api/protocols",
            json={
                "definition": {
                    "kind": "method_of_limits",
                    "name": f"ws-bad-input-{time.monotonic_ns()}",
                }
            },
        ).json()
        session = api.post(
            "/api/sessions", json={"subject_id": subject["id"], "protocol_id": proto["id"]}
        ).json()
    return str(session["join_code"])


BAD_MESSAGES: list[tuple[str, Any]] = [
    ("malformed json", "{"),
    ("truncated json", '{"type": "answer", "prompt_id": '),
    ("unknown type", '{"type": "launch-missiles"}'),
    ("not an object", "[1, 2, 3]"),
    ("a bare string", '"answer"'),
    ("null", "null"),
    ("deep nesting", "[" * 5000 + "]" * 5000),
    ("answer with wrong types", '{"type": "answer", "prompt_id": 5, "answer": {"x": 1}}'),
    ("binary frame", b"\x00\xff\xfe binary"),
]


def _probe(url: str, message: Any, until: str = '"error"') -> tuple[str, Any]:
    """One bad message: ('kept', replies) if the connection still works, else ('closed', code)."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    with connect(url, open_timeout=15, max_size=None, close_timeout=5) as ws:
        with contextlib.suppress(TimeoutError):
            ws.recv(timeout=10)  # the greeting (hello / the current subject message)
        try:
            ws.send(message)
            deadline = time.monotonic() + 5
            replies = []
            while time.monotonic() < deadline:
                try:
                    replies.append(ws.recv(timeout=max(0.05, deadline - time.monotonic())))
                except TimeoutError:
                    break
                if any(until in str(r) for r in replies):
                    break
            ws.ping().wait(5)  # still alive?
            return "kept", replies
        except ConnectionClosed as exc:
            return "closed", exc.rcvd.code if exc.rcvd else None


def _assert_unaffected(server: ServerProcess, log_before: int) -> None:
    assert server.health()["loop"]["ticks"] > 0
    new_log = server.log()[log_before:]
    assert "Traceback" not in new_log, new_log[-3000:]
    assert "Exception in ASGI application" not in new_log, new_log[-3000:]


@pytest.mark.parametrize(("label", "message"), BAD_MESSAGES, ids=[m[0] for m in BAD_MESSAGES])
def test_subject_websocket_bad_messages(shared_server, label: str, message: Any) -> None:
    code = _subject_code(shared_server)
    log_before = len(shared_server.log())
    outcome, detail = _probe(f"{shared_server.ws_base}/ws/subject/{code}", message)
    if outcome == "kept":
        assert any('"error"' in str(r) for r in detail), (
            f"{label}: the connection was kept but no error frame came back: {detail}"
        )
    else:
        assert detail in CLEAN_CLOSE, f"{label}: closed with {detail}, not cleanly"
    _assert_unaffected(shared_server, log_before)


@pytest.mark.parametrize(("label", "message"), BAD_MESSAGES, ids=[m[0] for m in BAD_MESSAGES])
def test_telemetry_websocket_bad_messages(shared_server, label: str, message: Any) -> None:
    """Telemetry takes no messages: it may ignore them, but must keep streaming or close cleanly."""
    log_before = len(shared_server.log())
    url = f"{shared_server.ws_base}/ws/telemetry?token={shared_server.token}&history=0&rate=100"
    outcome, detail = _probe(url, message, until='"samples"')
    if outcome == "closed":
        assert detail in CLEAN_CLOSE, f"{label}: closed with {detail}, not cleanly"
    else:
        assert any('"samples"' in str(r) or '"error"' in str(r) for r in detail), detail
    _assert_unaffected(shared_server, log_before)


@pytest.mark.parametrize("path", ["subject", "telemetry"])
def test_oversized_frame_is_refused_cleanly(shared_server, path: str) -> None:
    if path == "subject":
        url = f"{shared_server.ws_base}/ws/subject/{_subject_code(shared_server)}"
    else:
        url = f"{shared_server.ws_base}/ws/telemetry?token={shared_server.token}&history=0"
    log_before = len(shared_server.log())
    big = '{"type": "answer", "answer": "' + "x" * (17 * 1024 * 1024) + '"}'
    outcome, detail = _probe(url, big)
    if outcome == "closed":
        # The server refuses the frame from its header (1009) and closes while the client is
        # still sending the 17 MB: the unread bytes make the kernel reset the connection, so the
        # client may see no close frame at all (None). The server's side is checked below.
        assert detail in CLEAN_CLOSE | {None}, f"closed with {detail}, not cleanly"
    else:
        assert any('"error"' in str(r) for r in detail), "a 17 MB frame accepted silently"
    _assert_unaffected(shared_server, log_before)
    # ...and the same endpoint serves the next client.
    outcome, _ = _probe(url, "{}")
    assert outcome in ("kept", "closed")


# -- slow and stuck clients ----------------------------------------------------------------------
N_READERS = 15
N_STUCK = 5
STUCK_FOR_S = 16.0
BUSY_RATE_HZ = 200.0
READER_RATE_HZ = 100.0  # each reader's ?rate=: every 2nd tick


@pytest.fixture
def busy_server(tmp_path: Path) -> Iterator[ServerProcess]:
    # 200 Hz, not 1 kHz: the claim is that stuck clients cost the loop nothing, judged against
    # its own misses beside the readers alone; a SCHED_OTHER loop at 1 kHz on a busy machine
    # misses half its deadlines for reasons of its own, which drowns the comparison. (Not
    # SCHED_FIFO: a real-time loop that spins starves this machine's other test servers.)
    proc = ServerProcess(
        data_dir=tmp_path / "data", port=free_port(), env={"TELETHERM_RATE": str(BUSY_RATE_HZ)}
    )
    try:
        yield proc.start()
    finally:
        proc.stop()
        proc.kill()


class Readers(threading.Thread):
    """N websocket clients reading telemetry at ?rate=100; each notes gaps and drop notices."""

    def __init__(self, server: ServerProcess, n: int) -> None:
        super().__init__(daemon=True)
        self.url = f"{server.ws_base}/ws/telemetry?token={server.token}&history=0&rate=100"
        self.n = n
        self.stop = threading.Event()
        self.connected = threading.Event()
        self.samples = [0] * n
        self.max_gap_s = [0.0] * n
        self.dropped = [0] * n
        self.errors: list[str] = []

    def run(self) -> None:
        asyncio.run(self._main())

    async def _one(self, i: int, ready: asyncio.Event) -> None:
        from websockets.asyncio.client import connect

        last: float | None = None
        try:
            async with connect(self.url, max_size=None, open_timeout=30) as ws:
                ready.set()
                while not self.stop.is_set():
                    try:
                        raw = await asyncio.wait_for(ws.recv(), timeout=1.0)
                    except TimeoutError:
                        continue
                    frame = json.loads(raw)
                    if frame["type"] == "dropped":
                        self.dropped[i] += int(frame["frames"])
                    elif frame["type"] == "samples":
                        t = frame["data"]["t_s"]
                        if last is not None and t:
                            self.max_gap_s[i] = max(self.max_gap_s[i], t[0] - last)
                        if t:
                            last = t[-1]
                        self.samples[i] += len(t)
        except Exception as exc:
            self.errors.append(f"reader {i}: {exc!r}")
            ready.set()

    async def _main(self) -> None:
        events = [asyncio.Event() for _ in range(self.n)]
        tasks = [asyncio.create_task(self._one(i, events[i])) for i in range(self.n)]
        await asyncio.gather(*(e.wait() for e in events))
        self.connected.set()
        await asyncio.gather(*tasks)


def _server_rss(server: ServerProcess) -> int:
    assert server.proc is not None
    return rss_bytes(server.proc.pid)


def test_stuck_clients_do_not_disturb_the_loop_or_grow_memory(busy_server) -> None:
    server = busy_server
    readers = Readers(server, N_READERS)
    readers.start()
    assert readers.connected.wait(60), "the readers did not connect"
    # Baseline: the loop's misses on this (shared, noisy) machine with the readers alone.
    b0 = server.health()
    b1 = server.wait_loop_time(4.0)
    base_ticks = int(b1["loop"]["ticks"]) - int(b0["loop"]["ticks"])
    base_missed = int(b1["loop"]["missed_deadlines"]) - int(b0["loop"]["missed_deadlines"])
    base_frac = base_missed / max(1, base_ticks + base_missed)
    stuck = [
        StuckClient(server.port, f"/ws/telemetry?token={server.token}&history=0")
        for _ in range(N_STUCK)
    ]
    try:
        h0 = server.health()
        t0 = time.monotonic()
        # the stuck clients' kernel buffers fill, their queues fill (of the loop's time: a
        # starved loop produces less to fill them with)
        server.wait_loop_time(STUCK_FOR_S / 4)
        rss_early = _server_rss(server)
        h1 = server.wait_loop_time(STUCK_FOR_S * 3 / 4)
        rss_late = _server_rss(server)
        elapsed_s = time.monotonic() - t0

        # A stuck client that finally reads is told what it lost.
        frames = stuck[0].read_frames(max_frames=2000, timeout_s=15)
        notices = [json.loads(f) for f in frames if b'"dropped"' in f[:40]]
    finally:
        readers.stop.set()
        readers.join(timeout=15)
        for client in stuck:
            client.close()

    rate_hz = float(h1["loop"]["rate_hz"])
    ticks = int(h1["loop"]["ticks"]) - int(h0["loop"]["ticks"])
    missed = int(h1["loop"]["missed_deadlines"]) - int(h0["loop"]["missed_deadlines"])
    growth_mb = (rss_late - rss_early) / 1e6
    print(
        f"stuck clients: {ticks / elapsed_s:.0f} ticks/s of {rate_hz:g} Hz, {missed} missed of "
        f"{ticks}, server RSS {rss_early / 1e6:.1f} -> {rss_late / 1e6:.1f} MB, readers got "
        f"{min(readers.samples)}-{max(readers.samples)} samples, max gap "
        f"{max(readers.max_gap_s) * 1e3:.1f} ms, stuck[0] told {notices[:1]}"
    )
    assert not readers.errors, readers.errors
    # The loop kept its timing (it runs apart from the websocket fan-out): no worse than the
    # baseline beside the same readers, give or take this shared machine's noise (5 points).
    frac = missed / max(1, ticks + missed)
    print(f"missed deadlines: baseline {base_frac:.2%}, with stuck clients {frac:.2%}")
    assert frac <= max(0.05, base_frac + 0.05), (frac, base_frac, h1["loop"]["policy"])
    # The readers lost nothing: continuous time stamps at 100 Hz, no drop notice.
    assert all(d == 0 for d in readers.dropped), readers.dropped
    worst_gap_s = max(readers.max_gap_s)
    if worst_gap_s >= 0.05:
        # A hole every reader saw alike is the loop's own (deadlines it skipped on this loaded
        # machine, counted as missed), not a loss in the fan-out to these clients.
        assert max(readers.max_gap_s) - min(readers.max_gap_s) < 1e-6, readers.max_gap_s
        assert missed >= worst_gap_s * rate_hz * 0.9 - 20, (worst_gap_s, missed)
    # ...and each got (nearly) every one of the loop's ticks at 100 Hz in the window: judged on
    # the loop's own count, so a starved loop (fewer ticks) is not taken for a lossy fan-out.
    decimation = round(rate_hz / READER_RATE_HZ)
    assert min(readers.samples) >= 0.9 * ticks / decimation, (readers.samples, ticks)
    # Memory flat while 5 clients are stuck (an unbounded queue grows ~1.4 MB/s here).
    assert growth_mb < 5.0, f"server RSS grew {growth_mb:.1f} MB with stuck clients"
    # Told: a drop notice with a positive count.
    assert notices and notices[0]["frames"] > 0, frames[:3]
    assert httpx.get(f"{server.base}/api/health", timeout=10).status_code == 200
