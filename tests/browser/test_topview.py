"""The light 2D top view (SPEC §6, #24): a canvas, no WebGL, the default where WebGL is
drawn in software (as in this headless Chromium). It draws the arms, the beam, the
arrows, the trail and a training attempt's targets. The pad loop stays first: with
the view on, the deadman held never reads as released. A 3D view that makes the
page's frames late gives way to it by itself."""

from __future__ import annotations

import time

import pytest

from tests.browser.conftest import FAKE_PAD, VIEW_2D, VIEW_ON, Console, reset_home
from tests.conftest import SCREENSHOTS as DOCS

# the canvas's non-background pixels of one colour (±tol), counted in the page
COUNT = """([r, g, b, tol]) => {
  const cv = document.getElementById('top-view');
  const d = cv.getContext('2d').getImageData(0, 0, cv.width, cv.height).data;
  let n = 0;
  for (let i = 0; i < d.length; i += 4)
    if (d[i + 3] > 200 && Math.abs(d[i] - r) <= tol && Math.abs(d[i + 1] - g) <= tol
        && Math.abs(d[i + 2] - b) <= tol) n++;
  return n;
}"""
SINGULAR = (220, 38, 38, 30)  # an arm at its singularity (the stretched home)
UPPER = (37, 99, 235, 60)  # the upper arm's blue, away from it
ORANGE = (234, 88, 12, 12)  # a target to reach now


def _page(browser, server, *scripts: str) -> Console:
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    page = ctx.new_page()
    page.add_init_script(FAKE_PAD)
    for s in scripts:
        page.add_init_script(s)
    return Console(page, server).open()


@pytest.mark.wallclock("a real browser driven in real time; its frame rate is measured over 2 s")
def test_the_2d_view_is_the_default_without_a_gpu_and_draws_the_robot(browser, server):
    reset_home(server)
    c = _page(browser, server)  # nothing stored: the page picks
    try:
        _default_2d(c)
    finally:
        c.page.context.close()


def _default_2d(c: Console) -> None:
    page = c.page
    assert page.input_value("#view-kind") == "2d"
    assert page.locator("#view").get_attribute("src") == "about:blank"  # no WebGL scene
    assert page.locator("#top-view").is_visible()
    page.wait_for_function("window.trep.topView.frames > 10", timeout=10_000)
    # the upper arm is drawn: stretched at home, so tinted red (its singularity)
    assert page.evaluate(COUNT, list(SINGULAR)) > 50
    before = page.evaluate("window.trep.topView.trail.u.length")
    c.pad((0.6, -0.5, 0.0, 0.0), [4])
    c.wait_state(lambda s: abs(s["dq_cmd_u1"]) > 0.05, timeout=5.0)
    time.sleep(1.0)
    c.pad((0.0, 0.0, 0.0, 0.0), [])
    assert page.evaluate(COUNT, list(UPPER)) > 50  # off the singularity: its own colour
    # the tip moved on the canvas: its trail holds more, distinct points
    pts = page.evaluate("window.trep.topView.trail.u.slice(-20)")
    assert len(pts) >= before and len({(round(x, 4), round(y, 4)) for x, y in pts}) > 5
    DOCS.mkdir(parents=True, exist_ok=True)
    page.locator(".view-wrap").screenshot(path=str(DOCS / "topview-2d.png"))
    fps = page.evaluate("""() => new Promise((ok) => { const f0 = window.trep.topView.frames;
        setTimeout(() => ok((window.trep.topView.frames - f0) / 2), 2000); })""")
    assert 10 <= fps <= 31, fps  # capped at 30 frames/s, and drawn
    page.select_option("#view-kind", "3d")  # the operator's choice, kept
    assert page.locator("#view").get_attribute("src").endswith("/viser/")
    assert not page.locator("#top-view").is_visible()
    assert page.evaluate("localStorage.getItem('trep.viewkind')") == "3d"
    assert not c.errors(), c.errors()


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
def test_with_the_2d_view_on_a_held_deadman_never_reads_released(browser, server):
    reset_home(server)
    c = _page(browser, server, VIEW_2D)
    try:
        c.pad((0.0, 0.0, 0.0, 0.0), [])
        time.sleep(0.3)
        c.pad((0.3, -0.3, 0.0, 0.0), [4])
        c.wait_state(lambda s: s["deadman"] == 1, timeout=5.0)
        released = 0
        t_end = time.monotonic() + 4.0
        while time.monotonic() < t_end:
            released += c.state()["deadman"] == 0
            time.sleep(0.05)
        c.pad((0.0, 0.0, 0.0, 0.0), [])
        assert released == 0
        gap = c.page.evaluate("window.trep.frameGap")
        # the page's own loop kept its frames: no gap long enough to make the input
        # stale (staleness_ms, 100 ms); a loaded run of the suite measured 52 ms here
        assert gap < 100, gap
    finally:
        c.page.context.close()


def test_a_training_attempts_targets_are_drawn_in_the_2d_view(browser, server):
    reset_home(server)
    c = _page(browser, server, VIEW_2D)
    page = c.page
    try:
        assert page.evaluate(COUNT, list(ORANGE)) == 0
        server.send("POST", "/api/training/attempts", {"task": "reach-basics", "operator": "Vi"})
        try:
            page.wait_for_function(f"({COUNT})({list(ORANGE)}) > 30", timeout=10_000)
        finally:
            server.send("DELETE", "/api/training/attempts/current")
        page.wait_for_function(f"({COUNT})({list(ORANGE)}) == 0", timeout=10_000)
    finally:
        page.context.close()


@pytest.mark.wallclock("the page's frame gaps and input lateness, timed in wall-clock milliseconds")
def test_a_3d_view_that_makes_the_page_late_gives_way_to_the_2d_view(browser, server):
    # the page's main thread taken for 120 ms every 400 ms, as a software-drawn 3D view on
    # a loaded machine takes it (and free between, so the test can still reach it)
    slow = ("if (window === window.top) setInterval(() => { const e = performance.now() + 120; "
            "while (performance.now() < e); }, 400);")  # fmt: skip
    reset_home(server)
    c = _page(browser, server, VIEW_ON, slow)
    page = c.page
    try:
        assert page.input_value("#view-kind") == "3d"
        time.sleep(3.0)  # slow, but not driving: the operator's view is left alone
        assert page.input_value("#view-kind") == "3d"
        c.pad((0.0, 0.0, 0.0, 0.0), [])
        time.sleep(0.3)
        c.pad((0.0, 0.0, 0.0, 0.0), [4])  # driving (the deadman held), the frames late
        page.wait_for_function("document.getElementById('view-kind').value === '2d'",
                               timeout=15_000)  # fmt: skip
        assert "slowed the pad input" in page.inner_text("#view-note")
        assert page.locator("#view").get_attribute("src") == "about:blank"
    finally:
        c.pad((0.0, 0.0, 0.0, 0.0), [])
        page.context.close()


@pytest.mark.wallclock("the page's frames stopped for seconds, timed in wall-clock milliseconds")
def test_a_3d_view_whose_frames_stop_gives_way_to_the_2d_view(browser, server):
    """The compositor held a software-drawn page's frames back altogether for seconds
    (#24: measured 6 frames in a 10 s drive): no frame comes to say it lags, so the
    input's own timer sees it, and the view goes 2D."""
    reset_home(server)
    c = _page(browser, server, VIEW_ON)
    page = c.page
    try:
        assert page.input_value("#view-kind") == "3d"
        c.pad((0.0, 0.0, 0.0, 0.0), [])
        time.sleep(0.3)
        c.pad((0.0, 0.0, 0.0, 0.0), [4])  # driving (the deadman held)
        time.sleep(0.5)
        page.evaluate("window.requestAnimationFrame = () => 0")  # no more frames; timers run
        page.wait_for_function("document.getElementById('view-kind').value === '2d'",
                               timeout=10_000)  # fmt: skip
        assert "drew no frame for" in page.inner_text("#view-note")
        assert c.state()["status"]["stale"] == 0  # and the input flowed meanwhile
    finally:
        c.pad((0.0, 0.0, 0.0, 0.0), [])
        page.context.close()
