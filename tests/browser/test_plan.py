"""Preview, then commit, in Chromium (SPEC §12): the panel previews what the stick
drives (the planned path drawn in the 2D view, what it meets listed, the same plan
under another preset), commits it up the link and follows it to done."""

from __future__ import annotations

import time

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
    assert c.errors() == []
