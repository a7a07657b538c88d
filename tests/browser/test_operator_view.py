"""The operator's console in real Chromium at three sizes (issue: a console an operator
would choose): the 3D view is the operator's (viser's panel and keys out), the plots
fill their cards, clear, freeze and mark the strip, the event log tells what the
recording holds, and the layout reads at 1280x800 to 1920x1080 with WCAG AA
contrast, E-STOP first in the tab order and labelled buttons.  Screenshots of the
three sizes go to test-artifacts/screenshots/ (`make screenshots`: docs/screenshots/)."""

from __future__ import annotations

import json
import math
import time

import pytest

from tests.browser.conftest import (
    CANVAS_MS,
    FAKE_PAD,
    STALL_PROBE,
    STALL_PROBE_END,
    VIEW_OFF,
    VIEW_ON,
    Console,
    moving,
    reset_home,
)
from tests.conftest import report

PULL = (0.0, 0.8, 0.0, 0.0)
DEADMAN, ESTOP = 4, 1
WALL = "a real browser on a shared VM: a 100 ms stall makes input stale"
from tests.conftest import SCREENSHOTS as DOCS  # noqa: E402

SIZES = [(1280, 800), (1600, 1000), (1920, 1080)]

CONTRAST = """() => {
  const lum = (c) => { const v = c.match(/[\\d.]+/g).slice(0, 3).map(Number).map((x) => {
      x /= 255; return x <= 0.03928 ? x / 12.92 : ((x + 0.055) / 1.055) ** 2.4; });
    return 0.2126 * v[0] + 0.7152 * v[1] + 0.0722 * v[2]; };
  const bg = (el) => { for (let e = el; e; e = e.parentElement) {
      const c = getComputedStyle(e).backgroundColor;
      if (c && !c.startsWith('rgba(0, 0, 0, 0)') && c !== 'transparent') return c; }
    return 'rgb(255, 255, 255)'; };
  const out = [];
  const sel = '.alert, #arming b, #arming span, .chip, button, figcaption, .event-log li, .small';
  for (const el of document.querySelectorAll(sel)) {
    if (!el.offsetParent || !el.textContent.trim()) continue;
    const a = lum(getComputedStyle(el).color), b = lum(bg(el));
    const ratio = (Math.max(a, b) + 0.05) / (Math.min(a, b) + 0.05);
    out.push([el.className || el.tagName, el.textContent.trim().slice(0, 30), ratio]);
  }
  return out;
}"""


def _a_core_free(within_s: float) -> None:
    """Back once the machine has had about a core free for half a second (or when
    `within_s` has passed)."""
    import psutil

    t_end = time.monotonic() + within_s
    while time.monotonic() < t_end and psutil.cpu_percent(interval=0.5) > 55.0:
        pass


def _page(browser, server, w: int, h: int, view: bool) -> Console:
    ctx = browser.new_context(viewport={"width": w, "height": h})
    page = ctx.new_page()
    page.add_init_script(FAKE_PAD)
    page.add_init_script(VIEW_ON if view else VIEW_OFF)
    return Console(page, server).open()


@pytest.mark.wallclock(WALL)
def test_the_3d_view_is_the_operators_and_keys_in_it_drive_the_arm(browser, server):
    reset_home(server)
    # (the smallest supported size: the 3D view drawn in software at 1600x1000 wedged
    # Chromium's frames in this test twice in one run, each ended by the watchdog)
    c = _page(browser, server, 1280, 800, view=True)
    try:
        frame = c.page.frame_locator("#view")
        frame.locator("canvas").first.wait_for(timeout=CANVAS_MS)
        time.sleep(1.0)
        inner = c.page.frames[1]
        hidden = inner.evaluate("""() => Array.from(document.querySelectorAll(
            '[data-dock-region], [data-floating-window], [data-dock-leaf]'))
            .filter((e) => e.offsetParent !== null).length""")
        assert hidden == 0  # viser's panel, scene tree, URL field: none shown
        widths = inner.evaluate("[document.querySelector('canvas').clientWidth, innerWidth]")
        assert widths[0] >= 0.95 * widths[1]  # the scene fills the frame
        assert c.page.evaluate("document.getElementById('view').tabIndex") == -1
        # keys pressed in the view go to the console, not to viser's camera
        c.page.evaluate("window.__unplug()")
        c.page.locator("#view").click(position={"x": 300, "y": 200})
        c.page.keyboard.down("Space")
        c.page.keyboard.down("s")
        s, _ = c.wait_state(moving, timeout=3.0)
        assert s["cmd_u_y"] < 0
        c.page.keyboard.up("s")
        c.page.keyboard.up("Space")
        # the millimetre readout beside the magnification is x_b now
        c.page.wait_for_function("document.getElementById('xb-mm').textContent !== '–'")
        # (read in one go in the page, against the message the readouts show: the base
        # still rings after the drive, and they are written at most 20 times a second)
        shown, x_b = c.page.evaluate(
            "[Number(document.getElementById('xb-mm').textContent), trep.shown.state.x_b]"
        )
        assert abs(shown - x_b * 1e3) <= 0.0005 + 1e-9
    finally:
        c.page.context.close()
    reset_home(server)


@pytest.mark.wallclock(WALL)
def test_a_10_s_drive_with_the_3d_view_on_never_starves_the_input_nor_disarms(browser, server):
    """#24: the 3D view drawn in software (no GPU here) at 1600x1000, and the pad
    driven for 10 s with the deadman held: the loop never finds the input stale and
    the page never falls to "RELEASE ONCE TO ARM".  The page may give the view up for
    the 2D one when its frames lag (it says so): the input comes first.  (The machine is
    the issue's 2-core one, not that one with the suite's other worker at full load
    beside it: the drive waits, up to 60 s, for a moment with a core free.)"""
    reset_home(server)
    _a_core_free(60.0)
    c = _page(browser, server, 1600, 1000, view=True)
    try:
        c.page.frame_locator("#view").locator("canvas").first.wait_for(timeout=CANVAS_MS)
        # let go, seen by the loop (it arms), then held, seen by the page: the probe
        # starts from READY (on a loaded machine telemetry can take a while to say so)
        c.pad((0, 0, 0, 0), [])
        c.page.wait_for_function("trep.last.status.armed === 1", timeout=15_000)
        c.pad((0, 0, 0, 0), [DEADMAN])
        c.page.wait_for_function(
            "document.getElementById('arming-state').textContent === 'READY'", timeout=15_000
        )
        c.page.evaluate(STALL_PROBE)
        t0 = time.monotonic()
        while (t := time.monotonic() - t0) < 10.0:
            c.pad((0.6 * math.sin(1.3 * t), 0.5 * math.cos(0.9 * t), 0, 0), [DEADMAN])
            time.sleep(0.05)
        p = c.page.evaluate(STALL_PROBE_END)
        figures = {
            "stale_episodes": p["stale"],
            "arming_samples": p["states"],
            "frame_gap_max_ms": p["maxGap"],
            "view_at_end": c.page.input_value("#view-kind"),
        }
        report("input_stalls_3d", figures)
        # (every 20 ms for 10 s while telemetry came: fewer on a loaded machine, whose
        # page timers run late)
        assert p["samples"] > 100, p
        assert p["stale"] == 0, figures
        assert set(p["states"]) == {"READY"}, figures
        assert c.state()["status"]["armed"] == 1
    finally:
        c.pad((0, 0, 0, 0), [])
        c.page.context.close()
    reset_home(server)


# Counts the page's writes for 2 s, per element (the nearest one with an id).
COUNT_WRITES = """() => new Promise((done) => {
  const n = {}, t0 = trep.shown.state.t;
  const ob = new MutationObserver((list) => { for (const m of list) {
    const el = m.target.nodeType === 1 ? m.target : m.target.parentElement;
    const id = (el.closest("[id]") || { id: "?" }).id; n[id] = (n[id] || 0) + 1; } });
  ob.observe(document.body, { subtree: true, childList: true, characterData: true });
  setTimeout(() => { ob.disconnect(); done({ n, shown_s: trep.shown.state.t - t0 }); }, 2000);
})"""


@pytest.mark.wallclock("that the readouts kept up is read over 2 s of wall time")
def test_the_readouts_are_written_at_most_20_times_a_second_and_only_when_they_change(
    browser, server
):
    """Telemetry comes 60 times a second; a person reads the readouts: written every
    message, they kept a software-drawn page repainting (page_cpu.py: 1.27 cores for an
    idle console before, 0.58 after)."""
    reset_home(server)
    c = _page(browser, server, 1280, 800, view=False)
    try:
        c.page.wait_for_function("window.trep.shown && window.trep.shown.state", timeout=20_000)
        c.page.wait_for_function("!window.trep.shown.state.homing", timeout=30_000)
        got = c.page.evaluate(COUNT_WRITES)
        n = got["n"]
        assert got["shown_s"] > 1.0, got  # the readouts kept up with what came down
        for still in ("pad-status", "tips", "arming-why", "role", "plant"):  # nothing moved
            assert n.get(still, 0) == 0, (still, n)
        for live in ("loop-text", "xb-mm", "input-age"):
            assert n.get(live, 0) <= 2 * 20 + 2, (live, n)
    finally:
        c.page.context.close()


@pytest.mark.wallclock(WALL)
def test_plots_fill_their_cards_freeze_clear_and_mark_the_strip(browser, server):
    reset_home(server)
    c = _page(browser, server, 1280, 800, view=False)
    try:
        sizes = c.page.evaluate("""() => ['plot-defl', 'plot-det', 'plot-dq'].map((id) => {
            const el = document.getElementById(id);
            return [el.querySelector('canvas').getBoundingClientRect().width,
                    el.closest('figure').getBoundingClientRect().width]; })""")
        for plot, card in sizes:
            assert plot >= card - 80, sizes  # the axes' gutter aside, the whole card
        c.pad((0, 0, 0, 0), [])
        time.sleep(0.2)
        c.pad(PULL, [DEADMAN])
        c.wait_state(moving)
        time.sleep(0.3)
        c.pad((0, 0, 0, 0), [])
        c.page.wait_for_function("trep.strip.marksOf('release') >= 1")
        c.page.locator("#plot-defl").click()  # freeze
        c.page.wait_for_selector("#plots-frozen:not(.hidden)")
        before = c.page.evaluate("trep.plots.defl.chart.data[0].at(-1)")
        time.sleep(0.4)
        assert c.page.evaluate("trep.plots.defl.chart.data[0].at(-1)") == before
        c.page.click("#plots-live")
        c.page.wait_for_function(f"trep.plots.defl.chart.data[0].at(-1) > {before}")
        # the session clock starting again (a restarted control process) clears them
        n = c.page.evaluate("(() => { const p = trep.plots.defl; p.push(0.001, [0, 0]);"
                            " return p.points; })()")  # fmt: skip
        assert n == 1
        # legends are inside their cards at 1280x800
        cut = c.page.evaluate("""() => Array.from(document.querySelectorAll('.plots figure'))
            .filter((f) => { const r = f.getBoundingClientRect();
              return Array.from(f.querySelectorAll('.u-legend')).some((l) =>
                l.getBoundingClientRect().bottom > r.bottom + 1); }).length""")
        assert cut == 0
    finally:
        c.page.context.close()


@pytest.mark.wallclock(WALL)
def test_the_event_log_tells_what_the_recording_holds(browser, server):
    reset_home(server)
    c = _page(browser, server, 1600, 1000, view=False)
    try:
        c.page.locator("#op-name").fill("Kenji")
        c.page.locator("#op-name").press("Enter")
        time.sleep(0.3)
        c.pad((0, 0, 0, 0), [ESTOP])
        c.wait_state(lambda s: s["estop"] == 1)
        item = c.page.locator("#event-log li.bad", has_text="E-STOP from pad of Kenji")
        item.wait_for(timeout=3_000)
        rec = server.get("/api/health")["recording"]["recording"]
        time.sleep(0.3)
        lines = (server.recordings / rec / "events.jsonl").read_text().splitlines()
        texts = [json.loads(x).get("text") for x in lines if '"estop"' in x]
        assert "E-STOP from pad of Kenji" in texts  # the same event, the same words
        c.pad((0, 0, 0, 0), [])
    finally:
        c.page.context.close()
    reset_home(server)


@pytest.mark.wallclock(WALL)
def test_the_layout_reads_at_every_size_with_aa_contrast(browser, server):
    """At each supported size: nothing wider than the window, the recordings card in
    view, AA contrast, every button named; the view switched off leaves no blank block.
    One page resized to each size (its 3D view's first frame, drawn in software, waited
    for once: three pages waited for three)."""
    reset_home(server)
    c = _page(browser, server, *SIZES[0], view=True)
    try:
        page = c.page
        page.keyboard.press("Tab")  # the tab order from a fresh load
        assert page.evaluate("document.activeElement.id") == "estop"  # first stop
        page.frame_locator("#view").locator("canvas").first.wait_for(timeout=CANVAS_MS)
        c.pad((0, 0, 0, 0), [])  # a short drive, so the plots and the strip show something
        time.sleep(0.2)
        c.pad(PULL, [DEADMAN])
        c.wait_state(moving)
        time.sleep(1.0)
        c.pad((0, 0, 0, 0), [])
        time.sleep(1.5)
        for w, h in SIZES:
            page.set_viewport_size({"width": w, "height": h})
            page.wait_for_timeout(300)  # (the layout, and the charts after it, follow)
            assert page.evaluate("document.documentElement.scrollWidth <= innerWidth"), w
            top = page.evaluate("document.querySelector('.card.recs').getBoundingClientRect().top")
            assert top < h - 120, (w, h)  # the recordings card is in view
            low = [x for x in page.evaluate(CONTRAST) if x[2] < 4.5]
            assert low == [], (w, h, low)
            for b in page.locator("button").all():
                if b.is_visible():
                    assert b.inner_text().strip() or b.get_attribute("aria-label"), b
            DOCS.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(DOCS / f"console-{w}x{h}.png"))
        # the view switched off leaves no blank block: the plots move up (at each size;
        # the view is not drawn again between, only laid out)
        for w, h in SIZES:
            page.set_viewport_size({"width": w, "height": h})
            page.wait_for_timeout(200)
            top_on = page.evaluate("document.querySelector('.plots').getBoundingClientRect().top")
            page.uncheck("#view-on")
            top_off = page.evaluate("document.querySelector('.plots').getBoundingClientRect().top")
            assert top_off < top_on - 150, (w, h, top_on, top_off)
            page.check("#view-on")
    finally:
        c.page.context.close()
    reset_home(server)


@pytest.mark.wallclock(WALL)
def test_joints_latency_overruns_and_the_suppression_condition_are_shown(browser, server):
    reset_home(server)
    server.send("PUT", "/api/modes", {"preset": "vs-upper"})
    a = _page(browser, server, 1600, 1000, view=False)
    b = _page(browser, server, 1600, 1000, view=False)  # a watcher sees latency too
    try:
        a.pad((0, 0, 0, 0), [])
        a.page.wait_for_function("document.getElementById('jv-u1').textContent.endsWith('°')")
        s = a.state()
        shown = float(a.page.locator("#jv-u1").inner_text().rstrip("°"))
        assert abs(shown - s["q_u1"] * 180 / 3.141592653589793) < 1.0
        assert a.page.locator("#jt-u1").get_attribute("title") == "-20° … 200°"  # its limits
        assert "tips [mm]: upper (" in a.page.locator("#tips").inner_text()
        for page in (a, b):
            page.page.wait_for_function(
                "document.getElementById('latency').textContent.includes('p95')", timeout=5_000
            )
        assert "/min" in a.page.locator("#loop-text").inner_text()  # overruns as a rate
        assert "input" in a.page.locator("#input-age").inner_text()  # the driver's input age
        # vs "released" on the upper arm: the page says when it will damp
        a.page.wait_for_selector(".alert:has-text('damps the base only while the deadman')")
    finally:
        a.page.context.close()
        b.page.context.close()
        server.send("PUT", "/api/modes", {"preset": "sc"})
