"""Recorder capacity: how many samples per second the batched writer stores in SQLite (WAL).

The issue asks for at least 20x the 1 kHz two-sided sample rate. One sample row carries both
sides (the loop's 20 columns: both temperatures, fluxes, currents, commands...), so 1 kHz
two-sided is 1,000 rows/s, or 2,000 per-side samples/s; both ratios are printed.

The recorder is fed exactly as the runtime feeds it (`offer()` of batches of 5 rows, the
control process's 5 ms batches), as fast as this process can, into a real SQLite file; the
capacity is rows stored / time until the last chunk is committed. Also printed: the cost of
one `offer()` on the event loop (what the server pays per batch).

    .venv/bin/python bench/recorder.py [--samples 300000] [--batch 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.control.loop import BASE_COLUMNS, TRUTH_COLUMNS
from server.storage.db import open_database
from server.storage.recorder import Recorder

COLUMNS = BASE_COLUMNS + TRUTH_COLUMNS


def run(n_samples: int, batch: int, directory: Path) -> dict[str, float]:
    engine, _ = open_database(f"sqlite:///{directory / 'bench.db'}")
    rec = Recorder(engine, COLUMNS, 1000.0, max_queue_batches=n_samples // batch + 10)
    rng = np.random.default_rng(0)
    data = rng.normal(30.0, 1.0, size=(n_samples, len(COLUMNS)))
    data[:, COLUMNS.index("tick")] = np.arange(n_samples)
    data[:, COLUMNS.index("t_s")] = np.arange(n_samples) / 1000.0
    batches = [data[i : i + batch] for i in range(0, n_samples, batch)]
    rec.start()
    offer_s: list[float] = []
    t0 = time.perf_counter()
    for b in batches:
        t = time.perf_counter()
        rec.offer(b)
        offer_s.append(time.perf_counter() - t)
    summary = rec.stop(timeout_s=600)
    elapsed = time.perf_counter() - t0
    rec.close()
    engine.dispose()
    assert summary is not None and summary["n_samples"] == n_samples, summary
    assert rec.dropped_samples == 0
    return {
        "rows_per_s": n_samples / elapsed,
        "offer_us_p50": statistics.median(offer_s) * 1e6,
        "offer_us_p99": float(np.percentile(offer_s, 99)) * 1e6,
        "chunks": float(summary["chunks"]),
        "mb": (directory / "bench.db").stat().st_size / 1e6,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=300_000)
    parser.add_argument("--batch", type=int, default=5)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    results = []
    for _ in range(args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            results.append(run(args.samples, args.batch, Path(tmp)))
    rate = statistics.median(r["rows_per_s"] for r in results)
    print(
        f"recorder: {args.samples} samples x {len(COLUMNS)} columns in batches of {args.batch}, "
        f"SQLite WAL, median of {args.repeat}"
    )
    print(
        f"  capacity {rate:,.0f} rows/s = {rate / 1000:.0f}x the 1 kHz two-sided rate "
        f"({2 * rate / 2000:.0f}x in per-side samples); goal >= 20x"
    )
    offer_p50 = statistics.median(r["offer_us_p50"] for r in results)
    offer_p99 = statistics.median(r["offer_us_p99"] for r in results)
    print(
        f"  offer() on the event loop: p50 {offer_p50:.1f} us, p99 {offer_p99:.1f} us; "
        f"{results[0]['chunks']:.0f} chunks, {results[0]['mb']:.0f} MB"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
