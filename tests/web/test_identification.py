"""The material identification panel beside the live plots (issue 9, "In the product"), in
headless Chromium against the real server on the simulator.

The experimenter touches a material through the console's own touch controls (whose dropdown
comes from GET /api/sim/materials); the server's identifier decides from the slave's contact
transient and sends one `identification` frame on /ws/telemetry; the panel must name it. The
references are the handbook groups (drivers/sim/materials.py, Incropera Table A.1/A.3): copper
is a metal, and thermal cues cannot separate metals among themselves (copper's effusivity is
only ~1.5x aluminum's), so "a metal among the top candidates" is the honest check for it; cork
(e ~ 160 vs 1 000+ for anything denser) must be named cork. The subject page's blindness to
all of it is test_session.py's job (its FORBIDDEN list includes these words).
"""

from __future__ import annotations

from typing import Any

import pytest

from drivers.sim.materials import MATERIALS
from tests.web.conftest import Server

pytestmark = pytest.mark.browser

METALS = {name for name, m in MATERIALS.items() if m.group == "metal"}


def _touch_and_read(page: Any, material: str, temp_c: float) -> dict[str, Any]:
    """Release, touch `material` at `temp_c` from the console, wait for the panel's decision."""
    page.click("[data-testid=release]")
    page.wait_for_function("document.querySelector('#touch-answer').textContent === 'released'")
    page.wait_for_timeout(500)  # the previous contact's frame, if any, has gone by
    page.select_option("#material", material)
    page.fill("#object-temp", str(temp_c))
    page.evaluate("document.querySelector('#id-body').dataset.state = 'cleared-by-test'")
    page.click("[data-testid=touch]")
    page.wait_for_function(
        "document.querySelector('#touch-answer').textContent.startsWith('touching')"
    )
    page.wait_for_function(
        "document.querySelector('#id-body').dataset.state === 'decided'", timeout=30_000
    )
    bars = page.eval_on_selector_all(
        "[data-testid=id-candidates] li",
        "els => els.map(e => ({name: e.dataset.name, p: Number(e.dataset.probability)}))",
    )
    return {
        "best": page.get_attribute("#id-body", "data-best"),
        "bars": bars,
        "effusivity": page.text_content("[data-testid=id-effusivity]") or "",
        "after": page.text_content("[data-testid=id-after]") or "",
        "headline": page.text_content("[data-testid=id-best]") or "",
    }


def test_dropdown_lists_the_servers_catalogue(console_100hz: Any) -> None:
    page = console_100hz
    page.wait_for_selector("#material option[value=cork]", state="attached")
    names = page.eval_on_selector_all("#material option", "els => els.map(e => e.value)")
    assert names == list(MATERIALS)
    groups = page.eval_on_selector_all("#material optgroup", "els => els.map(e => e.label)")
    assert "metal" in groups


def test_panel_names_the_touched_material(console_100hz: Any, server: Server) -> None:
    page = console_100hz
    page.wait_for_selector("#material option[value=cork]", state="attached")
    assert "waiting" in (page.text_content("[data-testid=identification]") or "")
    try:
        copper = _touch_and_read(page, "copper", 23.0)
        top3 = [b["name"] for b in copper["bars"][:3]]
        assert METALS & set(top3), copper
        assert copper["best"] in METALS, copper
        # Bars are probabilities, best first, shown as percentages.
        ps = [b["p"] for b in copper["bars"]]
        # (each rounded to 4 decimals by the server: the sum may exceed 1 by 6 x 5e-5)
        assert ps == sorted(ps, reverse=True) and 0 < sum(ps) <= 1.0 + 1e-3, ps
        assert "%" in copper["headline"]
        assert copper["effusivity"].startswith("e = ") and "±" in copper["effusivity"], copper
        assert "s after contact" in copper["after"], copper

        # At 18 C, a step of >10 K from the robot finger near the neutral zone: a small step
        # (cork at 30 C) leaves the foams' tiny flux in the sensor noise, and cork and
        # polystyrene foam (both e < 200) then trade places (docs/identification.md).
        cork = _touch_and_read(page, "cork", 18.0)
        assert cork["best"] == "cork", cork
        assert cork["bars"][0]["name"] == "cork", cork
        # cork's tabulated effusivity is ~160 (Incropera Table A.3); the estimate shown is of
        # that order, far below any polymer's or stone's.
        shown = float(cork["effusivity"].split()[2])
        assert 60 < shown < 400, cork
        # The decision is within the 1 s of contact.
        assert float(cork["after"].split()[1]) <= 1.0, cork
        # The worker's figures (health's `identification`) are on the panel: two answers timed.
        page.wait_for_function(
            "(document.querySelector('[data-testid=id-worker]').textContent || '')"
            ".includes('answer after p50')",
            timeout=30_000,
        )
        worker = page.text_content("[data-testid=id-worker]") or ""
        assert "dropped 0" in worker and "abandoned 0" in worker, worker
        health = server.request("GET", "/api/health")
        assert health["identification"]["latency_s"]["n"] >= 2, health["identification"]
    finally:
        server.request("POST", "/api/sim/release", {})
