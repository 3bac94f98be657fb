"""The declared object temperature and the object library in the identification panel (issue 9),
in headless Chromium against the real server on the simulator.

The experimenter declares the objects' temperature from the panel ("Objects at .. °C ± .. K"),
touches through the console's own touch control (its "declare this temperature" box ticked), and
the panel must say the decision used that T0 and name the look-alikes. References: oak's and
PVC's handbook effusivities (470 and 449 W s^0.5 m^-2 K^-1, drivers/sim/materials.py) are 4.6 %
apart, inside the handbook library's 8 % spread per material, so whichever of the two is named
the other is a look-alike; the object really is at the declared temperature (the touch's
`object_temp_c`). The library section: adding the last object is refused (the server's words,
verbatim) unless its temperature was declared; added, the lab object is listed and named by the
next contact; deleting it returns to the handbook catalogue.

The server is the browser tests' shared one: the test forgets its declaration and deletes its lab
objects before it ends.
"""

from __future__ import annotations

import contextlib
import urllib.parse
from typing import Any

import pytest

from tests.web.conftest import Server

pytestmark = pytest.mark.browser

DECL = "/api/identification/object-temperature"
LIB = "/api/identification/library"
OAK_PVC = {"oak", "pvc"}


def _touch(page: Any, material: str, temp_c: float, declare: bool) -> dict[str, Any]:
    """Release, touch `material` at `temp_c` from the console, wait for the panel's decision."""
    page.click("[data-testid=release]")
    page.wait_for_function("document.querySelector('#touch-answer').textContent === 'released'")
    page.wait_for_timeout(1000)  # the previous contact's frame, if any, has gone by
    page.select_option("#material", material)
    page.fill("#object-temp", str(temp_c))
    page.set_checked("[data-testid=touch-declare]", declare)
    page.evaluate("document.querySelector('#id-body').dataset.state = 'cleared-by-test'")
    page.click("[data-testid=touch]")
    page.wait_for_function(
        "document.querySelector('#touch-answer').textContent.startsWith('touching')"
    )
    page.wait_for_function(
        "document.querySelector('#id-body').dataset.state === 'decided'", timeout=30_000
    )
    # (No look-alike line when the answer is "unknown".)
    lookalikes = page.eval_on_selector_all(
        "[data-testid=id-lookalikes]", "els => els.map(e => [e.dataset.names, e.textContent])"
    )
    names, text = lookalikes[0] if lookalikes else ("", "")
    got = {
        "best": page.get_attribute("#id-body", "data-best"),
        "t0": page.text_content("[data-testid=id-t0]") or "",
        "t0_declared": page.get_attribute("[data-testid=id-t0]", "data-declared"),
        "lookalikes": [n for n in (names or "").split(",") if n],
        "lookalikes_text": text,
        "effusivity": page.text_content("[data-testid=id-effusivity]") or "",
        "after": page.text_content("[data-testid=id-after]") or "",
    }
    # Let go at once: a finger left on a cold object cools, and the next contact's contrast
    # (the finger-object difference that drives the transient) with it.
    page.click("[data-testid=release]")
    page.wait_for_function("document.querySelector('#touch-answer').textContent === 'released'")
    return got


def _cleanup(server: Server) -> None:
    with contextlib.suppress(Exception):
        server.request("POST", "/api/sim/release", {})
    with contextlib.suppress(Exception):
        server.request("DELETE", DECL)
    with contextlib.suppress(Exception):
        while _lab(server):
            name = server.request("GET", LIB)["candidates"][0]["name"]
            server.request("DELETE", f"{LIB}/{urllib.parse.quote(name)}")


def _lab(server: Server) -> bool:
    return server.request("GET", LIB)["source"] == "lab"  # type: ignore[no-any-return]


def test_declare_touch_and_see_the_declared_t0_and_lookalikes(
    console_100hz: Any, server: Server
) -> None:
    page = console_100hz
    _cleanup(server)
    page.wait_for_selector("#material option[value=oak]", state="attached")
    try:
        # (The shared server's earlier console touches declared their temperatures.)
        page.click("[data-testid=declare-forget]")
        page.wait_for_function(
            "document.querySelector('[data-testid=declare-state]').dataset.declared === 'false'"
        )
        assert server.request("GET", DECL)["declared"] is False
        # Declared from the panel: the server holds it, the line says so.
        page.fill("#decl-temp", "12")
        page.fill("#decl-sd", "0.3")
        page.click("[data-testid=declare]")
        page.wait_for_function(
            "document.querySelector('[data-testid=declare-state]').dataset.declared === 'true'"
        )
        assert server.request("GET", DECL) == {"declared": True, "temp_c": 12.0, "sd_c": 0.3}
        assert "12.0 ± 0.30 °C" in (page.text_content("[data-testid=declare-state]") or "")

        # Out of range: the server's 422, the field outlined, the declaration unchanged.
        page.fill("#decl-temp", "95")
        page.click("[data-testid=declare]")
        page.wait_for_selector("#decl-temp.field-error")
        answer = page.text_content("[data-testid=declare-answer]") or ""
        assert answer.startswith("422 temp_c:") and "-20..80 C" in answer, answer
        assert server.request("GET", DECL)["temp_c"] == 12.0

        # A touch at the declared temperature: the decision says it used T0 = 12 +- 0.3 C.
        oak = _touch(page, "oak", 12.0, declare=True)
        assert oak["t0_declared"] == "true" and oak["t0"] == "T0 declared 12.0 ± 0.3 °C", oak
        assert oak["best"] in OAK_PVC, oak
        assert (OAK_PVC - {oak["best"]}) <= set(oak["lookalikes"]), oak
        assert oak["lookalikes_text"].startswith("cannot tell apart from: "), oak
        # the panel names the look-alike (the other of oak and pvc), not just any material
        assert all(name in oak["lookalikes_text"] for name in OAK_PVC - {oak["best"]}), oak

        # Forgotten, and the touch box unticked: the panel says T0 was unknown.
        page.click("[data-testid=declare-forget]")
        page.wait_for_function(
            "document.querySelector('[data-testid=declare-state]').dataset.declared === 'false'"
        )
        blind = _touch(page, "oak", 12.0, declare=False)
        assert blind["t0_declared"] == "false", blind
        assert blind["t0"] == "object temperature unknown: e and T0 trade off", blind
        assert server.request("GET", DECL)["declared"] is False

        # The library: handbook; the undeclared last contact cannot become a lab object.
        page.click("[data-testid=library] summary")
        page.wait_for_selector("[data-testid=lib-list] li[data-name=oak]", state="attached")
        assert page.get_attribute("#lib-box", "data-source") == "handbook"
        page.fill("#lib-name", "bench oak")
        page.select_option("#lib-group", "wood")
        page.click("[data-testid=lib-add]")
        page.wait_for_function(
            "document.querySelector('[data-testid=lib-answer]').textContent.startsWith('409')"
        )
        refused = page.text_content("[data-testid=lib-answer]") or ""
        assert "declare the object's temperature and touch it again" in refused, refused

        # Declared through the touch box (on by default), then added: listed, named next time.
        _touch(page, "oak", 12.0, declare=True)
        page.click("[data-testid=lib-add]")
        page.wait_for_selector("[data-testid=lib-list] li[data-name='bench oak']")
        assert page.get_attribute("#lib-box", "data-source") == "lab"
        assert "added bench oak" in (page.text_content("[data-testid=lib-answer]") or "")
        lab = _touch(page, "oak", 12.0, declare=True)
        assert lab["best"] == "bench oak", lab

        page.click("[data-testid=lib-list] li[data-name='bench oak'] button")
        page.wait_for_selector("[data-testid=lib-list] li[data-name=oak]", state="attached")
        assert page.get_attribute("#lib-box", "data-source") == "handbook"
        assert not _lab(server)
    finally:
        _cleanup(server)
