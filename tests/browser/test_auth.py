"""A console started with a token, in Chromium: log in, drive, download without the
token in any URL, see the relayed 3D view, log out (SPEC §10)."""

from __future__ import annotations

import json
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from tests.browser.conftest import CANVAS_MS, FAKE_PAD, VIEW_OFF, Console, moving
from tests.conftest import report
from tests.serve_util import ServerProcess

TOKEN = "browser-test-operator-token"
DEADMAN = 4


@pytest.fixture(scope="module")
def guarded(tmp_path_factory):
    srv = ServerProcess(tmp_path_factory.mktemp("serve-auth") / "serve.log", 600, "--token", TOKEN)
    srv.wait_healthy()
    yield srv
    srv.stop()


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
def test_log_in_drive_view_download_and_log_out(browser, guarded):
    # Without the token nothing is served, not even the page's script.
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(guarded.url + "/static/js/main.js", timeout=5)
    assert err.value.code == 401

    ctx = browser.new_context(viewport={"width": 1400, "height": 900}, accept_downloads=True)
    page = ctx.new_page()
    page.add_init_script(FAKE_PAD)
    # The view off (see below): software WebGL (no GPU here) in a same-origin frame
    # shares the page's main thread, and on a slow host it starved the page's telemetry
    # and pad loop for over 30 s.
    page.add_init_script(VIEW_OFF)
    urls: list[str] = []
    page.on("request", lambda r: urls.append(r.url))
    c = Console(page, guarded)
    page.goto(guarded.url + "/")
    assert page.url.endswith("/login")
    page.fill("#token", "not-the-token")
    page.click("button[type=submit]")
    assert "Wrong token" in page.locator("#msg").inner_text()
    page.fill("#token", TOKEN)
    page.click("button[type=submit]")
    page.wait_for_selector("#conn.ok", timeout=20_000)
    page.wait_for_function("window.trep && window.trep.last && window.trep.last.state")
    assert page.locator("#logout").is_visible()

    # The page drives with the cookie alone.
    c.let_go()
    c.pad((0.0, 0.8, 0.0, 0.0), [DEADMAN])
    c.wait_state(moving, timeout=5.0)
    c.pad((0, 0, 0, 0), [])

    # Download the live recording through the link the operator clicks.
    with page.expect_download() as dl:
        page.locator("#rec-list a[href$='.csv']", has_text="CSV").first.click()
    csv = Path(dl.value.path()).read_text()
    assert csv.startswith("t,x_b,dx_b")

    # The 3D view comes through the console's port (viser stays on loopback)...
    page.select_option("#view-kind", "3d")
    page.check("#view-on")
    assert page.locator("#view").get_attribute("src") == "/viser/"
    page.uncheck("#view-on")  # the operator can switch it off again
    assert page.locator("#view").get_attribute("src") == "about:blank"
    # ...and loads there with the cookie alone: its page, its scripts, its scene's socket.
    # (In a tab of its own: in the console's frame it is same-origin under a token, and
    # its software WebGL, no GPU here, held the console page's clicks for 30 s and more
    # on a loaded host.  The view's drawing is test_console's.)
    view = ctx.new_page()
    view.on("request", lambda r: urls.append(r.url))
    view.goto(guarded.url + "/viser/")
    view.locator("canvas").first.wait_for(state="attached", timeout=CANVAS_MS)
    t_end = time.monotonic() + 30.0
    while '"WebSocket /viser" [accepted]' not in guarded.log_path.read_text():
        assert time.monotonic() < t_end, "the view's socket was not relayed"
        time.sleep(0.2)
    view.close()

    page.click("#logout button")
    page.wait_for_url("**/login")
    ctx.close()

    cookies_leak = [u for u in urls if TOKEN in u]
    log = guarded.log_path.read_text()
    report(
        "browser-auth",
        {
            "requests": len(urls),
            "urls_with_token": len(cookies_leak),
            "log_has_token": TOKEN in log,
        },
    )
    assert cookies_leak == []
    assert TOKEN not in log  # not in the access log, nor anywhere else
    assert "operator logged in" in log and "wrong operator token" in log
    # After logging out the cookie is gone: the API says so.
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(guarded.url + "/api/health", timeout=5)
    assert err.value.code == 401
    assert json.loads(err.value.read())["detail"].startswith("operator token required")
