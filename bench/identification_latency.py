"""Decision latency of the identifier as the server runs it: touch reaching the server -> event.

Contacts are first recorded on the real simulator (`identification_eval.run_contact`: Plant
behind SimBoard, the coupling controller, the loop at its rate), then replayed *in real time* into
the server's `TelemetryIdentifier` (its worker thread, its bounded queue, its wall-clock deadline)
by a feeder thread that offers loop-sized batches at the samples' own pace, as the runtime's event
loop does. Measured per contact: wall time from offering the batch that holds the first contact
sample to the event reaching `publish` (the product's figure; the worker's own `status()` reports
the same), the worker's CPU for the contact, and whether the answer was right; how many answers
the deadline made (a check cut short, `decided_at_deadline`) and how many still came after it.

The load is whatever the machine carries (the load average is printed with the figures); the
bench itself adds one feeder thread. Runs against any checkout's code:

    .venv/bin/python bench/identification_latency.py --contacts 40
    PYTHONPATH=/work/main .venv/bin/python bench/identification_latency.py --contacts 40  # before
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import math
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
if not os.environ.get("PYTHONPATH"):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from identification_eval import Case, run_contact

from drivers.sim.materials import MATERIALS
from server.identification.online import OnlineIdentifier
from server.identification.subscriber import DEADLINE_WALL_S, TelemetryIdentifier

COLUMNS = ("t_s", "T_robot_c", "phi_slave_w", "contact", "tick")
OBJECTS = [m for m in MATERIALS.values() if m.group != "tissue"]
FREE_AFTER_S = 0.8


def record(case: Case) -> np.ndarray:
    """One contact's slave samples (1 s free, 1.2 s touching) plus `FREE_AFTER_S` released."""
    out = run_contact(case, None, record=True)
    rows = np.array(out["rows"], dtype=float)
    rate = case.rate_hz
    n_free = round(FREE_AFTER_S * rate)
    t_free = rows[-1, 0] + np.arange(1, n_free + 1) / rate
    free = np.column_stack(
        (t_free, np.full(n_free, rows[-1, 1]), np.zeros(n_free), np.zeros(n_free))
    )
    return np.vstack((rows, free))


def draw(n: int, seed: int, rate_hz: float) -> list[Case]:
    rng = np.random.default_rng(seed)
    cases = []
    for i in range(n):
        mat = OBJECTS[i % len(OBJECTS)]
        cases.append(
            Case(
                mat.name,
                float(rng.uniform(10, 40)),
                float(rng.uniform(29, 35)),
                float(np.exp(rng.uniform(np.log(2e-4), np.log(2e-3)))),
                "none",
                rate_hz,
                int(rng.integers(0, 1 << 30)),
            )
        )
    return cases


def replay(contacts: list[np.ndarray], batch_s: float, rate_hz: float) -> list[dict[str, Any]]:
    """Feed the contacts back to back in real time; one result per contact."""
    events: list[tuple[float, dict[str, Any]]] = []
    lock = threading.Lock()

    def publish(ev: dict[str, Any]) -> None:
        with lock:
            events.append((time.monotonic(), ev))

    ident = TelemetryIdentifier(COLUMNS, publish, OnlineIdentifier()).start()
    per_batch = max(1, round(batch_s * rate_hz))
    touches: list[float] = []
    touch_ts: list[float] = []
    tick = 0
    t_offset = 0.0
    start = time.monotonic()
    for rows in contacts:
        rows = rows.copy()
        rows[:, 0] += t_offset - rows[0, 0]
        t_offset = rows[-1, 0] + 1.0 / rate_hz
        full = np.column_stack((rows, tick + np.arange(rows.shape[0])))
        tick += rows.shape[0]
        touched = False
        for i in range(0, full.shape[0], per_batch):
            b = full[i : i + per_batch]
            due = start + float(b[-1, 0])  # the batch leaves the loop with its last sample
            pause = due - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            ident.offer(b)
            if not touched and np.any(b[:, 3] > 0.5):
                touches.append(time.monotonic())
                touch_ts.append(float(b[np.argmax(b[:, 3] > 0.5), 0]))
                touched = True
    deadline = time.monotonic() + 30.0
    while len(events) < len(contacts) and time.monotonic() < deadline:
        time.sleep(0.05)
    status = ident.status() if hasattr(ident, "status") else {}
    ident.close()
    results = []
    for touch_at, touch_t in zip(touches, touch_ts, strict=True):
        # Contact k's event: the one whose touch instant is within 50 ms before its first
        # contact sample (the loop's clock; the touch is estimated between two samples).
        mine = [(at, ev) for at, ev in events if abs(ev["contact_t_s"] - touch_t) < 0.05]
        first = mine[0] if mine else None
        results.append(
            {
                "latency_s": first[0] - touch_at if first else math.nan,
                "event": first[1] if first else None,
            }
        )
    return [{"status": status}, *results]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--contacts", type=int, default=28)
    ap.add_argument("--rate", type=float, default=500.0, help="loop rate, Hz")
    ap.add_argument("--batch-ms", type=float, default=10.0, help="the runtime's batch, ms")
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    cases = draw(args.contacts, args.seed, args.rate)
    contacts = [record(c) for c in cases]
    load0 = os.getloadavg()[0]
    cpu0 = time.process_time()
    out = replay(contacts, args.batch_ms / 1000.0, args.rate)
    cpu = time.process_time() - cpu0
    status, results = out[0]["status"], out[1:]
    lat = np.array([r["latency_s"] for r in results], dtype=float)
    got = np.isfinite(lat)
    ok = [
        r["event"] is not None and r["event"]["group"] == MATERIALS[c.material].group
        for r, c in zip(results, cases, strict=False)
    ]
    load1 = os.getloadavg()[0]
    print(
        f"{len(results)} contacts at {args.rate:g} Hz in {args.batch_ms:g} ms batches; "
        f"load average {load0:.1f} -> {load1:.1f} on {os.cpu_count()} CPUs"
    )
    if got.any():
        q = lat[got]
        print(
            f"touch -> event: median {np.median(q):.2f} s, p95 {np.quantile(q, 0.95):.2f} s, "
            f"max {q.max():.2f} s; no event {int((~got).sum())}; "
            f"over the {DEADLINE_WALL_S:g} s deadline {int((q > DEADLINE_WALL_S).sum())}"
        )
    print(f"group right {sum(ok)}/{len(ok)}; process CPU per contact {cpu / len(results):.3f} s")
    if status:
        print(
            "worker: cpu per contact median {m} s, max {x} s; decided at the deadline {d}; "
            "dropped {dr}, holes {h}, abandoned {a}".format(
                m=status["cpu_s_per_contact"]["median"],
                x=status["cpu_s_per_contact"]["max"],
                d=status["decided_at_deadline"],
                dr=status["dropped_batches"],
                h=status["holes"],
                a=status["contacts_abandoned"],
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
