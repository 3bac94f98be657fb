"""RuntimeStation retries a command whose reply did not come in time, and only that."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest

from server.experiments.station import RETRIES, RuntimeStation, StationError
from server.runtime.service import CommandFailed


class Flaky:
    """The runtime's command channel failing `n` times with `reason`, then answering."""

    def __init__(self, n: int, reason: str) -> None:
        self.n, self.reason, self.calls = n, reason, 0

    async def command(self, op: str, timeout_s: float = 2.0, **args: Any) -> dict[str, Any]:
        self.calls += 1
        if self.calls <= self.n:
            raise CommandFailed("no", self.reason)
        return {"ok": True, "op": op}


def test_a_timed_out_command_is_retried() -> None:
    rt = Flaky(RETRIES - 1, "timeout")
    reply = asyncio.run(RuntimeStation(rt)._command("release"))
    assert reply["ok"] and rt.calls == RETRIES


@pytest.mark.parametrize(("n", "reason"), [(1, "invalid_argument"), (RETRIES, "timeout")])
def test_a_refusal_or_too_many_timeouts_is_a_station_error(n: int, reason: str) -> None:
    rt = Flaky(n, reason)
    with pytest.raises(StationError):
        asyncio.run(RuntimeStation(rt)._command("release"))
    assert rt.calls == (1 if reason != "timeout" else RETRIES)
