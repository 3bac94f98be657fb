"""RuntimeStation retries a command whose reply did not come in time, and only that."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest

from server.experiments.station import RETRIES, RuntimeStation, StationError
from server.runtime.errors import BadArgument, CommandRefused, LoopTimedOut


class Flaky:
    """The runtime's command channel failing `n` times with `error`, then answering."""

    def __init__(self, n: int, error: type[LoopTimedOut | CommandRefused]) -> None:
        self.n, self.error, self.calls = n, error, 0

    async def command(self, op: str, timeout_s: float = 2.0, **args: Any) -> dict[str, Any]:
        self.calls += 1
        if self.calls <= self.n:
            raise self.error("no")
        return {"ok": True, "op": op}


def test_a_timed_out_command_is_retried() -> None:
    rt = Flaky(RETRIES - 1, LoopTimedOut)
    reply = asyncio.run(RuntimeStation(rt)._command("release"))
    assert reply["ok"] and rt.calls == RETRIES


@pytest.mark.parametrize(("n", "error"), [(1, BadArgument), (RETRIES, LoopTimedOut)])
def test_a_refusal_or_too_many_timeouts_is_a_station_error(
    n: int, error: type[LoopTimedOut | CommandRefused]
) -> None:
    rt = Flaky(n, error)
    with pytest.raises(StationError):
        asyncio.run(RuntimeStation(rt)._command("release"))
    assert rt.calls == (1 if error is not LoopTimedOut else RETRIES)
