"""Preview, then commit, in Chromium (SPEC §12): the panel previews what the stick
drives (the planned path drawn in the 2D view, what it meets listed, the same plan
under another preset), commits it up the link and follows it to done."""

from __future__ import annotations

import contextlib
import time
import urllib.error

import pytest

from tests.browser.conftest import linked_page
from tests.conftest import SCREENSHOTS

pytestmark = pytest.mark.usefixtures("no_link_left")


@pytest.mark.wallclock("a plan driven and run through a 1 s round trip in real time")
def test_the_plan_panel_previews_compares_commits_and_follows_a_plan(browser, server):
    c = linked_page(browser, server, 0.5, 0.5)
    page = c.page
    try:
        page.click("#link summary")
        assert page.get_attribute("#plan-tol", "min") == "0.1"  # the server's bounds
        assert page.locator("#plan-commit").is_disabled()  # no plan yet
        c.pad((0.0, 0.0, 0.0, 0.0), [])
        time.sleep(1.2)  # the ground sees the robot at rest (a round trip)
        page.click("#plan-preview")
        page.wait_for_function("document.getElementById('plan-state').dataset.state === 'preview'")
        c.pad((0.5, -0.5, 0.0, 0.0), [4])
        time.sleep(1.5)
        assert abs(c.state()["dq_cmd_u1"]) < 1e-9  # the stick moves nothing onboard
        # (#35 item 7) the phantom is the plan now: its figure is not a foretelling's
        page.wait_for_function("document.getElementById('link-phantom').textContent"
                               ".includes('the plan you preview')", timeout=10_000)  # fmt: skip
        assert "foretold" not in page.inner_text("#link-phantom")
        c.pad((0.0, 0.0, 0.0, 0.0), [])
        page.wait_for_function("(window.trep.topView.planFrames || 0) > 5", timeout=10_000)
        page.wait_for_function(
            "document.getElementById('plan-summary').textContent.includes('frames')",
            timeout=10_000,
        )
        assert page.locator("#plan-events li").count() > 0  # what the plan meets
        page.select_option("#plan-preset", "dls")
        page.wait_for_function(
            "document.getElementById('plan-summary').textContent.includes('under dls')",
            timeout=10_000,
        )
        # side by side: a row per preset of the model, the quietest base marked; a
        # row clicked draws the plan under its preset
        page.click("#plan-compare")
        page.wait_for_selector("#plan-table tbody tr", timeout=20_000)
        rows = page.locator("#plan-table tbody tr")
        assert rows.count() == 9, page.inner_text("#plan-table")  # (the 2-link presets)
        quiet = page.locator("#plan-table tr.quietest")
        assert quiet.count() >= 1 and "(quietest)" in quiet.first.inner_text()
        # J⁻¹ stalls at the stretched home: marked, and never the quietest
        jinv = page.inner_text("#plan-table tr[data-preset='jinv']")
        assert "did not follow" in jinv and "quietest" not in jinv, jinv
        page.locator("#plan-table tr[data-preset='vs-upper']").click()
        page.wait_for_function(
            "document.getElementById('plan-summary').textContent.includes('under vs-upper')",
            timeout=10_000,
        )
        assert page.input_value("#plan-preset") == "vs-upper"
        assert "chosen" in page.get_attribute("#plan-table tr[data-preset='vs-upper']", "class")
        page.select_option("#plan-preset", "")
        page.screenshot(path=str(SCREENSHOTS / "plan.png"))
        page.click("#plan-commit")
        page.wait_for_function(
            "document.getElementById('plan-state').dataset.state === 'done'", timeout=20_000
        )
        assert "followed the plan" in page.inner_text("#plan-state")
        assert page.locator("#plan-commit").is_disabled()  # nothing left to commit
        assert page.locator("#plan-cancel").is_disabled()
    finally:
        page.context.close()
        with contextlib.suppress(urllib.error.HTTPError):  # (a rerun starts with no plan)
            server.send("POST", "/api/plan", {"action": "cancel"})
    assert c.errors() == []


@pytest.fixture(scope="module")
def narrow_server(tmp_path_factory):
    """A console whose band counts as wide past 1 µm: under a suppressing preset (the
    gauge's noise moves the arm) every plan has an uncertain stretch."""
    from tests.serve_util import ServerProcess

    srv = ServerProcess(tmp_path_factory.mktemp("narrow") / "serve.log", 600.0,
                        "--band-wide-mm", "0.001", "--preset", "vs-lower")  # fmt: skip
    srv.wait_healthy()
    yield srv
    srv.stop()


@pytest.mark.wallclock("a plan driven through a 1 s round trip in real time")
def test_a_plan_through_an_uncertain_stretch_is_marked_and_its_commit_asks_again(
    browser, narrow_server
):
    """SPEC §12: where the phantom's band is wide the preview marks the stretch (listed
    with its width, drawn on the path) and a commit through it asks once more: no,
    and nothing is sent; yes, and it runs."""
    server = narrow_server
    c = linked_page(browser, server, 0.5, 0.5)
    page = c.page
    asked: list[str] = []
    answer = {"accept": False}

    def on_dialog(d):
        asked.append(d.message)
        d.accept() if answer["accept"] else d.dismiss()

    page.on("dialog", on_dialog)
    try:
        page.click("#link summary")
        c.pad((0.0, 0.0, 0.0, 0.0), [])
        time.sleep(1.2)
        page.click("#plan-preview")
        page.wait_for_function("document.getElementById('plan-state').dataset.state === 'preview'")
        c.pad((0.6, -0.5, 0.0, 0.0), [4])
        time.sleep(1.5)
        c.pad((0.0, 0.0, 0.0, 0.0), [])
        page.wait_for_function(
            "[...document.querySelectorAll('#plan-events li.uncertain')].length > 0",
            timeout=15_000,
        )
        text = page.inner_text("#plan-events li.uncertain")
        assert "uncertain (the phantom's band ±" in text, text
        page.wait_for_function("(window.trep.topView.wideMarks || 0) > 0", timeout=10_000)
        # and the live phantom's band past the threshold: an alert says why, in a line
        page.locator("#alerts .alert", has_text="the phantom is uncertain here").wait_for(
            timeout=10_000
        )
        assert "the base's suppression feeds the gauge's noise" in page.inner_text("#alerts")
        page.click("#plan-commit")
        # (the question comes after the plan is fetched once more; Playwright hands a
        # dialog to its handler only inside one of its own calls)
        page.wait_for_timeout(1000)
        assert len(asked) == 1 and "uncertain" in asked[0], asked
        assert page.get_attribute("#plan-state", "data-state") == "preview"  # not sent
        answer["accept"] = True
        page.click("#plan-commit")
        page.wait_for_function(
            "['sent', 'running', 'done']"
            ".includes(document.getElementById('plan-state').dataset.state)",
            timeout=10_000,
        )
        assert len(asked) == 2
        page.wait_for_function(
            "document.getElementById('plan-state').dataset.state === 'done'", timeout=20_000
        )
    finally:
        page.context.close()
    assert c.errors() == []
