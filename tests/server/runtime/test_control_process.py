"""The control process through its socket: start, command, stop, and the server's death."""

from __future__ import annotations

import asyncio
import subprocess
import sys
import time

import numpy as np
import orjson
import pytest

from server.runtime import wire
from server.runtime.errors import BadArgument, LoopUnavailable, UnknownCommand
from server.runtime.parts import LoopSpec
from server.runtime.service import Runtime


def spec(**kw: object) -> LoopSpec:
    return LoopSpec(rate_hz=500.0, realtime=False, **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("runner", ["process", "thread"])
def test_commands_take_effect_at_the_tick_they_name(runner: str) -> None:
    async def scenario() -> None:
        # neutral 30 C with the display at 32 C: the drive is on until the e-stop
        rt = Runtime(spec(coupling="flux-flux", neutral_c=30.0), runner=runner, history_s=5.0)
        seen: list[np.ndarray] = []
        events: list[dict[str, object]] = []
        rt.sample_listeners.append(seen.append)
        rt.event_listeners.append(events.append)
        await rt.start()
        try:
            while rt.samples_received < 50:
                await asyncio.sleep(0.01)
            reply = await rt.command("estop", reason="test")
            assert reply["ok"] and reply["safety"]["state"] == "estop"
            k_tick = rt.columns.index("tick")
            while rt.samples_received == 0 or np.concatenate(seen)[-1, k_tick] < reply["tick"] + 2:
                await asyncio.sleep(0.01)
            data = np.concatenate(seen)
            cols = rt.columns
            tick, drive = data[:, cols.index("tick")], data[:, cols.index("drive_on")]
            assert np.all(np.diff(tick) == 1)
            assert np.all(drive[tick >= reply["tick"]] == 0.0)
            # Until the e-stop's tick the drive is on — unless the real supervisor tripped by
            # itself first (a starved loop trips loop_overrun on a loaded machine): then up to
            # that trip's tick, as the loop's own safety_state event names it.
            trips = [
                int(e["tick"])  # type: ignore[call-overload]
                for e in events
                if e.get("event") == "safety_state" and int(e["tick"]) < reply["tick"]  # type: ignore[call-overload]
            ]
            edge = min(trips, default=reply["tick"])
            assert np.all(drive[tick < edge] == 1.0)
            assert np.any(tick < edge)
            with pytest.raises(BadArgument) as err:
                await rt.command("set_control", coupling="telepathy")
            assert err.value.field == "coupling"
            with pytest.raises(UnknownCommand):
                await rt.command("no_such_op")
            # The reset clears the e-stop once no trip condition holds. A starved loop's own
            # loop_overrun holds as long as the machine starves it (load average 30 here, for
            # minutes): then the refusal must name it, and nothing else may be holding.
            deadline = time.monotonic() + 10.0
            while not (answer := await rt.command("reset"))["reset"]:
                if time.monotonic() > deadline:
                    assert "loop_overrun" in answer["safety"]["faults"], answer["safety"]
                    break
                await asyncio.sleep(0.2)
        finally:
            await rt.stop()
        assert rt.bye is not None and rt.bye["safe"] is True
        assert not rt.running

    asyncio.run(scenario())


def test_the_loop_ends_by_itself_when_the_server_is_gone() -> None:
    ours, theirs = wire.socketpair()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "server.runtime.control_process",
            str(theirs.fileno()),
            orjson.dumps(spec().to_dict()).decode(),
        ],
        pass_fds=(theirs.fileno(),),
    )
    theirs.close()
    try:
        kind, hello = wire.decode(ours.recv(1 << 16), 0)
        assert kind == "hello" and "columns" in hello
        ours.close()  # the server dies: EOF on the loop's socket
        assert proc.wait(10) == 0  # the loop went safe and exited cleanly
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_board_that_cannot_connect_fails_the_start_with_its_error() -> None:
    async def scenario() -> None:
        rt = Runtime(spec(master_port="/dev/does-not-exist"))
        with pytest.raises(LoopUnavailable, match="could not start"):
            await rt.start()
        await rt.stop()

    t0 = time.monotonic()
    asyncio.run(scenario())
    assert time.monotonic() - t0 < 30
