"""A station's own status page (/station): safety, loop, no link on one host, and an E-STOP that
stops the station (headless Chromium against the real server)."""

from __future__ import annotations

import urllib.parse
from typing import Any

import pytest

from tests.web.conftest import TOKEN, Server

pytestmark = pytest.mark.browser


def test_the_station_page_shows_the_station_and_stops_it(
    context: Any, server: Server, safe_reset: None
) -> None:
    page = context.new_page()
    page.goto(f"{server.base_url}/station")  # no login yet: sent to the login page
    page.wait_for_url(f"{server.base_url}/login?next=/station")
    page.goto(f"{server.base_url}/login?token={TOKEN}&next={urllib.parse.quote('/station')}")
    page.wait_for_url(f"{server.base_url}/station")
    page.wait_for_function(
        "document.querySelector('[data-testid=station-loop]').textContent.includes('Hz')"
    )
    assert "one host" in (page.text_content("[data-testid=station-role]") or "")
    assert page.is_visible("[data-testid=no-link]")
    page.click("[data-testid=estop]")
    page.wait_for_function(
        "document.querySelector('[data-testid=station-safety]').textContent === 'E-STOP'"
    )
    assert server.request("GET", "/api/health")["safety"]["estop"] is True
