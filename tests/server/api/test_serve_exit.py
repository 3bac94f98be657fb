"""`teletherm serve` stopped by Ctrl-C (SIGINT) or SIGTERM shuts down cleanly and exits 0
(uvicorn alone re-raises the signal after its shutdown: exit 130, or death by SIGTERM)."""

from __future__ import annotations

import signal
import subprocess
from pathlib import Path

import pytest

from tests.server.api.server_proc import Server


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_the_server_cleanly_with_status_0(tmp_path: Path, sig: int) -> None:
    srv = Server(tmp_path, TELETHERM_RATE="200")
    srv.start(timeout_s=120.0)
    proc = srv.proc
    assert proc is not None
    try:
        proc.send_signal(sig)
        code = proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)
        raise
    finally:
        srv.proc = None
    log = srv.log()
    assert code == 0, log[-2000:]
    assert "Traceback" not in log, log[-2000:]
