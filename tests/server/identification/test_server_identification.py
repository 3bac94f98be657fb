"""End to end: the real `teletherm serve` (simulator), a touch through the REST API, and the
identification event on the experimenter's /ws/telemetry (a real websockets client)."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from websockets.asyncio.client import connect

from server.identification.calibration import StationCalibration, save_calibration
from server.identification.estimator import SensorModel
from tests.server.api.wsclient import url
from tests.support.server import ServerProcess

pytestmark = pytest.mark.process  # the real `teletherm serve` subprocess


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    data: Path = tmp_path_factory.mktemp("serve-ident")
    # A stored station calibration is what the server must use (a wrong one would show).
    save_calibration(data, StationCalibration("default", SensorModel(r_series_m2k_w=5e-4)))
    with ServerProcess(
        data,
        env={
            "TELETHERM_RATE": "250",
            "TELETHERM_COUPLING": "temperature-temperature",
            # Accuracy is judged here, not promptness (test_budget.py tests the deadline).
            "TELETHERM_IDENT_DEADLINE_S": "10",
        },
    ) as srv:
        yield srv


async def touch_and_listen(
    server: ServerProcess, material: str, temp_c: float, timeout_s: float = 90.0
) -> list[dict[str, Any]]:
    """Touch, then read frames until the identification event; the event frames seen."""
    seen: list[dict[str, Any]] = []
    async with connect(url(server.ws, history=0, rate=10), max_size=None) as ws:
        await ws.recv()  # hello
        status, body = await asyncio.to_thread(
            server.request,
            "POST",
            "/api/sim/touch",
            {"material": material, "object_temp_c": temp_c},
        )
        assert status == 200, body
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            msg = json.loads(await asyncio.wait_for(ws.recv(), timeout_s))
            if msg.get("type") in ("event", "identification"):
                seen.append(msg)
            if msg.get("type") == "identification":
                break
    status, _ = await asyncio.to_thread(server.request, "POST", "/api/sim/release")
    assert status == 200
    return seen


def test_a_touch_yields_one_identification_event_on_the_telemetry(server: ServerProcess) -> None:
    seen = asyncio.run(touch_and_listen(server, "glass", 12.0))
    idents = [m for m in seen if m["type"] == "identification"]
    assert len(idents) == 1, seen
    ev = idents[0]
    contact = [m for m in seen if m.get("event") == "contact" and m.get("contact")]
    assert contact, "the contact event precedes the identification"
    assert ev["event"] == "identification"
    assert 0 < ev["after_s"] <= 1.0  # decided from at most 1 s of contact data
    names = [c["name"] for c in ev["candidates"]]
    assert "glass" in names[:3], ev
    probs = [c["probability"] for c in ev["candidates"]]
    # each probability is rounded to 4 decimals on the wire: the sum may exceed 1 by 5e-5 each
    assert probs == sorted(probs, reverse=True)
    assert 0 < sum(probs) <= 1.0 + 5e-5 * len(probs)
    assert ev["effusivity"] is not None and ev["uncertainty"] is not None
    assert ev["object_temp_c"] == pytest.approx(12.0, abs=2.0)
    assert server.request("GET", "/api/health")[1]["identification"]["deadline_s"] == 10.0


def test_the_event_needs_the_experimenters_token(server: ServerProcess) -> None:
    async def without_token() -> None:
        async with connect(url(server.ws, token=None), max_size=None) as ws:
            await asyncio.wait_for(ws.recv(), 60)

    with pytest.raises(Exception, match=r"403|1008"):
        asyncio.run(without_token())
