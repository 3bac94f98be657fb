"""Two stations and a faulty network between them, as real processes on loopback.

    master (teletherm serve --role master --slave RELAY) -> relay (teletherm relay) -> slave

`RelayProcess` runs `python -m server relay` and reads its port from the line it prints when
listening; `pull()` stops it (SIGSTOP: the connections stay open and silent, a cut cable) and
`restore()` continues it. The stations are tests/support's `ServerProcess`es.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tests.support.server import REPO, ServerProcess, kill_session
from tests.support.wait import wait_until

LINK_TOKEN = "link-token-5b2e8c71a9d04f36"
#: The relay's one-way delay and jitter between the test stations, ms.
DELAY_MS = 50.0
JITTER_MS = 5.0
#: Generous for a shared, overloaded 2-core machine (a starved server is silent too); the
#: drive-off time is judged against it.
WATCHDOG_S = 2.0
#: The stations' loop rate: the link is rate-independent, and 200 Hz keeps two simulated loops
#: from overrunning (a latched `loop_overrun` refuses the reset) on a shared 2-core machine.
RATE_HZ = 200


class RelayProcess:
    def __init__(self, upstream: str, args: Sequence[str] = ()) -> None:
        self.upstream = upstream
        self.args = tuple(args)
        self.proc: subprocess.Popen[bytes] | None = None
        self.port = 0

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout_s: float = 120.0) -> RelayProcess:
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(REPO)}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "server", "relay", "--upstream", self.upstream, *self.args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            start_new_session=True,
        )
        assert self.proc.stdout is not None
        deadline = time.monotonic() + timeout_s
        line = b""
        while time.monotonic() < deadline and b"\n" not in line:
            ready, _, _ = select.select([self.proc.stdout], [], [], 1.0)
            if ready:
                chunk = os.read(self.proc.stdout.fileno(), 4096)
                if not chunk:
                    break
                line += chunk
        text = line.decode(errors="replace")
        assert "listening on" in text, f"relay did not start: {text!r}"
        self.port = int(text.split("listening on ")[1].split(" ")[0].rsplit(":", 1)[1])
        return self

    def pull(self) -> None:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGSTOP)

    def restore(self) -> None:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGCONT)

    def kill(self) -> None:
        if self.proc is not None:
            self.restore()
            kill_session(self.proc.pid)
            self.proc.wait(timeout=10)


def station(data_dir: Path, role: str, *args: str) -> ServerProcess:
    return ServerProcess(
        data_dir,
        args=("--role", role, "--link-watchdog", str(WATCHDOG_S), "--rate", str(RATE_HZ), *args),
        env={"TELETHERM_LINK_TOKEN": LINK_TOKEN, "TELETHERM_REALTIME": "false"},
    )


class Pair:
    def __init__(self, slave: ServerProcess, relay: RelayProcess, master: ServerProcess) -> None:
        self.slave, self.relay, self.master = slave, relay, master

    def links(self) -> tuple[dict[str, Any], dict[str, Any]]:
        return self.master.health()["link"], self.slave.health()["link"]

    def reset_both(self) -> None:
        """The experimenter's reset on the master (forwarded to the slave) until both run."""

        def ok() -> bool:
            m, s = self.master.health(), self.slave.health()
            if m["safety"]["state"] == "ok" and s["safety"]["state"] == "ok":
                return True
            self.master.call("POST", "/api/control/reset")
            return False

        wait_until(ok, what="both stations reset", interval_s=0.5, timeout_s=180.0)
