"""`trep serve --model redundant` in a real headless Chromium with a fake pad (SPEC §2.6,
§4.5): drive the 3-link arm, see which singularity is near, switch its presets."""

from __future__ import annotations

import time

import pytest

from server.control.modes import PRESETS_3
from tests.browser.conftest import FAKE_PAD, VIEW_OFF, Console
from tests.serve_util import ServerProcess

DEADMAN = 4
PUSH = (0.8, 0.0, 0.0, 0.0)  # left stick right: the upper tip along +x
PULL = (0.0, 0.8, 0.0, 0.0)  # left stick down: the upper tip toward the base


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = ServerProcess(tmp_path_factory.mktemp("serve3") / "serve.log", 600.0,
                        "--model", "redundant")  # fmt: skip
    srv.wait_healthy()
    yield srv
    srv.stop()


@pytest.fixture
def console(browser, server):
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    page = ctx.new_page()
    page.add_init_script(FAKE_PAD)
    page.add_init_script(VIEW_OFF)
    yield Console(page, server).open()
    ctx.close()


def _chip(c: Console) -> str:
    return c.page.locator("#sing").inner_text()


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
def test_the_3_link_arm_is_driven_from_the_pad_and_the_console_says_which_singularity(console):
    c = console
    c.page.wait_for_function("document.getElementById('sing').textContent.length > 0")
    assert _chip(c) == "kinematic singularity near"  # home: stretched
    assert c.page.locator("#sing").is_visible()
    assert c.page.locator(".jbar").count() == 5  # u1 u2 u3 l1 l2
    offered = c.page.eval_on_selector_all(
        '[data-key="upper.ik"] option:not(.hidden)', "els => els.map(e => e.textContent)"
    )
    assert offered == ["sc-e", "pinv"]
    c.pad((0, 0, 0, 0), [])  # the deadman let go once: armed
    time.sleep(0.2)
    c.pad(PUSH, [DEADMAN])  # along the range of the stretched J: SC-e stalls, and says so
    c.wait_state(lambda s: s["stall_u"] == 1, timeout=3.0)
    c.page.wait_for_function("document.getElementById('alerts').textContent.includes('stalled')")
    c.pad(PULL, [DEADMAN])  # out of the singularity by the self-motion
    c.page.wait_for_function(
        "document.getElementById('sing').textContent === 'no singularity near'", timeout=8000
    )
    s0 = c.state()
    c.pad(PUSH, [DEADMAN])
    s, _ = c.wait_state(lambda s: s["ee_u_x"] > s0["ee_u_x"] + 0.02, timeout=8.0)
    assert abs(s["q_u3"]) > 0.01  # the third joint takes its share
    c.pad(PUSH, [])
    c.wait_state(lambda s: s["dq_cmd_u1"] == s["dq_cmd_u2"] == s["dq_cmd_u3"] == 0.0, timeout=2.0)
    peak = c.server.get("/api/state")["x_b"]
    assert abs(peak) < 3e-4  # one arm, tip and no reaction: the base barely moves
    c.shot("redundant-driven")
    assert c.errors() == [], c.errors()


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
def test_the_redundant_presets_are_offered_and_switched(console, server):
    c = console
    options = c.page.eval_on_selector_all("#preset option", "els => els.map(e => e.value)")
    assert options == [*PRESETS_3, ""]  # the model's own, then (custom)
    c.page.select_option("#preset", "redundant-vs")
    t0 = time.monotonic()
    while server.get("/api/modes")["preset"] != "redundant-vs":
        assert time.monotonic() - t0 < 3.0, "preset not applied"
        time.sleep(0.05)
    c.page.wait_for_function(
        "document.getElementById('preset-help').textContent.includes('self-motion')"
    )
    c.page.select_option('[data-key="upper.ik"]', "pinv")
    t0 = time.monotonic()
    while server.get("/api/modes")["config"]["upper"]["ik"] != "pinv":
        assert time.monotonic() - t0 < 3.0, "ik not applied"
        time.sleep(0.05)
    # b is the 3-link arm's own (det J_e in kg m³): the panel sets `redundant.b_mode`
    c.page.select_option('[data-key="redundant.b_mode"]', "constant")
    t0 = time.monotonic()
    while server.get("/api/modes")["config"]["redundant"]["b_mode"] != "constant":
        assert time.monotonic() - t0 < 3.0, "b mode not applied"
        time.sleep(0.05)
    c.page.select_option('[data-key="redundant.b_mode"]', "tracking")
    c.page.select_option("#preset", "redundant-reactionless")
    c.page.wait_for_function("document.getElementById('modes-error').textContent === ''")
    assert c.errors() == [], c.errors()
