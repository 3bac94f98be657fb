"""Regenerate docs/img/console.png and docs/img/subject.png from the real pages.

    .venv/bin/python -m tests.web.screenshots        (after `make web`)

Starts `teletherm serve` on the simulator (a free port, a throwaway data directory), applies
the flux-temperature coupling, lets the robot touch aluminium, runs one trial of a 2AFC session
so the subject page shows its question, and photographs both pages in headless Chromium.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from playwright.sync_api import sync_playwright

from tests.support.server import ServerProcess
from tests.web.conftest import CHROMIUM, CHROMIUM_ARGS, ROOT, TOKEN, Server
from tests.web.test_session import PROTOCOL

OUT = ROOT / "docs" / "img"


def main() -> int:
    tmp = Path(tempfile.mkdtemp(prefix="teletherm-shots-"))
    proc = ServerProcess(tmp / "data", token=TOKEN).start()
    srv = Server(proc)
    try:
        srv.request("PUT", "/api/control/coupling", {"coupling": "flux-temperature"})
        protocol = srv.request("POST", "/api/protocols", {"definition": PROTOCOL})
        subject = srv.request("POST", "/api/subjects", {"code": "S07", "consent": True})
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            ctx = browser.new_context(viewport={"width": 1440, "height": 900}, bypass_csp=True)
            page = ctx.new_page()
            page.goto(f"{srv.base_url}/login?token={TOKEN}")
            page.wait_for_selector("#stream-badge.ok")
            page.wait_for_timeout(4000)
            srv.request("POST", "/api/sim/touch", {"material": "aluminum", "object_temp_c": 23.0})
            page.wait_for_timeout(6000)
            page.click("button[data-tab=session]")
            page.select_option("#session-subject", str(subject["id"]))
            page.select_option("#session-protocol", str(protocol["id"]))
            page.fill("#session-notes", "room 21 C")
            page.click("[data-testid=create-session]")
            page.wait_for_function(
                "/^[A-Z0-9]{8}$/.test(document.querySelector('[data-testid=join-code]').textContent)"
            )
            url = page.get_attribute("[data-testid=qr]", "data-text")
            tablet = browser.new_context(viewport={"width": 1024, "height": 700})
            sub = tablet.new_page()
            sub.goto(str(url))
            sub.wait_for_selector("#wait:not([hidden])")
            srv.request("POST", "/api/sim/release", {})  # the session presents its own objects
            page.click("[data-testid=trial-start]")
            try:
                sub.wait_for_selector("#ask:not([hidden])", timeout=30_000)
            except Exception:
                print(
                    srv.request(
                        "GET", f"/api/sessions/{page.evaluate('window.teletherm.currentSession()')}"
                    )
                )
                raise
            page.wait_for_timeout(800)
            page.evaluate("window.scrollTo(0, 0)")  # the clicks above scrolled the page
            OUT.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(OUT / "console.png"))
            sub.screenshot(path=str(OUT / "subject.png"))
            browser.close()
        print(f"wrote {OUT / 'console.png'} and {OUT / 'subject.png'}")
        return 0
    finally:
        proc.stop()
        proc.kill()
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
