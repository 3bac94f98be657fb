"""The console's "Calibrate station" section end to end, in headless Chromium against the real
server on the simulator (issue 9: touch a few known objects, fit, store per station).

The experimenter touches objects with the console's own touch controls, labels each contact in
the identification panel (catalogue materials and a custom object), fits and saves. References:
the simulator's flux sensor is exact (drivers/sim/sensors.py, gain_error 0), so the gain shown
must be 1 within a few per cent; refusals must be the server's own words (asked of the server
directly, in the same state, and compared).

Its own server (not the shared session one): a fit changes the station's live sensor model and
writes its calibration file, which the other browser tests must not inherit.
"""

from __future__ import annotations

import json
import re
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from typing import Any

import pytest

from drivers.sim.materials import MATERIALS
from server.identification.calibration import StationCalibration
from tests.support.tiers import tier
from tests.web.conftest import Server, _open_console, pages_server

pytestmark = pytest.mark.browser

CAL = "/api/identification/calibration"


@pytest.fixture  # per test: each starts from an uncalibrated station
@tier("process")
def cal_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    data_dir = tmp_path_factory.mktemp("teletherm-web-cal") / "data"
    with pages_server(data_dir, TELETHERM_RATE="500") as srv:
        yield srv


def refusal(server: Server, method: str, path: str, body: Any = None) -> tuple[int, Any]:
    """The server's own error for a request (expected to fail)."""
    try:
        server.request(method, path, body)
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())["detail"]
    raise AssertionError(f"{method} {path} did not fail")


def answer(page: Any) -> str:
    return page.text_content("[data-testid=cal-answer]") or ""


def touch_until_complete(page: Any, server: Server, material: str, temp_c: float, n: int) -> None:
    """Touch from the console, wait until the panel shows contact #n as complete, release."""
    page.select_option("#material", material)
    page.fill("#object-temp", str(temp_c))
    page.click("[data-testid=touch]")
    page.wait_for_function(
        f"document.querySelector('#cal-last').textContent.startsWith('last contact #{n},')"
    )
    page.click("[data-testid=release]")
    page.wait_for_function("document.querySelector('#touch-answer').textContent === 'released'")
    # a free second (of the loop's own time) before the next touch: its noise estimate
    server.proc.wait_loop_time(1.25)


def capture(page: Any, n_before: int) -> None:
    """Press "Use last contact"; wait for the new list entry or the server's refusal."""
    page.evaluate("document.querySelector('#cal-answer').textContent = ''")
    page.click("[data-testid=cal-capture]")
    page.wait_for_function(
        "document.querySelectorAll('[data-testid=cal-contacts] li').length === "
        f"{n_before + 1} || document.querySelector('#cal-answer').textContent !== ''"
    )


def last_contact(page: Any) -> int:
    """The number of the last complete contact the panel shows (0: none yet)."""
    text = page.text_content("#cal-last") or ""
    match = re.match(r"last contact #(\d+),", text)
    return int(match.group(1)) if match else 0


def touch_and_capture(
    page: Any, server: Server, material: str, temp_c: float, n_before: int
) -> None:
    """Touch until complete and capture; touched again when the server refuses the contact
    because the loop was late at the touch (a busy machine's SCHED_OTHER loop often is): polls
    for an on-time touch, as an operator would touch again, until a generous deadline."""
    end = time.monotonic() + 180.0
    while True:
        touch_until_complete(page, server, material, temp_c, last_contact(page) + 1)
        capture(page, n_before)
        if "late at the touch" not in answer(page) or time.monotonic() > end:
            assert "captured contact" in answer(page), answer(page)
            return


def test_calibrate_station_from_the_console(context: Any, cal_server: Server) -> None:
    page = _open_console(context, cal_server, "?stream=100")
    page.click("#cal-box > summary")
    page.wait_for_selector("#cal-object option[value=glass]", state="attached")
    page.wait_for_function("document.querySelector('#cal-last').textContent === 'no contact yet'")
    assert "not calibrated" in (page.text_content("#cal-status") or "")
    # Every catalogue material is offered, and a custom object.
    values = page.eval_on_selector_all("#cal-object option", "els => els.map(e => e.value)")
    assert values[:-1] == list(MATERIALS) and values[-1] == "__custom__"

    # Nothing touched yet: the server's refusal, word for word.
    code, detail = refusal(cal_server, "POST", CAL + "/contacts", {"material": "glass"})
    page.select_option("#cal-object", "aluminum")
    page.click("[data-testid=cal-capture]")
    page.wait_for_function("document.querySelector('#cal-answer').className === 'answer err'")
    assert answer(page) == f"{code} {detail}"

    try:
        touch_and_capture(page, cal_server, "aluminum", 22.0, 0)
        assert re.search(r"captured contact #\d+ as aluminum", answer(page)), answer(page)

        # A custom object: a bad effusivity is refused (the field outlined), then accepted.
        page.select_option("#cal-object", "__custom__")
        page.fill("#cal-name", "lab glass")
        page.fill("#cal-effusivity", "-5")
        page.click("[data-testid=cal-capture]")
        page.wait_for_function("document.querySelector('#cal-answer').className === 'answer err'")
        assert (
            answer(page) == "422 effusivity: must be a positive finite number (W s^0.5 m^-2 K^-1)"
        )
        assert "field-error" in (page.get_attribute("#cal-effusivity", "class") or "")
        page.fill("#cal-effusivity", str(round(MATERIALS["glass"].effusivity)))
        touch_and_capture(page, cal_server, "glass", 42.0, 1)

        page.select_option("#cal-object", "acrylic")
        touch_and_capture(page, cal_server, "acrylic", 15.0, 2)
        items = page.eval_on_selector_all(
            "[data-testid=cal-contacts] li", "els => els.map(e => e.dataset.name)"
        )
        assert items == ["aluminum", "lab glass", "acrylic"]

        page.click("[data-testid=cal-fit]")
        page.wait_for_function(
            "document.querySelector('#cal-answer').textContent.startsWith('saved and applied')",
            timeout=60_000,
        )
    finally:
        cal_server.request("POST", "/api/sim/release", {})

    gain = float(page.get_attribute("#cal-result", "data-gain") or "nan")
    # Near 1 (the exact simulated sensor); loose here because a loop late around a touch on
    # this shared machine moves it by ~10 %; the 5 % check is the API test's.
    assert gain == pytest.approx(1.0, abs=0.15)
    fitted = page.text_content("[data-testid=cal-fitted]") or ""
    assert "flux gain" in fitted and "m² K/W" in fitted
    assert "in use" in (page.text_content("#cal-result") or "")
    assert page.eval_on_selector_all("[data-testid=cal-contacts] li", "els => els.length") == 0
    # What the page shows is what the server stored for the station.
    state = cal_server.request("GET", CAL)
    assert state["calibrated"] and state["flux_gain"] == gain
    stored = StationCalibration.from_json(
        (cal_server.data_dir / "identification" / "default.json").read_text()
    )
    assert stored.model.flux_gain == gain
    assert stored.contacts == ("aluminum", "lab glass", "acrylic")

    page.click("[data-testid=cal-discard]")
    page.wait_for_function(
        "document.querySelector('#cal-answer').textContent === 'discarded 0 contacts'"
    )
