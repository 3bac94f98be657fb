"""Loop lateness under full load, against `cyclictest` measured at the same time.

The issue's goal: at 1 kHz, with 5 websocket clients at full rate, a recording and an export
running, the control loop's p99 lateness no worse than `cyclictest`'s p99 in the same run
(ratio <= 1.0) and fewer than 0.1 % missed deadlines.

For each design (`--designs`, default `process`): start `teletherm serve` on the simulator
with that runner, start a free recording, let it fill for a few seconds, then for `--seconds`
run at once: 5 websocket clients (JSON, full rate, in this process), an export of the
recording to CSV in a loop (server.storage.export, in its own process) and `cyclictest`
(one thread, 1 ms interval). The loop's lateness is every tick's own `lateness_us` column,
read back from the recording for exactly that window (every tick); missed deadlines from
`/api/health`.

cyclictest runs at a real-time priority *above* the loop's (when the loop has one), so the
loop's spinning cannot delay it: the comparison is biased against teletherm, not for it.

Designs: `process` (the default: loop in its own SCHED_FIFO process, sleep then spin),
`process-other` (same, SCHED_OTHER), `process-nospin` (SCHED_FIFO, sleep only), `thread`
(the same loop in a thread of the server process, sharing its GIL).

    .venv/bin/python bench/loop_latency.py [--seconds 20] [--designs process,thread]

Needs `cyclictest` (Debian: `apt-get install rt-tests`); without it the loop is still measured
and the ratio is not printed.
"""

from __future__ import annotations

import argparse
import asyncio
import re
import shutil
import sqlite3
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _harness import Server, percentile, start_export, ws_client

DESIGNS = {
    "process": {"TELETHERM_LOOP_RUNNER": "process", "TELETHERM_REALTIME": "true"},
    "process-other": {"TELETHERM_LOOP_RUNNER": "process", "TELETHERM_REALTIME": "false"},
    "process-nospin": {
        "TELETHERM_LOOP_RUNNER": "process",
        "TELETHERM_REALTIME": "true",
        "TELETHERM_SPIN_US": "0",
    },
    "process-spin100": {
        "TELETHERM_LOOP_RUNNER": "process",
        "TELETHERM_REALTIME": "true",
        "TELETHERM_SPIN_US": "100",
    },
    "process-spin50": {
        "TELETHERM_LOOP_RUNNER": "process",
        "TELETHERM_REALTIME": "true",
        "TELETHERM_SPIN_US": "50",
    },
    "thread": {"TELETHERM_LOOP_RUNNER": "thread", "TELETHERM_REALTIME": "false"},
}
LOOP_RT_PRIORITY = 50  # server.runtime.parts.LoopSpec.rt_priority


def start_cyclictest(seconds: float, realtime: bool) -> subprocess.Popen[str] | None:
    exe = shutil.which("cyclictest")
    if exe is None:
        return None
    args = [exe, "-t1", "-i1000", f"-D{int(seconds)}", "-h20000", "-q", "-m"]
    if realtime:
        args += [f"-p{LOOP_RT_PRIORITY + 10}", "--policy=fifo"]
    else:
        args += ["-p0", "--policy=other"]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def cyclictest_result(proc: subprocess.Popen[str]) -> dict[str, float]:
    """p50/p99/max (us) and how many wakeups were >= 1 ms late, from the histogram."""
    out, _ = proc.communicate(timeout=120)
    hist: dict[int, int] = {}
    overflow = 0
    for line in out.splitlines():
        m = re.match(r"^(\d{6})\s+(\d+)", line)
        if m:
            hist[int(m.group(1))] = int(m.group(2))
        m = re.match(r"^# Histogram Overflows:\s+(\d+)", line)
        if m:
            overflow = int(m.group(1))
        m = re.match(r"^# Max Latencies:\s+(\d+)", line)
        if m:
            max_us = float(m.group(1))
    if not hist:
        raise RuntimeError(f"could not read cyclictest's output:\n{out[-2000:]}")
    lat = np.array(sorted(hist))
    counts = np.array([hist[k] for k in lat])
    total = counts.sum() + overflow
    cum = np.cumsum(counts)
    p50 = float(lat[np.searchsorted(cum, 0.5 * total)])
    p99 = float(lat[min(np.searchsorted(cum, 0.99 * total), lat.size - 1)])
    late = int(counts[lat >= 1000].sum() + overflow)
    return {"p50": p50, "p99": p99, "max": max_us, "n": float(total), "late_1ms": float(late)}


async def load_and_measure(server: Server, seconds: float, clients: int) -> dict[str, object]:
    results = await asyncio.gather(
        *(ws_client(server.ws(history=0), seconds) for _ in range(clients))
    )
    return {"all": results}


def recorded_lateness(
    server: Server, recording_id: int, h0: dict[str, Any], h1: dict[str, Any]
) -> np.ndarray:
    """Every tick's own `lateness_us` between the two health snapshots, from the recording
    (complete, unlike a websocket client that may lag behind on a loaded machine)."""
    db = sqlite3.connect(server.dir / "teletherm.db")
    try:
        chunks = db.execute(
            "SELECT n_samples, columns, data FROM sample_chunks WHERE recording_id = ? "
            "ORDER BY chunk_index",
            (recording_id,),
        ).fetchall()
    finally:
        db.close()
    parts = []
    for n, columns, blob in chunks:
        names = columns.split(",")
        block = np.frombuffer(blob, dtype="<f8").reshape(len(names), n)
        parts.append(block[[names.index("tick"), names.index("lateness_us")]])
    data = np.concatenate(parts, axis=1)
    first, last = h0["loop"]["ticks"], h1["loop"]["ticks"]
    window = (data[0] > first) & (data[0] <= last)
    return data[1][window]


def run_design(name: str, seconds: float, clients: int, warmup_s: float) -> dict[str, object]:
    env = {"TELETHERM_RATE": "1000", "TELETHERM_COUPLING": "flux-temperature", **DESIGNS[name]}
    with Server(**env) as server:
        status, body = server.request("POST", "/api/recording/start", {})
        if status != 200:
            raise RuntimeError(f"recording did not start: {body}")
        time.sleep(warmup_s)
        h0 = server.health()
        realtime = h0["loop"].get("policy") == "SCHED_FIFO"
        export = start_export(server, int(body["recording_id"]), seconds)
        cyc = start_cyclictest(seconds, realtime)
        t0 = time.monotonic()
        load = asyncio.run(load_and_measure(server, seconds, clients))
        elapsed = time.monotonic() - t0
        h1 = server.health()
        export_out, _ = export.communicate(timeout=60)
        cyc_res = cyclictest_result(cyc) if cyc is not None else None
        rec = server.request("POST", "/api/recording/stop")[1]
        lateness = recorded_lateness(server, int(body["recording_id"]), h0, h1)
    ticks = h1["loop"]["ticks"] - h0["loop"]["ticks"]
    missed = h1["loop"]["missed_deadlines"] - h0["loop"]["missed_deadlines"]
    all_res = load["all"]
    assert isinstance(all_res, list)
    rounds, nbytes = ([*export_out.split(), "0", "0"])[:2]
    return {
        "design": name,
        "policy": h1["loop"].get("policy"),
        "seconds": elapsed,
        "ticks": ticks,
        "missed": missed,
        "p50": percentile(lateness, 50),
        "p99": percentile(lateness, 99),
        "max": float(lateness.max()) if lateness.size else float("nan"),
        "samples_seen": int(lateness.size),
        "cpu_percent": h1["loop"].get("cpu_percent"),
        "ws_samples": [r["samples"] for r in all_res],
        "ws_dropped": sum(r["dropped"] for r in all_res),
        "recorded": rec.get("n_samples") if isinstance(rec, dict) else None,
        "export_rounds": int(rounds),
        "export_mb": int(nbytes) / 1e6,
        "cyclictest": cyc_res,
        "loop_dropped": h1["loop"].get("dropped_samples", 0),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--clients", type=int, default=5)
    parser.add_argument("--warmup", type=float, default=3.0)
    parser.add_argument("--designs", default="process", help=f"comma list of {', '.join(DESIGNS)}")
    args = parser.parse_args()
    if shutil.which("cyclictest") is None:
        print("cyclictest not found: install Debian's rt-tests (apt-get install rt-tests);")
        print("the loop is measured anyway, without the ratio.")
    print(
        f"1 kHz, {args.clients} websocket clients at full rate (JSON), recording, CSV export; "
        f"{args.seconds:g} s per design"
    )
    header = (
        f"{'design':15} {'policy':11} {'p50 us':>7} {'p99 us':>7} {'max us':>8} "
        f"{'missed':>12} {'cpu %':>6} {'cyc p99':>8} {'cyc max':>8} {'ratio':>6}"
    )
    rows = []
    for name in args.designs.split(","):
        r = run_design(name.strip(), args.seconds, args.clients, args.warmup)
        rows.append(r)
        cyc = r["cyclictest"]
        missed_pct = 100.0 * r["missed"] / max(1, r["ticks"])
        ratio = r["p99"] / cyc["p99"] if cyc else float("nan")
        cyc_p99 = cyc["p99"] if cyc else float("nan")
        cyc_max = cyc["max"] if cyc else float("nan")
        if len(rows) == 1:
            print(header)
        print(
            f"{r['design']:15} {r['policy']!s:11} {r['p50']:7.1f} {r['p99']:7.1f} {r['max']:8.0f} "
            f"{r['missed']:>5}={missed_pct:5.3f}% {r['cpu_percent'] or 0:6.1f} "
            f"{cyc_p99:8.0f} {cyc_max:8.0f} "
            f"{ratio:6.2f}",
            flush=True,
        )
        print(
            f"    load: ws samples per client {r['ws_samples']}, dropped frames {r['ws_dropped']}, "
            f"recorded {r['recorded']} samples, export {r['export_rounds']} rounds "
            f"({r['export_mb']:.0f} MB CSV); loop ticks {r['ticks']}, "
            f"lateness samples {r['samples_seen']}, lost loop->server {r['loop_dropped']}"
            + (f"; cyclictest >=1 ms late: {cyc['late_1ms']:.0f}" if cyc else ""),
            flush=True,
        )
    for r in rows:
        cyc = r["cyclictest"]
        if cyc:
            missed_pct = 100.0 * r["missed"] / max(1, r["ticks"])
            goal = "MET" if r["p99"] <= cyc["p99"] and missed_pct < 0.1 else "NOT MET"
            print(
                f"{r['design']}: p99 ratio {r['p99'] / cyc['p99']:.2f} (goal <= 1.0), "
                f"missed {missed_pct:.3f} % (goal < 0.1 %): {goal}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
