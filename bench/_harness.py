"""Shared by the runtime benches: start `teletherm serve` on a free port, talk to it, load it;
two stations and a relay between them (`Stations`, the remote benches).

Not a benchmark itself (the leading underscore keeps `make bench` from running it... it runs
every bench/*.py, so this file does nothing when run).
"""

from __future__ import annotations

import asyncio
import json
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
TOKEN = "bench-token-0123456789abcdef"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def percentile(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if values.size else float("nan")


class Server:
    """`teletherm serve` in a subprocess, with its own data directory."""

    def __init__(self, **env: str) -> None:
        self.port = free_port()
        self.dir = Path(tempfile.mkdtemp(prefix="teletherm-bench-"))
        self.env = {
            **os.environ,
            "TELETHERM_TOKEN": TOKEN,
            "TELETHERM_DATA_DIR": str(self.dir),
            "TELETHERM_PORT": str(self.port),
            **env,
        }
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def ws(self, **query: Any) -> str:
        q = "&".join(f"{k}={v}" for k, v in {**query, "token": TOKEN}.items())
        return f"ws://127.0.0.1:{self.port}/ws/telemetry?{q}"

    def start(self, timeout_s: float = 90.0) -> Server:
        log = open(self.dir / "server.log", "wb")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "server", "serve"],
            cwd=REPO,
            env=self.env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        log.close()
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise RuntimeError((self.dir / "server.log").read_text())
            try:
                if self.request("GET", "/api/health")[1]["loop"].get("ticks", 0) > 0:
                    return self
            except (OSError, KeyError, urllib.error.URLError):
                pass
            time.sleep(0.2)
        self.stop()
        raise RuntimeError("server did not start")

    def request(self, method: str, path: str, body: Any = None) -> tuple[int, Any]:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method)
        req.add_header("Authorization", f"Bearer {TOKEN}")
        if data is not None:
            req.add_header("Content-Type", "application/json")
        try:
            with urllib.request.urlopen(req, timeout=10) as resp:
                return resp.status, json.loads(resp.read() or b"null")
        except urllib.error.HTTPError as exc:
            return exc.code, exc.read().decode()

    def health(self) -> dict[str, Any]:
        return self.request("GET", "/api/health")[1]  # type: ignore[no-any-return]

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.proc = None
        shutil.rmtree(self.dir, ignore_errors=True)

    def __enter__(self) -> Server:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


async def ws_client(
    url: str, seconds: float, columns: tuple[str, ...] = (), stamp: bool = False
) -> dict[str, Any]:
    """Read telemetry for `seconds`; keep `columns`; with `stamp`, each frame's receipt time."""
    from websockets.asyncio.client import connect

    kept: dict[str, list[np.ndarray]] = {c: [] for c in columns}
    receipts: list[tuple[float, int]] = []
    hello: dict[str, Any] = {}
    frames = dropped = samples = 0
    async with connect(url, max_size=None, compression=None) as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                raw = await asyncio.wait_for(ws.recv(), max(0.01, end - time.monotonic()))
            except TimeoutError:
                break
            now = time.monotonic()
            msg = json.loads(raw)
            if msg["type"] == "hello":
                hello = msg
            elif msg["type"] == "samples":
                frames += 1
                n = len(msg["data"]["t_s"])
                samples += n
                for c in columns:
                    kept[c].append(np.asarray(msg["data"][c], dtype=float))
                if stamp:
                    receipts.append((now, len(kept["t_s"]) - 1 if "t_s" in kept else frames))
            elif msg["type"] == "dropped":
                dropped += msg["frames"]
    return {
        "hello": hello,
        "frames": frames,
        "samples": samples,
        "dropped": dropped,
        "columns": {c: kept[c] for c in columns},
        "receipts": receipts,
    }


EXPORT_SCRIPT = r"""
import sys, time
from server.storage.db import make_engine, session_factory
from server.storage.export import _samples_csv
url, rec, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
factory = session_factory(make_engine(url))
end = time.monotonic() + seconds
rounds = nbytes = 0
while time.monotonic() < end:
    for part in _samples_csv(factory, rec):
        nbytes += len(part)
    rounds += 1
print(rounds, nbytes)
"""


def start_export(server: Server, recording_id: int, seconds: float) -> subprocess.Popen[str]:
    """A process that exports the recording's samples to CSV (the real exporter), repeatedly."""
    url = f"sqlite:///{server.dir / 'teletherm.db'}"
    return subprocess.Popen(
        [sys.executable, "-c", EXPORT_SCRIPT, url, str(recording_id), str(seconds)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )


# -- two stations and the relay between them (bench/remote_link.py, bench/remote_sweep.py) -------
LINK_TOKEN = "bench-link-token-0123456789"


def wait(cond: Any, timeout_s: float = 120.0, what: str = "") -> Any:
    """Poll `cond` every 0.2 s until it is truthy (its value); TimeoutError(what)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            v = cond()
        except (OSError, KeyError, TypeError):  # a starved server answers late: ask again
            v = None
        if v:
            return v
        time.sleep(0.2)
    raise TimeoutError(what)


class Relay:
    """`teletherm relay` in its own session (killed as a group); `port` 0: any free one."""

    def __init__(
        self, upstream: str, port: int, delay_ms: float, jitter_ms: float, loss: float
    ) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "server", "relay", "--upstream", upstream, "--port", str(port),
             "--delay-ms", str(delay_ms), "--jitter-ms", str(jitter_ms), "--loss", str(loss)],
            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, start_new_session=True,
        )  # fmt: skip
        assert self.proc.stdout is not None
        line, end = b"", time.monotonic() + 60
        while b"\n" not in line and time.monotonic() < end and self.proc.poll() is None:
            if select.select([self.proc.stdout], [], [], 1.0)[0]:
                line += os.read(self.proc.stdout.fileno(), 4096)
        if b"listening on" not in line:
            self.kill()
            raise RuntimeError(f"relay did not start: {line!r}")
        text = line.decode()
        self.port = int(text.split("listening on ")[1].split(" ")[0].rsplit(":", 1)[1])

    def pull(self) -> None:
        """The link pulled: the relay stopped (SIGSTOP), its connections open and silent."""
        self.proc.send_signal(signal.SIGSTOP)

    def restore(self) -> None:
        self.proc.send_signal(signal.SIGCONT)

    def kill(self) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGCONT)
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self.proc.wait(10)


class Stations:
    """A slave and a master station (simulator, SCHED_OTHER, as tests/remote) on loopback, the
    master dialing the slave through a relay on a fixed port: `start()` the stations once,
    `link(delay_ms, ...)` (re)starts the relay with those faults and waits for the link."""

    def __init__(
        self, *, rate_hz: float, watchdog_s: float, guard: bool | None = None, **env: str
    ) -> None:
        self.env = {
            "TELETHERM_LINK_TOKEN": LINK_TOKEN,
            "TELETHERM_REALTIME": "false",
            "TELETHERM_RATE": str(rate_hz),
            "TELETHERM_LINK_WATCHDOG_S": str(watchdog_s),
            **({} if guard is None else {"TELETHERM_PASSIVITY_GUARD": str(guard).lower()}),
            **env,
        }
        self.relay_port = free_port()
        self.slave: Server | None = None
        self.master: Server | None = None
        self.relay: Relay | None = None

    def start(self) -> Stations:
        self.slave = Server(TELETHERM_ROLE="slave", **self.env).start()
        self.master = Server(
            TELETHERM_ROLE="master",
            TELETHERM_SLAVE_URL=f"http://127.0.0.1:{self.relay_port}",
            **self.env,
        ).start()
        return self

    @property
    def pair(self) -> tuple[Server, Server]:
        """(master, slave)."""
        assert self.master is not None and self.slave is not None
        return self.master, self.slave

    def link(self, delay_ms: float, jitter_ms: float, loss: float, exchanges: int = 10) -> Relay:
        """The relay (re)started with these faults; returns once both stations are linked
        and have had `exchanges` clock exchanges."""
        assert self.slave is not None
        if self.relay is not None:
            self.relay.kill()
        self.relay = Relay(self.slave.base, self.relay_port, delay_ms, jitter_ms, loss)
        wait(
            lambda: all(
                s.health()["link"]["state"] == "up"
                and s.health()["link"]["clock"]["exchanges"] >= exchanges
                for s in self.pair
            ),
            300.0,
            "link up",
        )
        return self.relay

    def reset_both(self) -> int:
        """The master's reset (forwarded) until both run; how many it took (0: both were ok)."""
        m = self.pair[0]
        n = 0

        def ok() -> bool:
            nonlocal n
            if all(s.health()["safety"]["state"] == "ok" for s in self.pair):
                return True
            n += 1
            m.request("POST", "/api/control/reset")
            return False

        wait(ok, 180.0, "both stations reset")
        return n

    def stop(self) -> None:
        for kill in (
            self.relay.kill if self.relay else None,
            self.master.stop if self.master else None,
            self.slave.stop if self.slave else None,
        ):
            if kill is not None:
                try:
                    kill()
                except Exception as exc:  # stop the others anyway
                    print(f"stop: {exc!r}", file=sys.stderr)

    def __enter__(self) -> Stations:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


if __name__ == "__main__":
    pass
