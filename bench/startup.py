"""Cold start of `teletherm serve` on the simulator: where the seconds go (issue 14 item 4).

Each run starts a fresh server (new data directory, so the schema is created by Alembic) and
stamps, from the moment the process is spawned: uvicorn's "Started server process" (Python
imports, settings, the database upgrade), "Application startup complete" (the app's lifespan:
the control process started and its hello received), the first `/api/health` answer, the loop's
first tick seen in it, and the console page served. Prints each phase's median over `--runs`
and the load average, and `python -X importtime`'s heaviest top-level imports of one start.

    .venv/bin/python bench/startup.py --runs 5
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._harness import REPO, TOKEN, free_port

MARKS = ("Started server process", "Application startup complete")


def one_start(timeout_s: float = 120.0) -> dict[str, float]:
    port = free_port()
    data = Path(tempfile.mkdtemp(prefix="teletherm-startup-")) / "data"
    env = {**os.environ, "TELETHERM_TOKEN": TOKEN, "PYTHONUNBUFFERED": "1"}
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "server", "serve", "--port", str(port), "--data-dir", str(data)],
        env=env,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    stamps: dict[str, float] = {}

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            for mark in MARKS:
                if mark in line and mark not in stamps:
                    stamps[mark] = time.monotonic() - t0

    threading.Thread(target=read, daemon=True).start()
    base = f"http://127.0.0.1:{port}"
    auth = {"Authorization": f"Bearer {TOKEN}"}
    try:
        while time.monotonic() - t0 < timeout_s:
            try:
                req = urllib.request.Request(base + "/api/health", headers=auth)
                with urllib.request.urlopen(req, timeout=2) as res:
                    health = json.load(res)
                stamps.setdefault("health answered", time.monotonic() - t0)
                if (health.get("loop") or {}).get("ticks", 0) > 0:
                    stamps["loop ticking"] = time.monotonic() - t0
                    with urllib.request.urlopen(base + "/login", timeout=5) as res:
                        res.read()
                    stamps["console served"] = time.monotonic() - t0
                    return stamps
            except OSError:
                pass
            if proc.poll() is not None:
                raise RuntimeError(f"serve exited with {proc.returncode}")
            time.sleep(0.01)
        raise RuntimeError(f"no ticking loop after {timeout_s} s")
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()


def heaviest_imports(n: int = 8) -> list[tuple[float, str]]:
    """The top-level imports of one start by cumulative time (python -X importtime), s."""
    port = free_port()
    data = Path(tempfile.mkdtemp(prefix="teletherm-startup-")) / "data"
    env = {**os.environ, "TELETHERM_TOKEN": TOKEN}
    cmd = [sys.executable, "-X", "importtime", "-m", "server", "serve", "--port", str(port)]
    proc = subprocess.Popen(
        [*cmd, "--data-dir", str(data)],
        env=env,
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(1.0)
    try:
        _, err = proc.communicate(timeout=12)
    except subprocess.TimeoutExpired:
        proc.terminate()
        _, err = proc.communicate(timeout=15)
    rows = []
    for line in err.splitlines():
        if not line.startswith("import time:") or "|" not in line:
            continue
        _, cumulative, name = (part for part in line.split("|"))
        if name.startswith("  "):  # nested: counted in its parent
            continue
        try:
            rows.append((int(cumulative) / 1e6, name.strip()))
        except ValueError:
            continue
    return sorted(rows, reverse=True)[:n]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()
    runs = []
    for _ in range(args.runs):
        load = os.getloadavg()[0]
        stamps = one_start()
        runs.append((load, stamps))
        print(f"load {load:5.2f}: " + ", ".join(f"{k} {v:.2f} s" for k, v in stamps.items()))
    order = [*MARKS, "health answered", "loop ticking", "console served"]
    print(f"\nmedian of {len(runs)} cold starts (load at start {min(r[0] for r in runs):.2f}-"
          f"{max(r[0] for r in runs):.2f}):")  # fmt: skip
    for key in order:
        values = [s[key] for _, s in runs if key in s]
        if values:
            print(f"  {key:30s} {statistics.median(values):6.2f} s")
    print("\nheaviest top-level imports of one start (python -X importtime, inflated by it):")
    for seconds, name in heaviest_imports():
        print(f"  {seconds:6.2f} s  {name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
