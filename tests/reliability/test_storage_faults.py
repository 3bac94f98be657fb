"""Disk full and read-only storage under the real server: clear errors, nothing corrupt.

The data directory is a real, small filesystem (a tmpfs mounted for the test; root only — the
test skips, saying so, where mounting is not allowed):

- **disk full while recording**: a filler file takes the free space. The recorder's writes fail;
  the server must keep running, say so where the console reads it (`/api/health` ->
  `recording.errors`, `last_error`), keep the unwritten samples (bounded, 10 min) and write them
  once space is back; the drive must go safe (a recording that cannot be stored is a trial that
  cannot be analysed); the file passes `PRAGMA integrity_check` and the recording's chunks add
  up to its sample count.
- **read-only at start**: the database's filesystem is read-only: `serve` must refuse to start
  with a one-line error naming the problem (exit 2) — not run without storage, not a traceback —
  and leave the data intact.
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.support.server import ServerProcess, free_port

pytestmark = pytest.mark.process  # the real `teletherm serve` (or CLI) subprocess is the point

SIZE = "24m"


@pytest.fixture
def small_fs(tmp_path: Path) -> Iterator[Path]:
    mnt = tmp_path / "fs"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs for the disk-full test needs root")
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={SIZE}", "tmpfs", str(mnt)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.strip()}): disk-full test not run")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True, timeout=30)


def _fill(mnt: Path, leave_bytes: int) -> Path:
    """Take all but `leave_bytes` of the filesystem's free space."""
    filler = mnt / "filler"
    st = os.statvfs(mnt)
    free = st.f_bavail * st.f_frsize
    with filler.open("wb") as f:
        remaining = max(0, free - leave_bytes)
        block = b"\0" * (1 << 20)
        while remaining > 0:
            n = min(remaining, len(block))
            try:
                f.write(block[:n])
                f.flush()
            except OSError:
                break
            remaining -= n
    return filler


def _wait(predicate, timeout_s: float) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.1)
    return False


def _check_db(db: Path) -> tuple[str, list[tuple[int, int, int]]]:
    conn = sqlite3.connect(db)
    try:
        ok = str(conn.execute("PRAGMA integrity_check").fetchone()[0])
        rows = conn.execute(
            "SELECT r.id, r.n_samples, COALESCE(SUM(c.n_samples), 0) FROM recordings r "
            "LEFT JOIN sample_chunks c ON c.recording_id = r.id GROUP BY r.id"
        ).fetchall()
        return ok, [(int(a), int(b), int(c)) for a, b, c in rows]
    finally:
        conn.close()


def test_disk_full_while_recording(small_fs: Path) -> None:
    server = ServerProcess(data_dir=small_fs / "data", port=free_port())
    try:
        server.start()
        with server.client() as api:
            r = api.post("/api/recording/start", json={})
            assert r.status_code == 200, r.text
            assert _wait(lambda: server.health()["recording"]["written_samples"] > 1000, 20)
            filler = _fill(small_fs, leave_bytes=64 * 1024)
            assert _wait(lambda: server.health()["recording"]["errors"] > 0, 30), (
                "the recorder never reported the full disk"
            )
            health = server.health()
            rec = health["recording"]
            print(f"disk full: recorder says {rec['last_error'][:160]!r}")
            assert rec["last_error"], "an error without a message"
            assert health["loop"]["ticks"] > 0 and server.proc is not None
            assert server.proc.poll() is None, "the server died on a full disk"
            # the drive goes safe: e-stop with the latched storage_error fault (server/app.py)
            assert _wait(lambda: "storage_error" in server.health()["safety"]["faults"], 10), (
                f"a failing recorder did not put the drive in the safe state: {health['safety']}"
            )
            safety = server.health()["safety"]
            assert safety["estop"] and safety["state"] != "ok", safety
            # Space again: the kept samples are written, nothing was dropped.
            filler.unlink()
            written = server.health()["recording"]["written_samples"]
            assert _wait(
                lambda: server.health()["recording"]["written_samples"] > written + 1000, 30
            ), "the recorder did not resume once space was back"
            assert server.health()["recording"]["dropped_samples"] == 0
            assert api.post("/api/recording/stop", json={}).status_code == 200
    finally:
        server.stop()
        server.kill()
    ok, recordings = _check_db(server.data_dir / "teletherm.db")
    assert ok == "ok"
    assert recordings and all(n == chunks for _id, n, chunks in recordings), recordings


def test_read_only_database_refuses_to_start(small_fs: Path) -> None:
    data = small_fs / "data"
    # A database as `serve` makes it (Alembic head, recovery), then the filesystem turns read-only.
    from server.storage.db import open_database

    data.mkdir()
    db = data / "teletherm.db"
    engine, _factory = open_database(f"sqlite:///{db}")
    engine.dispose()
    before = db.read_bytes()
    done = subprocess.run(
        ["mount", "-o", "remount,ro", str(small_fs)], capture_output=True, text=True, timeout=30
    )
    if done.returncode != 0:
        pytest.skip(f"cannot remount read-only here: {done.stderr.strip()}")
    try:
        run = subprocess.run(
            [
                *(sys.executable, "-m", "server", "serve"),
                *("--port", str(free_port()), "--data-dir", str(data)),
            ],
            capture_output=True,
            text=True,
            timeout=90,
            env={**os.environ, "TELETHERM_TOKEN": "read-only-test-token"},
            stdin=subprocess.DEVNULL,
        )
    except subprocess.TimeoutExpired:
        pytest.fail("serve kept running on a read-only database")
    finally:
        with contextlib.suppress(Exception):
            subprocess.run(["mount", "-o", "remount,rw", str(small_fs)], timeout=30)
    out = run.stdout + run.stderr
    print(f"read-only: exit {run.returncode}; {out.strip().splitlines()[-1:]}")
    assert run.returncode != 0, "serve started without writable storage"
    assert db.read_bytes() == before, "the database changed"
    assert _check_db(db)[0] == "ok"
    assert "read-only" in out.lower(), out[-2000:]
    assert "Traceback" not in out, out[-2000:]
    assert run.returncode == 2  # a usage error, reported on one line
