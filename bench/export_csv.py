"""Samples CSV export against the `sqlite3` shell, in rows per CPU-second (issue 14 item 15).

One SQLite file holds the same samples twice: as a recording's chunks (what teletherm stores,
docs/interfaces.md) and as a plain table of 20 REAL columns, one row per sample (what the shell
can export). Then, `--runs` times each:

- ours: `server.storage.samples.recording_csv` over the chunks, in this process (CPU time from
  `time.process_time`), lossless (shortest round-trip repr; integer columns as integers);
- the shell: `sqlite3 -csv FILE "SELECT * FROM samples_rows"` to /dev/null (CPU time of the child
  from `resource.getrusage(RUSAGE_CHILDREN)`), 15 significant digits (lossy).

Prints rows/s per CPU-second for each (median of the runs) and the ratio ours/shell. CPU time,
not wall time, so a busy machine slows both alike. Values are drawn like a 1 kHz recording's:
temperatures, fluxes and currents with noise (full 17-digit floats), the tick index, contact and
drive flags as integers, timing in microseconds.

    .venv/bin/python bench/export_csv.py                 # 200k samples, 5 runs
    .venv/bin/python bench/export_csv.py --samples 1000000 --runs 3
"""

from __future__ import annotations

import argparse
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from server.control.loop import BASE_COLUMNS, TRUTH_COLUMNS  # noqa: E402
from server.storage.db import open_database, transaction  # noqa: E402
from server.storage.models import Recording, SampleChunk  # noqa: E402
from server.storage.samples import recording_csv  # noqa: E402

COLUMNS = BASE_COLUMNS + TRUTH_COLUMNS
CHUNK = 500  # samples per chunk at 1 kHz (the recorder's 0.5 s flush)


def make_samples(n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    data = np.empty((n, len(COLUMNS)))
    for j, name in enumerate(COLUMNS):
        if name == "t_s":
            data[:, j] = np.arange(n) / 1000.0
        elif name == "tick":
            data[:, j] = np.arange(n)
        elif name in ("contact", "drive_on"):
            data[:, j] = (rng.random(n) < 0.5).astype(float)
        elif name.endswith("_c"):
            data[:, j] = 30.0 + rng.normal(0.0, 2.0, n)
        elif name.endswith("_us"):
            data[:, j] = rng.gamma(2.0, 20.0, n)
        else:
            data[:, j] = rng.normal(0.0, 0.5, n)
    return data


def build(path: Path, n: int) -> int:
    engine, factory = open_database(f"sqlite:///{path}")
    data = make_samples(n)
    with transaction(factory) as s:
        rec = Recording(rate_hz=1000.0, state="complete", n_samples=n)
        s.add(rec)
        s.flush()
        rec_id = rec.id
        for c, start in enumerate(range(0, n, CHUNK)):
            part = data[start : start + CHUNK]
            s.add(
                SampleChunk(
                    recording_id=rec_id,
                    chunk_index=c,
                    t_start_s=float(part[0, 0]),
                    t_end_s=float(part[-1, 0]),
                    n_samples=part.shape[0],
                    columns=",".join(COLUMNS),
                    data=np.ascontiguousarray(part.T, dtype="<f8").tobytes(),
                )
            )
    engine.dispose()
    import sqlite3

    con = sqlite3.connect(path)
    cols = ", ".join(f'"{c}" REAL' for c in COLUMNS)
    con.execute(f"CREATE TABLE samples_rows ({cols})")
    marks = ", ".join("?" * len(COLUMNS))
    con.executemany(f"INSERT INTO samples_rows VALUES ({marks})", data.tolist())
    con.commit()
    con.close()
    return rec_id


def ours(path: Path, rec_id: int) -> tuple[float, int]:
    engine, factory = open_database(f"sqlite:///{path}")
    t0 = time.process_time()
    nbytes = 0
    for part in recording_csv(factory, [rec_id]):
        nbytes += len(part)
    cpu = time.process_time() - t0
    engine.dispose()
    return cpu, nbytes


def shell(path: Path) -> tuple[float, int]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = subprocess.run(
        ["sqlite3", "-csv", str(path), "SELECT * FROM samples_rows"],
        stdout=subprocess.PIPE,
        check=True,
    ).stdout
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return cpu, len(out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=200_000)
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()
    if shutil.which("sqlite3") is None:
        print("the sqlite3 shell is not installed (apt-get install sqlite3)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.db"
        rec_id = build(path, args.samples)
        ours_rates, shell_rates = [], []
        for _ in range(args.runs):
            cpu, nbytes_ours = ours(path, rec_id)
            ours_rates.append(args.samples / cpu)
            cpu, nbytes_shell = shell(path)
            shell_rates.append(args.samples / cpu)
        a, b = statistics.median(ours_rates), statistics.median(shell_rates)
        print(f"samples: {args.samples:,} x {len(COLUMNS)} columns, {args.runs} runs (medians)")
        print(f"teletherm export: {a:,.0f} rows per CPU-second ({nbytes_ours:,} bytes, lossless)")
        print(f"sqlite3 -csv:     {b:,.0f} rows per CPU-second ({nbytes_shell:,} bytes, 15 digits)")
        print(f"ratio: {a / b:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
