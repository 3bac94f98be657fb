"""The real runtime's tick trace: a controller made slow at a known tick is named as the cause of
the deadlines it made the loop miss, in the trace the server reads from shared memory and in the
health summary. Judged by the loop's own tick numbers, not by wall time: on a busy machine other
ticks may be late too (with their own causes), the slow one is always `control`."""

from __future__ import annotations

import asyncio
import os

import numpy as np
import pytest

from server.control import ticktrace as tt
from server.runtime.parts import LoopSpec
from server.runtime.service import Runtime
from tests.server.runtime import slow_parts
from tests.support.wait import async_wait_until


@pytest.mark.parametrize("runner", ["process", "thread"])
def test_the_slow_phase_is_the_named_cause_in_the_servers_trace(runner: str) -> None:
    async def scenario() -> None:
        spec = LoopSpec(
            rate_hz=1000.0,
            realtime=False,
            controller_factory="tests.server.runtime.slow_parts:slow_once",
        )
        rt = Runtime(spec, runner=runner, history_s=2.0)
        await rt.start()
        path = rt.spec.trace_path
        try:
            assert path and not os.path.exists(path)  # mapped by both ends, its name gone

            def past_the_slow_tick() -> bool:
                rows = rt.trace_rows()
                return rows.shape[0] > 0 and rows[-1, tt.C_TICK] > slow_parts.SLOW_CALL + 5

            await async_wait_until(past_the_slow_tick, what="ticks past the slow one")
            rows = rt.trace_rows()
            assert np.all(np.diff(rows[:, tt.C_TICK]) == 1)  # in order, none lost
            after = rows[rows[:, tt.C_TICK] == slow_parts.SLOW_CALL + 1][0]
            assert tt.CAUSES[int(after[tt.C_CAUSE])] == "control"
            assert after[tt.C_MISSED] >= 4
            slow = rows[rows[:, tt.C_TICK] == slow_parts.SLOW_CALL][0]
            control_us = tt.phase_durations_us(slow[np.newaxis])[0, tt.PHASES.index("control")]
            assert control_us >= slow_parts.SLOW_S * 1e6
            # every missed deadline of the run has a cause
            assert not (rows[rows[:, tt.C_MISSED] > 0, tt.C_CAUSE] == tt.ON_TIME).any()

            def health_names_it() -> dict[str, object] | None:
                trace = rt.status()["loop"]["trace"]
                since = (trace.get("since_start") or {}).get("missed") or {}
                return trace if since.get("control", 0) >= 4 else None

            trace = await async_wait_until(health_names_it, what="the cause in health")
            assert trace["causes"]["missed"].get("control", 0) >= 4  # type: ignore[index]
            assert set(trace["phases_us"]) == set(tt.PHASES)  # type: ignore[arg-type]
            loop = rt.status()["loop"]
            # the since-start causes add up to the scheduler's count (the same stats message)
            assert sum(trace["since_start"]["missed"].values()) == loop["missed_deadlines"]  # type: ignore[index]
        finally:
            await rt.stop()
        assert not os.path.exists(path)

    asyncio.run(scenario())
