"""The tuning card (issue 16 item 5): a gains proposal from `teletherm autotune` opened in the
console, applied to the station, and its display loop step-tested on the rig beside the
prediction — in headless Chromium against the real server (the 200 Hz session station, whose
simulator is the nominal rig the proposal is designed for)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from drivers.sim.plant import PlantConfig
from server.tuning.proposal import propose
from tests.web.conftest import (
    SESSION_RATE_HZ,
    Server,
    _open_console,
    station_ready,
    told_on_failure,
)

pytestmark = pytest.mark.browser

SCHEME = "temperature-temperature"


@pytest.fixture
def server(session_station: Server) -> Server:
    return session_station


@pytest.fixture
def proposal_file(tmp_path: Path) -> Path:
    path = tmp_path / "gains.json"
    proposal = propose(PlantConfig(), rate_hz=float(SESSION_RATE_HZ), station="nominal")
    path.write_text(json.dumps(proposal))
    return path


@pytest.fixture
def restored(server: Server) -> Iterator[dict[str, Any]]:
    """The station's coupling, gains and neutral put back for the next test."""
    before = server.request("GET", "/api/control")
    yield before
    station_ready(server)
    server.request(
        "PUT", "/api/control/coupling", {"coupling": before["coupling"], "gains": before["gains"]}
    )
    server.request("PUT", "/api/control/neutral", {"neutral_c": before["neutral_c"]})


def _answer_has(page: Any, text: str, timeout_ms: float = 30_000) -> None:
    page.wait_for_function(
        "t => document.querySelector('#tune-answer').textContent.includes(t)",
        arg=text,
        timeout=timeout_ms,
    )


def _open_card(context: Any, server: Server) -> Any:
    station_ready(server)
    page = _open_console(context, server, "?stream=100")
    page.click("#tuning-card > summary")
    return page


def test_apply_a_proposal_and_step_test_it_beside_the_prediction(
    context: Any, server: Server, proposal_file: Path, restored: dict[str, Any]
) -> None:
    proposal = json.loads(proposal_file.read_text())
    page = _open_card(context, server)
    with told_on_failure(server):
        page.set_input_files("#tune-file", str(proposal_file))
        _answer_has(page, "schemes")
        page.select_option("#tune-scheme", SCHEME)
        rows = page.locator("#tune-loops tr[data-loop]")
        assert rows.count() == len(proposal["schemes"][SCHEME]["gains"])
        assert "margin" in page.inner_text("#tune-loops")
        assert "predicted" in page.inner_text("#tune-result")  # the prediction alone, drawn
        assert page.locator("#tune-plot canvas").count() == 1

        # a step test before the gains are in force is refused, and nothing moves
        page.click("#tune-step")
        _answer_has(page, "apply this proposal first")
        assert server.request("GET", "/api/control")["neutral_c"] == restored["neutral_c"]

        page.click("#tune-apply")
        _answer_has(page, "applied")
        control = server.request("GET", "/api/control")
        assert control["coupling"] == SCHEME
        for loop, g in proposal["schemes"][SCHEME]["gains"].items():
            assert control["gains"][loop]["kp"] == pytest.approx(g["kp"]), loop
            assert control["gains"][loop]["ki"] == pytest.approx(g["ki"]), loop
        # the coupling card shows what is now in force
        page.wait_for_function(f"document.querySelector('#scheme').value === '{SCHEME}'")

        page.click("#tune-step")
        # 10 s of the loop's own time (the ring's t_s), however slow the machine
        _answer_has(page, "step test done", timeout_ms=120_000)
    result = page.locator("#tune-result")
    samples = int(result.get_attribute("data-samples") or 0)
    final = float(result.get_attribute("data-final") or "nan")
    rms = float(result.get_attribute("data-rms") or "nan")
    print(
        f"step test: {samples} samples, final {final:.3f} of the step, rms vs predicted {rms:.3f}"
    )
    assert samples > 300  # ~100 Hz for 10 s
    assert 0.85 <= final <= 1.15, final  # the display reached the new setpoint
    assert rms < 0.2, rms  # and followed the prediction
    assert page.locator("#tune-plot canvas").count() == 1
    assert "measured" in result.inner_text()
    # the setpoint is back where it was
    assert server.request("GET", "/api/control")["neutral_c"] == restored["neutral_c"]


def test_a_file_that_is_not_a_proposal_is_refused_by_name(
    context: Any, server: Server, tmp_path: Path
) -> None:
    bad = tmp_path / "station.json"
    bad.write_text(json.dumps({"format": "teletherm-station/1", "plant": {}}))
    page = _open_card(context, server)
    page.set_input_files("#tune-file", str(bad))
    _answer_has(page, "station.json")
    assert "not a gains proposal" in page.inner_text("#tune-answer")
    assert page.is_disabled("#tune-apply") and page.is_disabled("#tune-step")
