"""A controller that can be made slow on demand, plugged in through the loop's factory seam.

`LoopSpec.controller_factory` names the controller factory the control process imports
(server/runtime/parts.py); `python -m tests.reliability.slow_controller serve ARGS...` runs the
real `teletherm serve` with this factory instead of `make_controller`. The real controller does
the work; before each update the wrapper looks at the file named by `TELETHERM_TEST_SLOW_FILE`:

    absent          no delay
    "once 0.2"      the next tick takes 0.2 s longer (then the file is removed)
    "every 0.004"   every tick takes 4 ms longer, as long as the file exists

so a test makes one tick slow, or all of them, in the real server process.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any

from server.control.schemes import make_controller

ENV = "TELETHERM_TEST_SLOW_FILE"


class SlowController:
    def __init__(self, inner: Any, flag_path: str | None) -> None:
        self._inner = inner
        self._flag = flag_path

    def _delay_s(self) -> float:
        if not self._flag:
            return 0.0
        try:
            with open(self._flag) as f:
                mode, _, value = f.read().strip().partition(" ")
        except OSError:
            return 0.0
        if mode == "once":
            try:
                os.unlink(self._flag)
            except OSError:
                return 0.0
        return float(value or 0.0)

    def update(self, master: Any, slave: Any) -> Any:
        delay_s = self._delay_s()
        if delay_s > 0:
            time.sleep(delay_s)
        return self._inner.update(master, slave)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


def make(coupling: str, **kwargs: Any) -> SlowController:
    return SlowController(make_controller(coupling, **kwargs), os.environ.get(ENV))


def main(argv: list[str]) -> int:
    import server.app
    from server.cli import main as cli_main

    original = server.app.loop_spec

    def loop_spec(settings: Any, **overrides: Any) -> Any:
        overrides.setdefault("controller_factory", "tests.reliability.slow_controller:make")
        return original(settings, **overrides)

    server.app.loop_spec = loop_spec  # type: ignore[assignment]
    return cli_main(argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
