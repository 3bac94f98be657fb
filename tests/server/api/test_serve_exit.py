"""`teletherm serve` stopped by Ctrl-C (SIGINT) or SIGTERM shuts down cleanly and exits 0
(uvicorn alone re-raises the signal after its shutdown: exit 130, or death by SIGTERM)."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from tests.support.server import ServerProcess

pytestmark = pytest.mark.process  # the real `teletherm serve` subprocess


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_the_server_cleanly_with_status_0(tmp_path: Path, sig: int) -> None:
    srv = ServerProcess(tmp_path, env={"TELETHERM_RATE": "200"})
    srv.start()
    try:
        code = srv.stop(timeout_s=30.0, sig=signal.Signals(sig))  # None: it had to be killed
    finally:
        srv.kill()
    log = srv.log()
    assert code == 0, log[-2000:]
    assert "Traceback" not in log, log[-2000:]
