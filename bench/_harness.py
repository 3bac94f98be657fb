"""Shared by the runtime benches: start `teletherm serve` on a free port, talk to it, load it.

Not a benchmark itself (the leading underscore keeps `make bench` from running it... it runs
every bench/*.py, so this file does nothing when run).
"""

from __future__ import annotations

import asyncio
import json
import os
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


if __name__ == "__main__":
    pass
