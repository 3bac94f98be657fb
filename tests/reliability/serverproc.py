"""The real `teletherm serve` process for the reliability and security tests.

Each `ServerProcess` is a subprocess (its own session, so `kill -9` reaches it alone and its
children can be found) on a free loopback port, with its data directory in the test's tmp dir
and a known experimenter token. Its stdout and stderr go to one log file, read by the tests that
check what the server says (and what it must never say: the token). Every start is bounded in
time and every process is killed at teardown.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parents[2]
TOKEN = "reliability-test-token-7f3c9a21d4e8b605"


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def serve_is_placeholder() -> bool:
    return "not available yet" in (REPO / "server" / "commands" / "serve.py").read_text()


def require_serve() -> None:
    """Skip (naming the missing piece) while `teletherm serve` has not landed."""
    if serve_is_placeholder():
        pytest.skip("`teletherm serve` has not landed yet (server/commands/serve.py, issue 5)")


@dataclass
class ServerProcess:
    data_dir: Path
    port: int
    token: str = TOKEN
    args: tuple[str, ...] = ()
    #: None: pass no --host at all (the server's default bind, which a test checks).
    host: str | None = "127.0.0.1"
    #: The module run with `python -m` (a test launcher may wrap `server`).
    module: str = "server"
    env: dict[str, str] = field(default_factory=dict)
    proc: subprocess.Popen[bytes] | None = None
    log_path: Path | None = None

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws_base(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    def start(self, timeout_s: float = 90.0) -> ServerProcess:
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = self.data_dir.parent / f"server-{self.port}-{time.monotonic_ns()}.log"
        env = {
            **os.environ,
            "TELETHERM_TOKEN": self.token,
            "PYTHONUNBUFFERED": "1",
            "PYTHONPATH": os.pathsep.join(
                p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p
            ),
            **self.env,
        }
        argv = [
            sys.executable,
            "-m",
            self.module,
            "serve",
            *(("--host", self.host) if self.host is not None else ()),
            "--port",
            str(self.port),
            "--data-dir",
            str(self.data_dir),
            *self.args,
        ]
        log = self.log_path.open("wb")
        self.proc = subprocess.Popen(
            argv,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            cwd=self.data_dir.parent,
            env=env,
            start_new_session=True,
        )
        log.close()
        self.wait_healthy(timeout_s)
        return self

    def wait_healthy(self, timeout_s: float = 90.0) -> dict[str, object]:
        deadline = time.monotonic() + timeout_s
        last: Exception | None = None
        while time.monotonic() < deadline:
            if self.proc is not None and self.proc.poll() is not None:
                raise AssertionError(
                    f"teletherm serve exited with {self.proc.returncode}:\n{self.log()[-3000:]}"
                )
            try:
                r = httpx.get(f"{self.base}/api/health", timeout=2.0)
                if r.status_code == 200:
                    return dict(r.json())
            except httpx.HTTPError as exc:
                last = exc
            time.sleep(0.1)
        self.kill()
        raise AssertionError(f"server not healthy in {timeout_s} s ({last}):\n{self.log()[-3000:]}")

    def log(self) -> str:
        if self.log_path is None or not self.log_path.exists():
            return ""
        return self.log_path.read_text(errors="replace")

    def health(self) -> dict[str, object]:
        r = httpx.get(f"{self.base}/api/health", timeout=5.0)
        r.raise_for_status()
        return dict(r.json())

    def client(self, authed: bool = True) -> httpx.Client:
        return httpx.Client(base_url=self.base, headers=self.auth if authed else {}, timeout=10.0)

    def children(self) -> list[int]:
        """Pids of the server's direct children (e.g. the control process)."""
        if self.proc is None:
            return []
        try:
            text = Path(f"/proc/{self.proc.pid}/task/{self.proc.pid}/children").read_text()
        except OSError:
            return []
        return [int(p) for p in text.split()]

    def kill9(self) -> list[int]:
        """SIGKILL the server process alone (a crash); returns the children it had."""
        assert self.proc is not None
        kids = self.children()
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)
        return kids

    def stop(self, timeout_s: float = 15.0) -> int | None:
        """SIGTERM and wait; SIGKILL the whole session if it does not end."""
        if self.proc is None or self.proc.poll() is not None:
            return None if self.proc is None else self.proc.returncode
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            return None

    def kill(self) -> None:
        if self.proc is None:
            return
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=10)


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # A zombie is dead for our purposes.
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def kill_session(pid: int) -> None:
    """SIGKILL a process group we started (teardown after a kill -9 left orphans)."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pid, signal.SIGKILL)
