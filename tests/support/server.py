"""The real `teletherm serve` in a subprocess: the one launcher every process-level test uses.

A `ServerProcess` runs `python -m server serve` on the simulator (or on the boards its `args`
name) on a free loopback port, with its data directory where the test says and a known
experimenter token. The process gets its own session, so `kill -9` reaches it alone and its
children (the control process) can be found; stdout and stderr go to one log file beside the
data directory (never inside it: tests scan the data directory for the token), appended to on
every start so a restarted server's log holds both runs. Every start is bounded in time; `stop`
(SIGTERM or SIGINT) and `kill` always end it, and the fixtures call `kill` at teardown.

Starting one is what marks a test as the `process` tier (tests/support/tiers.py).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import httpx

from tests.support.tiers import require_marker
from tests.support.wait import wait_until

REPO = Path(__file__).resolve().parents[2]
TOKEN = "test-token-7f3c9a21d4e8b605"
#: A start is bounded: the shared 2-core machine can take tens of seconds under load.
START_TIMEOUT_S = 180.0


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class ServerProcess:
    """One `teletherm serve` subprocess and how to talk to it (HTTP here, websockets via `ws`).

    `args` are extra `serve` flags; `env` extra environment (`TELETHERM_*` settings); `host=None`
    passes no `--host` (the server's default bind, which a test checks); `module` is what
    `python -m` runs (a test may wrap `server`)."""

    def __init__(
        self,
        data_dir: Path,
        *,
        args: Sequence[str] = (),
        env: Mapping[str, str] | None = None,
        port: int | None = None,
        host: str | None = "127.0.0.1",
        token: str = TOKEN,
        module: str = "server",
    ) -> None:
        self.data_dir = Path(data_dir)
        self.args = tuple(args)
        self.env = dict(env or {})
        self.port = port if port is not None else free_port()
        self.host = host
        self.token = token
        self.module = module
        self.proc: subprocess.Popen[bytes] | None = None
        self.log_path = self.data_dir.parent / f"server-{self.data_dir.name}-{self.port}.log"

    # -- addresses -------------------------------------------------------------------------------
    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    ws_base = ws

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    # -- life ------------------------------------------------------------------------------------
    def start(self, timeout_s: float = START_TIMEOUT_S) -> ServerProcess:
        """Start and wait until /api/health answers and the loop has ticked."""
        require_marker("process", "a `teletherm serve` subprocess")
        self.data_dir.mkdir(parents=True, exist_ok=True)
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
        with self.log_path.open("ab") as log:
            self.proc = subprocess.Popen(
                argv,
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                cwd=self.data_dir.parent,
                env=env,
                start_new_session=True,
            )
        self.wait_ready(timeout_s)
        return self

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> dict[str, Any]:
        """Poll /api/health until 200 with `loop.ticks > 0`; fail with the log if the process
        exits or the deadline passes (and kill it then)."""
        deadline = time.monotonic() + timeout_s
        last: object = None
        while time.monotonic() < deadline:
            if self.proc is not None and self.proc.poll() is not None:
                raise AssertionError(
                    f"teletherm serve exited with {self.proc.returncode}:\n{self.log()[-3000:]}"
                )
            try:
                r = httpx.get(f"{self.base}/api/health", timeout=15.0)
                if r.status_code == 200:
                    health = dict(r.json())
                    if (health.get("loop") or {}).get("ticks", 0) > 0:
                        return health
                last = r.status_code
            except httpx.HTTPError as exc:
                last = exc
            time.sleep(0.1)
        self.kill()
        raise AssertionError(f"server not ready in {timeout_s} s ({last!r}):\n{self.log()[-3000:]}")

    wait_healthy = wait_ready

    def __enter__(self) -> ServerProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        try:
            self.stop()
        finally:
            self.kill()

    def stop(self, timeout_s: float = 20.0, sig: signal.Signals = signal.SIGTERM) -> int | None:
        """Send `sig` (SIGTERM, or SIGINT as Ctrl-C) and wait; SIGKILL the session if it does
        not end. Returns the exit code (None if it had to be killed or never started)."""
        if self.proc is None or self.proc.poll() is not None:
            return None if self.proc is None else self.proc.returncode
        self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            return None

    def kill(self) -> None:
        """SIGKILL the server's whole session (teardown: nothing it started survives)."""
        if self.proc is None:
            return
        kill_session(self.proc.pid)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=10)

    def kill9(self) -> list[int]:
        """SIGKILL the server process alone (a crash); returns the children it had."""
        assert self.proc is not None
        kids = self.children()
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)
        return kids

    def children(self) -> list[int]:
        """Pids of the server's direct children (e.g. the control process)."""
        if self.proc is None:
            return []
        try:
            text = Path(f"/proc/{self.proc.pid}/task/{self.proc.pid}/children").read_text()
        except OSError:
            return []
        return [int(p) for p in text.split()]

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    # -- HTTP ------------------------------------------------------------------------------------
    def request(
        self, method: str, path: str, body: Any = None, auth: bool = True, timeout_s: float = 30.0
    ) -> tuple[int, Any]:
        """One REST call; (status, parsed JSON, or the text when the body is not JSON)."""
        r = httpx.request(
            method,
            self.base + path,
            content=json_body(body),
            headers={**(self.auth if auth else {}), **JSON_HEADERS},
            timeout=timeout_s,
        )
        return r.status_code, parse_body(r)

    def get(self, path: str, auth: bool = True) -> Any:
        """GET that must answer 200; the parsed JSON."""
        status, body = self.request("GET", path, auth=auth)
        assert status == 200, (path, status, body)
        return body

    def call(self, method: str, path: str, body: Any = None, auth: bool = True) -> Any:
        """A call that must succeed (2xx); the parsed JSON (None for an empty body)."""
        status, out = self.request(method, path, body, auth=auth)
        assert 200 <= status < 300, (method, path, status, out)
        return out

    def health(self) -> dict[str, Any]:
        return dict(self.get("/api/health"))  # the experimenter's view (the public one is blind)

    def wait_loop_time(self, seconds: float) -> dict[str, Any]:
        """Wait until the loop has run `seconds` more of its own time (`loop.uptime_s`, published
        every 0.25 s), not of the wall clock: a starved loop takes longer. Returns the health."""
        return wait_loop_time(self.health, seconds)

    def client(self, authed: bool = True) -> httpx.Client:
        return httpx.Client(base_url=self.base, headers=self.auth if authed else {}, timeout=30.0)


def wait_loop_time(health: Callable[[], dict[str, Any]], seconds: float) -> dict[str, Any]:
    start = float(health()["loop"]["uptime_s"])
    return wait_until(
        lambda: (h := health())["loop"]["uptime_s"] >= start + seconds and h,
        what=f"{seconds:g} s of the loop's time",
    )


JSON_HEADERS = {"Content-Type": "application/json"}


def json_body(body: Any) -> bytes | None:
    """The request body as JSON, NaN and Infinity included (tests send them on purpose: the
    server must refuse them with a 422, and httpx's own `json=` would refuse to send them)."""
    return None if body is None else json.dumps(body).encode()


def parse_body(r: httpx.Response) -> Any:
    if not r.content:
        return None
    try:
        return r.json()
    except (json.JSONDecodeError, UnicodeDecodeError):
        return r.text


@contextlib.contextmanager
def running(data_dir: Path, **kwargs: Any) -> Iterator[ServerProcess]:
    """`with running(tmp_path / "data", env=...) as server:` — started, always killed."""
    proc = ServerProcess(data_dir, **kwargs)
    try:
        yield proc.start()
    finally:
        proc.stop()
        proc.kill()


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
