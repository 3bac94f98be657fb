"""`/api/health`'s trace summary and `/api/health/trace` on the real app (in-process)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from server.control import ticktrace as tt
from tests.support.inprocess import InProcessServer
from tests.support.wait import wait_until


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[InProcessServer]:
    data: Path = tmp_path_factory.mktemp("trace-api")
    with InProcessServer(data, rate=500, loop_runner="thread") as srv:
        yield srv


def test_health_carries_the_trace_summary_beside_the_old_keys(server: InProcessServer) -> None:
    loop = wait_until(
        lambda: (
            (lp := server.get("/api/health", auth=False)["loop"])["trace"].get("since_start") and lp
        ),
        what="the loop's first stats and a trace summary",
    )
    for key in ("ticks", "missed_deadlines", "lateness_us", "compute_us", "policy", "spin_us"):
        assert key in loop
    # what the kernel says, read back: a loop in a thread of the server shares its scheduling
    assert loop["realtime"]["policy"] == loop["server_sched"]["policy"] == "SCHED_OTHER"
    assert loop["server_cpus"] is None  # not pinned: the loop is not real-time here
    assert loop["spin"]["max_us"] == pytest.approx(200.0) and loop["spin_us"] <= 200.0 + 1e-9
    trace = loop["trace"]
    assert trace["ticks"] > 0
    assert set(trace["phases_us"]) == set(tt.PHASES)
    assert set(trace["causes"]) == {"late", "missed"}
    assert trace["late_us"] == pytest.approx(200.0)  # a tenth of the 2 ms period
    assert set(trace["causes"]["missed"]) <= set(tt.CAUSES)


def test_the_trace_endpoint_returns_every_tick_in_order(server: InProcessServer) -> None:
    status, _ = server.request("GET", "/api/health/trace", auth=False)
    assert status == 401
    body = server.get("/api/health/trace?seconds=1")
    assert body["causes"] == list(tt.CAUSES) and body["phases"] == list(tt.PHASES)
    data = body["data"]
    ticks = data["tick"]
    assert 0 < body["n"] == len(ticks) <= 500
    assert ticks == list(range(ticks[0], ticks[0] + len(ticks)))
    for phase in tt.PHASES:
        assert len(data[f"{phase}_us"]) == len(ticks)
        assert all(v >= 0 for v in data[f"{phase}_us"])
    later = server.get(f"/api/health/trace?since_tick={ticks[-1]}")
    assert all(t > ticks[-1] for t in later["data"]["tick"])
