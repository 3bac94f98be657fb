"""The experimenter's console in headless Chromium against the real server (issue 7).

Covers: the login flow (token -> cookie, refused token, pages behind it), the live plots
following the stream, the e-stop button and key driving the real loop into its safe state, and
the server's 422 naming the refused field shown under the form.
"""

from __future__ import annotations

import urllib.error
import urllib.request
from typing import Any

import pytest

from tests.support.wait import wait_until
from tests.web.conftest import TOKEN, Server, station_ready

pytestmark = pytest.mark.browser


def test_login_sets_cookie_and_guards_console(context: Any, server: Server) -> None:
    page = context.new_page()
    # Without the cookie the console redirects to the login page.
    page.goto(f"{server.base_url}/")
    assert page.url.startswith(f"{server.base_url}/login")
    # A wrong token is refused and says so.
    page.fill("#token", "not-the-token")
    page.click("button[type=submit]")
    page.wait_for_selector("#login-error:not([hidden])")
    assert not any(c["name"] == "teletherm_login" for c in context.cookies())
    # The right one sets the HttpOnly cookie and lands on the console.
    page.fill("#token", TOKEN)
    page.click("button[type=submit]")
    page.wait_for_url(f"{server.base_url}/")
    cookie = next(c for c in context.cookies() if c["name"] == "teletherm_login")
    assert cookie["httpOnly"] and cookie["sameSite"] == "Strict"
    assert TOKEN not in cookie["value"]  # the cookie is an HMAC, not the token
    page.wait_for_selector("#stream-badge.ok")
    # Scripts cannot read it; the console's REST calls carry it anyway.
    assert "teletherm_login" not in page.evaluate("document.cookie")
    control = page.evaluate("fetch('/api/control').then(r => r.status)")
    assert control == 200


def test_rest_refuses_without_login(server: Server) -> None:
    req = urllib.request.Request(server.base_url + "/api/control")
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(req, timeout=5)
    assert err.value.code == 401


def test_live_plots_follow_the_stream(console: Any) -> None:
    page = console
    first = page.evaluate("window.teletherm.stats()")
    page.wait_for_timeout(1500)
    later = page.evaluate("window.teletherm.stats()")
    # Samples keep arriving at about the loop's rate (1 kHz; loose bound, noisy machine).
    new_samples = later["samples"] - first["samples"]
    assert new_samples > 500, later
    # The plots were redrawn and their x axis moved forward with the newest sample.
    assert later["plot"]["draws"] > first["plot"]["draws"]
    assert later["xMax"] > first["xMax"]
    # (the newest draw lags the newest sample by at most a frame or two: up to ~1 s when loaded)
    assert later["xMax"] == pytest.approx(later["lastT"], abs=2.0)
    # The view shows the selected window (20 s by default, less while the history is short).
    assert later["xMax"] - later["xMin"] <= 20.0 + 0.1
    # The uPlot canvases exist and have been drawn at a real size.
    box = page.locator("#plot-temp canvas").first.bounding_box()
    assert box is not None and box["width"] > 300 and box["height"] > 100


def test_pause_freezes_and_zoom_window(console: Any) -> None:
    page = console
    page.click("[data-testid=pause]")
    paused = page.evaluate("window.teletherm.stats()")
    assert paused["view"]["mode"] == "paused"
    page.wait_for_timeout(600)
    still = page.evaluate("window.teletherm.stats()")
    assert still["xMax"] == paused["xMax"]  # the view is frozen ...
    assert still["samples"] > paused["samples"]  # ... while the buffer keeps filling
    # Drag across the temperature plot: zoom into that range.
    over = page.locator("#plot-temp .u-over").bounding_box()
    assert over is not None
    y = over["y"] + over["height"] / 2
    page.mouse.move(over["x"] + over["width"] * 0.4, y)
    page.mouse.down()
    page.mouse.move(over["x"] + over["width"] * 0.6, y, steps=5)
    page.mouse.up()
    zoomed = page.evaluate("window.teletherm.stats()")
    assert zoomed["view"]["zoom"] is not None
    assert (zoomed["xMax"] - zoomed["xMin"]) < 0.5 * (paused["xMax"] - paused["xMin"])
    page.click("[data-testid=pause]")  # back to live
    page.wait_for_timeout(300)
    assert page.evaluate("window.teletherm.stats()")["view"]["mode"] == "live"


def _safety(server: Server) -> dict[str, Any]:
    return server.request("GET", "/api/health", auth=False)["safety"]


def test_estop_button_stops_the_drive(console: Any, server: Server, safe_reset: None) -> None:
    page = console
    assert _safety(server)["estop"] is False
    # The drives running first (coupled, the slave touching a cool metal), so that the stop
    # has currents to end: with the coupling "none" they are off already and the check below
    # could not fail.
    station_ready(server)
    server.request("PUT", "/api/control/coupling", {"coupling": "temperature-temperature"})
    server.request("POST", "/api/sim/touch", {"material": "aluminum", "object_temp_c": 25.0})
    try:
        page.wait_for_function(
            "(() => { const r = window.teletherm.ringWindow(['i_master_a', 'i_slave_a'], 20);"
            " return r.i_master_a.some((v) => Math.abs(v) > 1e-3)"
            " && r.i_slave_a.some((v) => Math.abs(v) > 1e-3); })()"
        )
        _estop_from_the_page_stops_the_drive(page, server)
    finally:
        server.request("POST", "/api/sim/release", {})
        server.request("PUT", "/api/control/coupling", {"coupling": "none"})


def _estop_from_the_page_stops_the_drive(page: Any, server: Server) -> None:
    page.click("[data-testid=estop]")
    page.wait_for_function("document.querySelector('#safety-badge').textContent.includes('E-STOP')")
    s = _safety(server)
    assert s["estop"] is True

    # The drive really is off: the streamed currents are zero after the trip. Judged on the
    # loop's own clock, not a wall-clock pause (the page's stream may lag the loop by more than
    # a fixed wait on a loaded machine, and then shows the ticks before the stop). The health
    # that says "e-stop" may be older stats patched with the stop's reply; stats newer than
    # those were sent after the reply, so after the stop's tick: every sample from their
    # `uptime_s` on (the samples' `t_s` is the same clock) comes after the stop. 50 of them.
    def uptime_s() -> float:
        return float(server.request("GET", "/api/health")["loop"]["uptime_s"])

    seen_s = uptime_s()  # the reply is in: `_safety` above said e-stop
    stopped_at_s = wait_until(
        lambda: (u := uptime_s()) > seen_s and u, what="the loop's stats after the e-stop"
    )
    after = (
        "(() => { const r = window.teletherm.ringWindow(['t_s','i_master_a','i_slave_a'], 4000);"
        f" const k = r.t_s.findIndex((t) => t >= {stopped_at_s!r});"
        " return k < 0 ? null"
        " : { i_master_a: r.i_master_a.slice(k), i_slave_a: r.i_slave_a.slice(k) };"
        " })()"
    )
    page.wait_for_function(
        f"(() => {{ const r = {after}; return r && r.i_master_a.length >= 50; }})()"
    )
    currents = page.evaluate(after)
    assert all(abs(v) < 1e-9 for v in currents["i_master_a"] + currents["i_slave_a"]), currents
    assert page.locator("#fault-banner").is_visible()
    # Reset from the page clears it.
    page.click("[data-testid=reset]")
    page.wait_for_function(
        "!document.querySelector('#safety-badge').textContent.includes('E-STOP')"
    )
    assert _safety(server)["estop"] is False


def test_estop_escape_key_from_anywhere(console: Any, server: Server, safe_reset: None) -> None:
    page = console
    page.focus("#object-temp")  # even with the focus in an input
    page.keyboard.press("Escape")
    page.wait_for_function("document.querySelector('#safety-badge').textContent.includes('E-STOP')")
    assert _safety(server)["estop"] is True


@pytest.mark.parametrize("how", ["button", "Escape"])
def test_estop_works_when_the_login_cookie_is_gone(
    console: Any, server: Server, safe_reset: None, how: str
) -> None:
    """Issue 14 item 2: the cookie expired (here: removed) while the console stayed open; the
    E-STOP button and the Esc key still stop the real loop (the server never refuses a stop)."""
    page = console
    assert _safety(server)["estop"] is False
    page.context.clear_cookies()
    assert not any(c["name"] == "teletherm_login" for c in page.context.cookies())
    if how == "button":
        page.click("[data-testid=estop]")
    else:
        page.keyboard.press("Escape")
    page.wait_for_function("document.querySelector('#safety-badge').textContent.includes('E-STOP')")
    assert _safety(server)["estop"] is True
    assert "FAILED" not in page.inner_text("body")


def test_invalid_limit_shows_the_servers_422(console: Any) -> None:
    page = console
    page.click("#limits-card summary")
    page.wait_for_selector("#limits input[name=display_max_c]")
    page.fill("#limits input[name=display_max_c]", "60")
    page.click("#limits-form button[type=submit]")
    answer = page.locator("[data-testid=limits-answer]")
    page.wait_for_function(
        "document.querySelector('[data-testid=limits-answer]').textContent.length > 0"
    )
    text = answer.text_content() or ""
    assert "422" in text and "display_max_c" in text
    assert "err" in (answer.get_attribute("class") or "")
    assert "field-error" in (page.get_attribute("#limits input[name=display_max_c]", "class") or "")
    # A neutral setpoint outside the neutral zone is refused the same way.
    page.fill("#neutral-c", "40")
    page.click("#neutral-form button[type=submit]")
    page.wait_for_function(
        "document.querySelector('[data-testid=coupling-answer]').textContent.includes('neutral_c')"
    )
