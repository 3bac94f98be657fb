"""Loop lateness under a lab's load, beside `cyclictest` in the same window (issue 18).

The load, all through the real API of a real `teletherm serve` on the simulator at 1 kHz:
- `--clients` websocket clients on `/ws/telemetry` (JSON, full rate, the default history, as the
  console connects), reading every frame; `--stuck` more that connect and never read;
- a recording attached to a trial (a session is started until its first trial exists, then
  aborted; `POST /api/recording/start {session_id, trial_id}`);
- a loop of that trial's samples CSV export over REST (`GET /api/trials/{id}/samples`, read to
  the end, again and again, by another process: the export runs in the server, as in the lab);
- `cyclictest -t1 -i1000 -m` at the loop's own SCHED_FIFO priority (`--cyclictest-priority`).

The loop's figures are its own per-tick `lateness_us` between two health snapshots, from the
trial's recording (every tick), cross-checked against the loop's trace
(`GET /api/health/trace`, docs/api.md), which also names the cause of every late tick and
missed deadline; the causes are printed as a histogram. Each run prints `uptime`'s load at its
start (the machine may be shared: the figures mean nothing without it); `--runs N` repeats and
prints the medians.

    .venv/bin/python bench/loop_latency.py [--seconds 20] [--runs 3] [--clients 5] [--stuck 0]
        [--designs process,process-nospin,...]

Designs (environment of the server): `process` (the default: loop in its own SCHED_FIFO process,
sleep then spin), `process-other` (SCHED_OTHER), `process-nospin` (sleep only),
`process-spin100`, `process-spin50`, `thread` (the loop in a thread of the server process).
Needs `cyclictest` (Debian: `apt-get install rt-tests`); without it the loop is measured
and the ratio is not printed.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import re
import shutil
import sqlite3
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _harness import TOKEN, Server, percentile, ws_client

DESIGNS: dict[str, dict[str, str]] = {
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
    # each of issue 18's remedies taken away in turn, and all of them (the loop before it)
    "process-nopin": {"TELETHERM_LOOP_RUNNER": "process", "TELETHERM_LOOP_CPU": "none"},
    "process-loopcpu": {"TELETHERM_LOOP_RUNNER": "process", "TELETHERM_LOOP_CPU": "1"},
    "process-nolock": {"TELETHERM_LOOP_RUNNER": "process", "TELETHERM_MLOCK": "false"},
    "process-spin200": {"TELETHERM_LOOP_RUNNER": "process", "TELETHERM_SPIN_ADAPT": "false"},
    "process-before": {
        "TELETHERM_LOOP_RUNNER": "process",
        "TELETHERM_LOOP_CPU": "none",
        "TELETHERM_MLOCK": "false",
        "TELETHERM_SPIN_ADAPT": "false",
    },
}
for _env in DESIGNS.values():
    _env.setdefault("TELETHERM_REALTIME", "true")
LOOP_RT_PRIORITY = 50  # server.runtime.parts.LoopSpec.rt_priority

PROTOCOL = {
    "kind": "identification",
    "name": "bench-lab-load",
    "timing": {"stimulus_window_s": 0.3, "iti_s": 0.1},
    "prompt": {"question": "Which material?"},
    "items": [
        {"answer": "metal", "stimulus": {"type": "virtual", "material": "copper"}},
        {"answer": "wood", "stimulus": {"type": "virtual", "material": "oak"}},
    ],
}

EXPORT_SCRIPT = r"""
import sys, time, urllib.request
url, token, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
end = time.monotonic() + seconds
rounds = nbytes = 0
while time.monotonic() < end:
    req = urllib.request.Request(url)
    req.add_header("Authorization", f"Bearer {token}")
    with urllib.request.urlopen(req, timeout=60) as resp:
        while chunk := resp.read(1 << 16):
            nbytes += len(chunk)
    rounds += 1
print(rounds, nbytes)
"""


def load_average() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def start_cyclictest(seconds: float, priority: int | None) -> subprocess.Popen[str] | None:
    exe = shutil.which("cyclictest")
    if exe is None:
        return None
    args = [exe, "-t1", "-i1000", "-m", f"-D{int(seconds)}", "-h20000", "-q"]
    args += [f"-p{priority}", "--policy=fifo"] if priority else ["-p0", "--policy=other"]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def cyclictest_result(proc: subprocess.Popen[str]) -> dict[str, float]:
    """p50/p99/max (us) and how many wake-ups were >= 1 ms late, from the histogram."""
    out, _ = proc.communicate(timeout=120)
    hist: dict[int, int] = {}
    overflow = 0
    max_us = float("nan")
    for line in out.splitlines():
        if m := re.match(r"^(\d{6})\s+(\d+)", line):
            hist[int(m.group(1))] = int(m.group(2))
        if m := re.match(r"^# Histogram Overflows:\s+(\d+)", line):
            overflow = int(m.group(1))
        if m := re.match(r"^# Max Latencies:\s+(\d+)", line):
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


async def stuck_client(url: str, seconds: float) -> None:
    """Connects and never reads: its socket fills, the server must drop its frames."""
    from websockets.asyncio.client import connect

    async with connect(url, max_size=None, compression=None, max_queue=1):
        await asyncio.sleep(seconds)


async def clients(
    server: Server, seconds: float, n: int, stuck: int
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Run the clients; the health snapshot taken exactly `seconds` after they started (the
    window's end, whatever the clients still do), and the readers' results."""
    url = server.ws()  # the default history, as the console connects
    readers = [ws_client(url, seconds) for _ in range(n)]
    stalled = [stuck_client(url, seconds) for _ in range(stuck)]

    async def window_end() -> dict[str, Any]:
        await asyncio.sleep(seconds)
        return await asyncio.to_thread(server.health)

    h1, *results = await asyncio.gather(window_end(), *readers, *stalled)
    return h1, [r for r in results if r is not None]


def trial_with_recording(server: Server) -> tuple[int, int]:
    """A trial of a real session (started, its first trial made, aborted), and a recording
    attached to it: (trial_id, recording_id)."""

    def post(path: str, body: Any = None, want: int = 200) -> Any:
        status, out = server.request("POST", path, body if body is not None else {})
        if status != want:
            raise RuntimeError(f"POST {path}: {status} {out}")
        return out

    subject = post("/api/subjects", {"code": "S-bench-load", "consent": True}, 201)
    proto = post("/api/protocols", {"definition": PROTOCOL}, 201)
    session = post("/api/sessions", {"subject_id": subject["id"], "protocol_id": proto["id"]}, 201)
    post(f"/api/sessions/{session['id']}/start")
    end = time.monotonic() + 30
    trials: list[dict[str, Any]] = []
    while not trials and time.monotonic() < end:
        trials = server.request("GET", f"/api/sessions/{session['id']}/trials")[1] or []
        time.sleep(0.05)
    if not trials:
        raise RuntimeError("the session made no trial")
    post(f"/api/sessions/{session['id']}/abort")
    rec = post("/api/recording/start", {"session_id": session["id"], "trial_id": trials[0]["id"]})
    return int(trials[0]["id"]), int(rec["recording_id"])


def recorded_lateness(server: Server, recording_id: int, first: int, last: int) -> np.ndarray:
    """Every tick's own `lateness_us` in ticks (first, last], from the recording."""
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
    window = (data[0] > first) & (data[0] <= last)
    return data[1][window]


def trace_window(server: Server, first: int, last: int) -> dict[str, Any]:
    """The loop's trace for ticks (first, last]: causes of late ticks and missed deadlines,
    phase p99s."""
    status, body = server.request("GET", f"/api/health/trace?since_tick={first}&seconds=3600")
    if status != 200:
        return {}
    data = {k: np.array([np.nan if v is None else v for v in vs]) for k, vs in body["data"].items()}
    keep = data["tick"] <= last
    data = {k: v[keep] for k, v in data.items()}
    causes = body["causes"]
    late = data["lateness_us"] >= body["late_us"]
    cause = data["cause"].astype(int)
    hist_late = np.bincount(cause[late], minlength=len(causes))
    hist_missed = np.bincount(cause, weights=data["missed"], minlength=len(causes))
    woke = data["woke_us"][~np.isnan(data["woke_us"])]
    return {
        "ticks": int(keep.sum()),
        "late_us": body["late_us"],
        "late": {c: int(n) for c, n in zip(causes, hist_late, strict=True) if n},
        "missed": {c: int(n) for c, n in zip(causes, hist_missed, strict=True) if n},
        "missed_total": int(data["missed"].sum()),
        "phase_p99": {p: percentile(data[f"{p}_us"], 99) for p in body["phases"]},
        "woke_p99": percentile(woke, 99),
        "woke_p50": percentile(woke, 50),
        "lateness": data["lateness_us"],
    }


def run_once(design: str, args: argparse.Namespace) -> dict[str, Any]:
    env = {"TELETHERM_RATE": "1000", "TELETHERM_COUPLING": "flux-temperature", **DESIGNS[design]}
    env.update(dict(kv.split("=", 1) for kv in args.env))
    load_at_start = load_average()
    with Server(**env) as server:
        trial_id, recording_id = trial_with_recording(server)
        time.sleep(args.warmup)
        h0 = server.health()
        policy = h0["loop"].get("policy")
        export = subprocess.Popen(
            [
                sys.executable,
                "-c",
                EXPORT_SCRIPT,
                f"{server.base}/api/trials/{trial_id}/samples",
                TOKEN,
                str(args.seconds),
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        prio = args.cyclictest_priority if policy == "SCHED_FIFO" else None
        cyc = start_cyclictest(args.seconds, prio)
        t0 = time.monotonic()
        h1, results = asyncio.run(clients(server, args.seconds, args.clients, args.stuck))
        elapsed = time.monotonic() - t0
        export_out, _ = export.communicate(timeout=120)
        cyc_res = cyclictest_result(cyc) if cyc is not None else None
        first, last = int(h0["loop"]["ticks"]), int(h1["loop"]["ticks"])
        trace = trace_window(server, first, last)
        rec = server.request("POST", "/api/recording/stop")[1]
        lateness = recorded_lateness(server, recording_id, first, last)
    rounds, nbytes = ([*export_out.split(), "0", "0"])[:2]
    missed = h1["loop"]["missed_deadlines"] - h0["loop"]["missed_deadlines"]
    ticks = last - first
    return {
        "design": design,
        "load": load_at_start,
        "policy": policy,
        "seconds": elapsed,
        "ticks": ticks,
        "missed": missed,
        "missed_pct": 100.0 * missed / max(1, ticks + missed),
        "p50": percentile(lateness, 50),
        "p99": percentile(lateness, 99),
        "max": float(lateness.max()) if lateness.size else float("nan"),
        "recorded_ticks": int(lateness.size),
        "cpu_percent": h1["loop"].get("cpu_percent") or 0.0,
        "ws_samples": [r["samples"] for r in results],
        "ws_dropped": h1.get("telemetry", {}).get("dropped_frames", 0),
        "recorded": rec.get("n_samples") if isinstance(rec, dict) else None,
        "export_rounds": int(rounds),
        "export_mb": int(nbytes) / 1e6,
        "cyc": cyc_res,
        "trace": trace,
        "loop_dropped": h1["loop"].get("dropped_samples", 0) - h0["loop"].get("dropped_samples", 0),
        "realtime": h1["loop"].get("realtime") or {},
        "server_cpus": h1["loop"].get("server_cpus"),
        "spin_us": h1["loop"].get("spin_us"),
        "faults": (h1["loop"].get("minor_faults") or 0) - (h0["loop"].get("minor_faults") or 0),
    }


def show(r: dict[str, Any]) -> None:
    cyc = r["cyc"]
    ratio = r["p99"] / cyc["p99"] if cyc and cyc["p99"] > 0 else float("nan")
    r["ratio"] = ratio
    print(
        f"{r['design']:15} load {r['load']:15} {r['policy']!s:11} "
        f"p50 {r['p50']:6.1f} p99 {r['p99']:7.1f} max {r['max']:7.0f} us | "
        f"cyclictest p99 {cyc['p99'] if cyc else float('nan'):5.0f} "
        f"max {cyc['max'] if cyc else float('nan'):6.0f} | ratio {ratio:5.2f} | "
        f"missed {r['missed']} of {r['ticks'] + r['missed']} = {r['missed_pct']:.3f} % | "
        f"cpu {r['cpu_percent']:.0f} %",
        flush=True,
    )
    t = r["trace"]
    if t:
        agree = "=" if t["missed_total"] == r["missed"] else "!="
        print(
            f"    trace: {t['ticks']} ticks, late (>= {t['late_us']:.0f} us) by cause {t['late']}; "
            f"missed by cause {t['missed']} ({t['missed_total']} {agree} health's {r['missed']}); "
            f"woke p50/p99 {t['woke_p50']:.0f}/{t['woke_p99']:.0f} us; phase p99 us "
            + " ".join(f"{p} {v:.0f}" for p, v in t["phase_p99"].items()),
            flush=True,
        )
    print(
        f"    load: ws samples per reading client {r['ws_samples']}, dropped frames "
        f"{r['ws_dropped']}, recorded {r['recorded']}, export {r['export_rounds']} rounds "
        f"({r['export_mb']:.0f} MB CSV); recorded ticks {r['recorded_ticks']} of {r['ticks']}, "
        f"lost loop->server {r['loop_dropped']}"
        + (f"; cyclictest >= 1 ms late: {cyc['late_1ms']:.0f}" if cyc else ""),
        flush=True,
    )
    rt = r["realtime"]
    print(
        f"    loop: {rt.get('policy')} {rt.get('priority')} on CPUs {rt.get('cpus')}, server on "
        f"{r['server_cpus'] or 'any'}, locked {rt.get('locked_kb', 0) / 1024:.0f} MiB (resident "
        f"{rt.get('rss_kb', 0) / 1024:.0f}), spin "
        f"{r['spin_us'] or 0:.0f} us, page faults in the window {r['faults']}"
        + (f"; warnings {rt['warnings']}" if rt.get("warnings") else ""),
        flush=True,
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--runs", type=int, default=1, help="runs per design (medians printed)")
    parser.add_argument("--clients", type=int, default=5, help="websocket clients reading")
    parser.add_argument("--stuck", type=int, default=0, help="more clients that never read")
    parser.add_argument("--warmup", type=float, default=3.0)
    parser.add_argument("--cyclictest-priority", type=int, default=LOOP_RT_PRIORITY)
    parser.add_argument("--designs", default="process", help=f"comma list of {', '.join(DESIGNS)}")
    parser.add_argument(
        "--env", action="append", default=[], help="extra server environment, KEY=VALUE"
    )
    args = parser.parse_args()
    if args.seconds > 55:
        parser.error("--seconds must be <= 55 (the loop's trace keeps 60 s)")
    if shutil.which("cyclictest") is None:
        print("cyclictest not found: install Debian's rt-tests (apt-get install rt-tests);")
        print("the loop is measured anyway, without the ratio.")
    print(
        f"1 kHz; {args.clients} websocket clients reading JSON at full rate"
        + (f" + {args.stuck} stuck (never reading)" if args.stuck else "")
        + f"; a recording on a trial; that trial's CSV export over REST in a loop; "
        f"cyclictest -t1 -i1000 -m at FIFO {args.cyclictest_priority}; {args.seconds:g} s per "
        f"run; {os.cpu_count()} CPUs",
        flush=True,
    )
    designs = [d.strip() for d in args.designs.split(",")]
    done: dict[str, list[dict[str, Any]]] = {d: [] for d in designs}
    for _ in range(args.runs):  # interleaved: the designs share the machine's moods alike
        for design in designs:
            r = run_once(design, args)
            show(r)
            done[design].append(r)
    if args.runs > 1:
        for design, rows in done.items():

            def med(key: str, rows: list[dict[str, Any]] = rows) -> float:
                return statistics.median(float(x[key]) for x in rows)

            print(
                f"  median of {args.runs} ({design}): p99 {med('p99'):.1f} us, ratio "
                f"{med('ratio'):.2f}, missed {med('missed_pct'):.3f} % "
                f"({', '.join(format(x['missed_pct'], '.3f') for x in rows)}), "
                f"cpu {med('cpu_percent'):.0f} %; "
                f"loads at start: {', '.join(x['load'].split()[0] for x in rows)}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
