"""Start-up waits for a control process as long as it makes progress (issue 14 item 4).

Real child processes on a real socket pair stand in for a control process that is slow to
start: one that burns CPU past `start_timeout_s` before its hello is waited for; one that sits
idle is given up after `start_timeout_s`; one that exits ends the wait at once.
"""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys
import time

import pytest

from server.runtime.parts import LoopSpec
from server.runtime.service import Runtime

pytestmark = pytest.mark.process  # real child processes, seconds of CPU each

BUSY_THEN_HELLO = """
import os, socket, sys, time
sock = socket.socket(fileno=int(sys.argv[1]))
end = time.process_time() + float(sys.argv[2])
while time.process_time() < end:
    pass
sock.send(b"hello")
time.sleep(5)
"""


def _wait(code: str, *args: str, timeout_s: float) -> tuple[bytes | Exception, float]:
    ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    proc = subprocess.Popen(
        [sys.executable, "-c", code, str(theirs.fileno()), *args], pass_fds=(theirs.fileno(),)
    )
    theirs.close()
    runtime = Runtime(LoopSpec(), start_timeout_s=timeout_s)
    runtime._proc = proc
    ours.setblocking(False)

    async def go() -> bytes:
        runtime._aloop = asyncio.get_running_loop()
        return await runtime._await_hello(ours)

    t0 = time.monotonic()
    try:
        result: bytes | Exception = asyncio.run(go())
    except Exception as exc:  # what start() turns into "the control loop did not start"
        result = exc
    finally:
        proc.kill()
        proc.wait()
        ours.close()
    return result, time.monotonic() - t0


def test_a_process_making_progress_is_waited_for_past_the_timeout() -> None:
    # 3 s of its own CPU before the hello, against a 1.5 s no-progress timeout
    result, waited_s = _wait(BUSY_THEN_HELLO, "3.0", timeout_s=1.5)
    assert result == b"hello"
    assert waited_s >= 3.0


def test_an_idle_process_is_given_up_after_the_timeout() -> None:
    result, waited_s = _wait("import time; time.sleep(60)", timeout_s=1.5)
    assert isinstance(result, TimeoutError), result
    assert "without progress" in str(result)
    assert waited_s < 30.0  # not the 600 s cap


def test_a_process_that_exits_is_reported_at_once() -> None:
    # its end of the socket closes: the empty packet start() reports as "exited during start-up"
    result, waited_s = _wait("import sys; sys.exit(3)", timeout_s=30.0)
    assert result == b"", result
    assert waited_s < 25.0
