"""The master's console shows the link: headless Chromium on the master of a real pair."""

from __future__ import annotations

import urllib.parse
from collections.abc import Iterator
from typing import Any

import pytest

from tests.remote.stations import Pair
from tests.support.server import TOKEN
from tests.web.conftest import CHROMIUM, CHROMIUM_ARGS


@pytest.fixture(scope="module")
def page(pair: Pair) -> Iterator[Any]:
    if not CHROMIUM.exists():
        pytest.skip("Debian chromium is not installed (`apt-get install chromium`)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            ctx = browser.new_context(viewport={"width": 1440, "height": 900}, bypass_csp=True)
            ctx.set_default_timeout(60_000)
            pg = ctx.new_page()
            base = pair.master.base
            pg.goto(f"{base}/login?token={TOKEN}&next={urllib.parse.quote('/')}")
            pg.wait_for_url(f"{base}/")
            yield pg
        finally:
            browser.close()


@pytest.mark.browser
def test_the_master_console_shows_delay_jitter_loss_offset_and_the_slaves_state(
    page: Any, pair: Pair
) -> None:
    page.wait_for_function(
        "(() => { const b = document.querySelector('#remote-badge');"
        " return b && !b.hidden && b.textContent.includes('delay'); })()"
    )
    badge = page.locator("#remote-badge").text_content()
    assert badge.startswith("slave ") and "jitter" in badge and "loss" in badge, badge
    table = page.locator("#remote-health").text_content()
    for label in ("clock offset", "RTT min", "slave safety", "watchdog", "last loss"):
        assert label in table, table


@pytest.mark.browser
def test_the_slave_has_a_status_page_of_its_own(page: Any, pair: Pair) -> None:
    """The slave's /station page: its role, safety, loop and the link to the master (issue 17
    item 5); a login on the slave's own token, in its own browser context."""
    # bypass_csp: playwright's polling wait_for_function evaluates strings (as the module's page)
    ctx = page.context.browser.new_context(viewport={"width": 1024, "height": 768}, bypass_csp=True)
    try:
        pg = ctx.new_page()
        base = pair.slave.base
        pg.goto(f"{base}/login?token={TOKEN}&next={urllib.parse.quote('/station')}")
        pg.wait_for_url(f"{base}/station")
        pg.wait_for_function(
            "(() => { const b = document.querySelector('#remote-badge');"
            " return b && !b.hidden && b.textContent.includes('master'); })()",
            timeout=60_000,
        )
        assert "slave" in (pg.text_content("[data-testid=station-role]") or "")
        assert pg.text_content("[data-testid=station-safety]") in ("OK", "E-STOP", "TRIPPED")
        assert "Hz" in (pg.text_content("[data-testid=station-loop]") or "")
        assert "master safety" in (pg.text_content("#remote-health") or "")
        assert pg.is_hidden("[data-testid=no-link]")
    finally:
        ctx.close()
