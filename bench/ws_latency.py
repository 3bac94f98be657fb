"""Websocket telemetry latency: from a sample's time in the loop to its receipt by a client.

`teletherm serve` on the simulator at 1 kHz; N clients (this process, real websockets) read
`/ws/telemetry` at the full rate. Every sample carries `t_s`, the loop's own time of the tick
(seconds since `t0_monotonic_s`, sent in the hello frame); CLOCK_MONOTONIC is shared by every
process on the machine, so `receipt - (t0 + t_s)` is the end-to-end latency of that sample:
the control process's 5 ms batches, the server's 20 ms websocket batches, encoding, loopback.

Printed per configuration: per-sample latency p50/p99 (includes waiting for the batch) and
the newest sample of each frame (the pipeline's own delay), and whether every tick arrived.

    .venv/bin/python bench/ws_latency.py [--seconds 8] [--clients 1,5]
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _harness import Server


async def client(url: str, seconds: float) -> dict[str, object]:
    import json

    from websockets.asyncio.client import connect

    from server.runtime.fanout import decode_binary

    per_sample: list[np.ndarray] = []
    newest: list[float] = []
    ticks: list[np.ndarray] = []
    async with connect(url, max_size=None, compression=None) as ws:
        hello = json.loads(await ws.recv())
        t0 = hello["t0_monotonic_s"]
        cols = hello["columns"]
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            raw = await ws.recv()
            now = time.monotonic()
            if isinstance(raw, bytes):
                _, _, data = decode_binary(raw)
                t_s, tick = data[cols.index("t_s")], data[cols.index("tick")]
            else:
                msg = json.loads(raw)
                if msg["type"] != "samples":
                    continue
                t_s = np.asarray(msg["data"]["t_s"], dtype=float)
                tick = np.asarray(msg["data"]["tick"], dtype=float)
            lat = now - (t0 + t_s)
            per_sample.append(lat)
            newest.append(float(lat[-1]))
            ticks.append(tick)
    all_ticks = np.concatenate(ticks)
    return {
        "lat": np.concatenate(per_sample) * 1e3,
        "newest": np.array(newest) * 1e3,
        "complete": bool(np.all(np.diff(all_ticks) == 1)),
        "samples": int(all_ticks.size),
    }


async def measure(server: Server, n: int, fmt: str, seconds: float) -> list[dict[str, object]]:
    urls = [server.ws(history=0, format=fmt) for _ in range(n)]
    return list(await asyncio.gather(*(client(u, seconds) for u in urls)))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--clients", default="1,5")
    parser.add_argument("--formats", default="json,binary")
    args = parser.parse_args()
    with Server(TELETHERM_RATE="1000", TELETHERM_COUPLING="flux-temperature") as server:
        time.sleep(1.0)
        print("websocket latency, sample time in the loop -> client receipt, 1 kHz, ms")
        print(
            f"{'clients':>7} {'format':7} {'sample p50':>10} {'p99':>7} "
            f"{'frame p50':>9} {'p99':>7} {'all ticks':>9} {'server cpu':>10}"
        )
        for n in (int(c) for c in args.clients.split(",")):
            for fmt in args.formats.split(","):
                res = asyncio.run(measure(server, n, fmt, args.seconds))
                lat = np.concatenate([r["lat"] for r in res])  # type: ignore[misc]
                newest = np.concatenate([r["newest"] for r in res])  # type: ignore[misc]
                complete = all(r["complete"] for r in res)
                print(
                    f"{n:7d} {fmt:7} {np.percentile(lat, 50):10.1f} {np.percentile(lat, 99):7.1f} "
                    f"{np.percentile(newest, 50):9.1f} {np.percentile(newest, 99):7.1f} "
                    f"{'yes' if complete else 'NO':>9} {_cpu(server):>9.0f}%",
                    flush=True,
                )
    return 0


def _cpu(server: Server) -> float:
    """The server process's CPU share since start (from /proc), percent of one core."""
    import os

    assert server.proc is not None
    with open(f"/proc/{server.proc.pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    cpu_s = (int(fields[11]) + int(fields[12])) / ticks
    with open("/proc/uptime") as f:
        uptime = float(f.read().split()[0])
    started = int(fields[19]) / ticks
    return 100.0 * cpu_s / max(1e-9, uptime - started)


if __name__ == "__main__":
    sys.exit(main())
