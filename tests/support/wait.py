"""Polling instead of sleeping: a busy machine makes every fixed sleep either too short or slow.

`wait_until(condition)` calls `condition()` until it returns something truthy and returns that
value; past the deadline it fails the test with `what` and the last value seen. Deadlines are
generous on purpose (a starved machine is slow, not wrong): a passing test costs only the time the
condition really took.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable
from typing import TypeVar

T = TypeVar("T")

#: Default deadline, s: ~100x what any condition takes on a quiet machine.
DEADLINE_S = 60.0


def wait_until(
    condition: Callable[[], T],
    *,
    timeout_s: float = DEADLINE_S,
    interval_s: float = 0.05,
    what: str = "condition",
) -> T:
    """Poll `condition` every `interval_s` until truthy (returned); AssertionError at the deadline.

    An exception from `condition` counts as "not yet" (a server still starting refuses
    connections) and is shown in the failure if it is the last thing seen."""
    deadline = time.monotonic() + timeout_s
    last: object = None
    while True:
        try:
            value = condition()
        except Exception as exc:  # not yet: remembered for the message
            last = exc
        else:
            if value:
                return value
            last = value
        if time.monotonic() >= deadline:
            raise AssertionError(
                f"timed out after {timeout_s:g} s waiting for {what}; last: {last!r}"
            )
        time.sleep(interval_s)


async def async_wait_until(
    condition: Callable[[], Awaitable[T]] | Callable[[], T],
    *,
    timeout_s: float = DEADLINE_S,
    interval_s: float = 0.05,
    what: str = "condition",
) -> T:
    """`wait_until` for the event loop: `condition` may be a plain or an async callable."""
    deadline = time.monotonic() + timeout_s
    last: object = None
    while True:
        try:
            value = condition()
            if asyncio.iscoroutine(value) or isinstance(value, asyncio.Future):
                value = await value
        except Exception as exc:
            last = exc
        else:
            if value:
                return value  # type: ignore[return-value]
            last = value
        if time.monotonic() >= deadline:
            raise AssertionError(
                f"timed out after {timeout_s:g} s waiting for {what}; last: {last!r}"
            )
        await asyncio.sleep(interval_s)
