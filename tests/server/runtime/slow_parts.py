"""A controller slow at one known tick, for the trace tests (plugged in through
`LoopSpec.controller_factory`, importable in the control process: `tests` is on its path)."""

from __future__ import annotations

import time
from typing import Any

from server.control.schemes import make_controller

SLOW_CALL = 300  # the controller's 300th update, i.e. the loop's tick 300
#: 50 periods at 1 kHz: the next tick misses at least 4 deadlines, and no other phase of that tick
#: (the publish, which shares the GIL with the server in the thread runner) takes longer even
#: when the machine is loaded (5.5 ms was beaten by a publish under load 15, xdist beside it).
SLOW_S = 0.05


class SlowOnce:
    def __init__(self, inner: Any) -> None:
        self._inner = inner
        self.calls = 0

    def update(self, master: Any, slave: Any) -> Any:
        self.calls += 1
        if self.calls == SLOW_CALL:
            end = time.monotonic() + SLOW_S
            while time.monotonic() < end:  # busy: the phase computes, it does not sleep
                pass
        return self._inner.update(master, slave)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


def slow_once(coupling: str, **kwargs: Any) -> SlowOnce:
    return SlowOnce(make_controller(coupling, **kwargs))
