"""What a newcomer met in the console (issue 24), each in a real headless Chromium with
the fake pad: the joint-speed plot draws on the 2-link model, every button keeps its
contrast under the mouse, the operator's name reads, the live recording's buttons
stay put while its duration counts, a restarted loop's overrun rate
is never negative, a reflexive Escape after closing a menu stops nothing, a reset
names the page's operator, and a shrunk window reflows its plots."""

from __future__ import annotations

import contextlib
import io
import time
from collections import Counter

import pytest
from PIL import Image
from playwright.sync_api import Error as PlaywrightError

from tests.browser.conftest import FAKE_PAD, VIEW_OFF, Console, moving, reset_home
from tests.conftest import ARTIFACTS
from tests.serve_util import job_done

WALL = "a real browser on a shared VM: a 100 ms stall makes input stale"
PULL = (0.0, 0.8, 0.0, 0.0)
DEADMAN = 4


def _open(browser, server, w: int = 1600, h: int = 1000) -> Console:
    ctx = browser.new_context(viewport={"width": w, "height": h})
    page = ctx.new_page()
    page.add_init_script(FAKE_PAD)
    page.add_init_script(VIEW_OFF)
    return Console(page, server).open()


def _lum(rgb: tuple[int, ...]) -> float:
    v = [(x / 255) / 12.92 if x / 255 <= 0.03928 else ((x / 255 + 0.055) / 1.055) ** 2.4
         for x in rgb[:3]]  # fmt: skip
    return 0.2126 * v[0] + 0.7152 * v[1] + 0.0722 * v[2]


def _contrast(a: tuple[int, ...], b: tuple[int, ...]) -> float:
    la, lb = _lum(a), _lum(b)
    return (max(la, lb) + 0.05) / (min(la, lb) + 0.05)


def _pixels_contrast(png: bytes) -> float:
    """A rendered button's text against its background, from its pixels (hover filters
    included): the commonest colour is the background; its text is the most contrasting
    of the colours that cover a few pixels (anti-aliasing aside)."""
    img = Image.open(io.BytesIO(png)).convert("RGB")
    counts = Counter(img.get_flattened_data())
    bg = counts.most_common(1)[0][0]
    enough = [c for c, n in counts.items() if n >= 6 and c != bg]
    return max((_contrast(bg, c) for c in enough), default=1.0)


@pytest.mark.wallclock(WALL)
def test_the_joint_speed_plot_draws_its_series_on_the_2_link_model(browser, server):
    reset_home(server)
    c = _open(browser, server)
    try:
        c.pad((0, 0, 0, 0), [])
        time.sleep(0.2)
        c.pad(PULL, [DEADMAN])
        c.wait_state(moving)
        time.sleep(1.5)
        c.pad((0, 0, 0, 0), [])
        time.sleep(0.3)
        scale = c.page.evaluate("(() => { const u = window.trep.plots.dq.chart;"
                                " return [u.scales.y.min, u.scales.y.max,"
                                " u.series.map((s) => s.show)]; })()")  # fmt: skip
        lo, hi, shown = scale
        assert lo is not None and hi is not None and lo < 0 < hi  # a y range, labelled
        assert shown == [True, True, True, True, True, False]  # t, u1 u2 l1 l2; no u3
        legend = c.page.locator("#plot-dq .u-legend .u-series")
        assert [legend.nth(i).is_visible() for i in range(6)][5] is False
        png = c.page.locator("#plot-dq canvas").screenshot()
        img = Image.open(io.BytesIO(png)).convert("RGB")
        u1 = sum(1 for p in img.get_flattened_data() if _contrast(p, (0x25, 0x63, 0xEB)) < 1.15)
        assert u1 > 40, u1  # the u1 line's own blue is drawn
    finally:
        c.page.context.close()


def test_every_button_keeps_its_contrast_under_the_mouse_and_the_name_reads(browser, server):
    reset_home(server)
    c = _open(browser, server)
    try:
        page = c.page
        page.fill("#op-name", "Kenji")
        low = []
        buttons = page.locator("button:visible")
        for i in range(buttons.count()):
            b = buttons.nth(i)
            if b.is_disabled():
                continue
            for attempt in range(3):  # (a compare's progress redraws its row's buttons)
                try:
                    b.hover(timeout=10_000)
                    page.wait_for_timeout(30)
                    ratio = _pixels_contrast(b.screenshot(timeout=10_000))
                    break
                except PlaywrightError:
                    if attempt == 2:
                        raise
            if ratio < 4.5:
                low.append((b.inner_text()[:20], round(ratio, 2)))
        assert low == [], low
        page.hover("#estop")
        page.locator("#estop").screenshot(path=str(ARTIFACTS / "browser-estop-hover.png"))
        ratio = _pixels_contrast(page.locator("#op-name").screenshot())
        assert ratio >= 4.5, ratio  # (was dark grey on navy)
    finally:
        c.page.context.close()


def test_the_live_recordings_buttons_stay_put_while_its_duration_counts(browser, server):
    """The list refreshes every 2 s and the live item's duration and size change each
    time: its text is redrawn, its buttons are not (one redrawn under the mouse loses
    the hover, and the keyboard's focus with it)."""
    c = _open(browser, server)
    try:
        page = c.page
        live = "#rec-list .rec-item.live"
        page.locator(f"{live} button[data-act=replay]").wait_for(timeout=10_000)
        page.focus(f"{live} button[data-act=rename]")
        before = page.evaluate(f"""() => {{
            const row = document.querySelector('{live}');
            row.querySelector('button[data-act=replay]').dataset.probe = 'kept';
            return row.querySelector('.rec-meta').textContent; }}""")
        page.wait_for_function(
            f"document.querySelector('{live} .rec-meta').textContent !== {before!r}",
            timeout=15_000,
        )
        kept = page.evaluate(f"""() => {{
            const row = document.querySelector('{live}');
            return [row.querySelector('button[data-act=replay]').dataset.probe,
                    document.activeElement.dataset.act]; }}""")
        assert kept == ["kept", "rename"], kept
    finally:
        c.page.context.close()


def test_the_overrun_rate_after_a_restart_is_never_negative(browser, server):
    c = _open(browser, server)
    try:
        rates = c.page.evaluate("""() => {
            const rate = window.trep.overrunRate, out = [];
            window.trep.overruns.length = 0;
            out.push(rate({ overruns: 500 }));
            out.push(rate({ overruns: 520 }));
            out.push(rate({ overruns: 3 }));   // the loop restarted: it counts from 0
            out.push(rate({ overruns: 4 }));
            return out; }""")
        assert all(r >= 0 for r in rates), rates
        server.post("/api/control/restart")
        time.sleep(2.0)
        text = c.page.locator("#loop-text").inner_text()
        assert "−" not in text and "-" not in text.split("overruns")[1].split("/min")[0], text
    finally:
        c.page.context.close()


@pytest.mark.wallclock(WALL)
def test_a_reflexive_escape_after_closing_a_menu_stops_nothing(browser, server):
    reset_home(server)
    c = _open(browser, server)
    try:
        page = c.page
        page.focus("#replay-preset")  # a dropdown of the page's own, closed by Escape...
        page.keyboard.press("Escape")
        page.keyboard.press("Escape")  # ...and the reflex that follows
        time.sleep(0.3)
        assert c.state()["estop"] == 0, "a dropdown's Escape and its reflex"
        page.select_option("#replay-preset", index=1)  # a choice made in a menu...
        page.keyboard.press("Escape")  # ...and the Escape that closes it
        time.sleep(0.3)
        assert c.state()["estop"] == 0, "a choice's Escape"
        time.sleep(0.8)
        page.evaluate("() => { const d = document.getElementById('sweep-form');"
                      " d.open = true; d.open = false; }")  # a panel opened and closed  # fmt: skip
        page.wait_for_function("!document.getElementById('sweep-form').open")
        page.keyboard.press("Escape")
        time.sleep(0.3)
        assert c.state()["estop"] == 0, "a panel's Escape"
        time.sleep(0.5)  # past it: Escape is the stop
        page.keyboard.press("Escape")
        c.wait_state(lambda s: s["estop"] == 1, timeout=1.0)
    finally:
        c.page.context.close()
    reset_home(server)


@pytest.mark.wallclock(WALL)
def test_a_reset_from_the_page_names_its_operator(browser, server):
    reset_home(server)
    c = _open(browser, server)
    try:
        page = c.page
        page.fill("#op-name", "Ayumi")
        page.press("#op-name", "Enter")
        time.sleep(0.3)
        page.click("#estop")
        c.wait_state(lambda s: s["estop"] == 1)
        by_api = page.locator("#event-log li", has_text="reset by api").count()  # (the suite's)
        page.wait_for_function("window.trep.last.state.estop === 1")  # as the page sees it
        # the two clicks that lift a stop, in one moment (a loaded machine can space
        # Playwright's own clicks past the 3 s confirmation)
        page.locator("#reset").evaluate("b => { b.click(); b.click(); }")
        c.wait_state(lambda s: s["estop"] == 0, timeout=5.0)
        item = page.locator("#event-log li", has_text="reset by Ayumi")
        item.wait_for(timeout=10_000)
        assert page.locator("#event-log li", has_text="reset by api").count() == by_api
        # the page's HTTP requests name it too (#35 item 8: a link change read "(by api)")
        c.wait_state(lambda s: s["homing"] == 0, timeout=20.0)
        status = page.evaluate("""async () => (await fetch("/api/link", { method: "PUT",
          headers: { "content-type": "application/json" },
          body: JSON.stringify({ up_s: 0, down_s: 0, jitter_s: 0, loss: 0 }) })).status""")
        assert status == 200
        page.locator("#event-log li", has_text="loss 0% (by Ayumi)").wait_for(timeout=10_000)
    finally:
        c.page.context.close()
    reset_home(server)


def test_a_window_shrunk_from_1600_to_1280_reflows_its_plots_and_strip(browser, server):
    c = _open(browser, server, 1600, 1000)
    try:
        page = c.page
        page.set_viewport_size({"width": 1280, "height": 800})
        # each card within the column that shows it, and its chart within the card
        cuts = """() => {
            const col = document.querySelector('.left').getBoundingClientRect().right;
            return [...document.querySelectorAll('.plots figure')].map((f) => {
              const card = f.getBoundingClientRect();
              const inner = [...f.querySelectorAll('canvas, .u-legend')]
                .map((e) => e.getBoundingClientRect().right);
              return Math.max(card.right - col, Math.max(0, ...inner) - card.right); }); }"""
        # (the charts redraw to their cards on their ResizeObserver's next turn)
        with contextlib.suppress(PlaywrightError):
            page.wait_for_function(f"({cuts})().every((c) => c <= 1.0)", timeout=10_000)
        cut = page.evaluate(cuts)
        assert all(c <= 1.0 for c in cut), cut  # nothing past the edge that clips it
        assert page.evaluate("document.documentElement.scrollWidth <= innerWidth")
    finally:
        c.page.context.close()


@pytest.mark.wallclock(WALL)
def test_rapid_replay_clicks_start_one_replay(browser, server):
    reset_home(server)
    t_end = time.monotonic() + 20
    while (live := server.get("/api/health")["recording"])["duration_s"] < 6.0:
        assert time.monotonic() < t_end, live  # a session long enough to be replaying below
        time.sleep(0.2)
    server.post("/api/control/restart")  # the session so far becomes a finished recording
    c = _open(browser, server)
    try:
        row = c.page.locator(f'#rec-list .rec-item[data-id="{live["recording"]}"]')
        row.wait_for(timeout=10_000)
        seen = server.get("/api/events")
        after = seen[-1]["seq"] if seen else 0  # (a rerun's first attempt replayed too)
        # a triple click, in one moment (Playwright's own clicks wait for each other)
        row.locator('button[data-act="replay"]').evaluate(
            "b => { b.click(); b.click(); b.click(); }"
        )
        c.page.locator("#replay-bar").wait_for(state="visible", timeout=5_000)
        time.sleep(1.0)
        row.locator('button[data-act="replay"]').click()  # again, while it plays
        assert "Stop replay first" in c.page.locator("#rec-error").inner_text()
        events = [e for e in server.get("/api/events") if e["seq"] > after]
        starts = [e for e in events if e["kind"] == "replay" and e["text"].startswith("replay of")]
        assert len(starts) == 1, starts
        c.page.click("#replay-stop")
    finally:
        c.page.context.close()


def test_garbage_magnification_is_refused_in_place_with_the_reason(browser, server):
    c = _open(browser, server)
    try:
        page = c.page
        change = "(v) => { const el = document.getElementById('mag'); el.value = v;" \
                 " el.dispatchEvent(new Event('change')); }"  # fmt: skip
        for bad, why in (
            ("-1", "greater than or equal to 1"),
            ("99999", "less than or equal"),
            ("", "valid number"),
        ):  # ("abc" in a number field reads as "")
            page.evaluate(change, bad)
            page.locator("#mag-error", has_text=why).wait_for(timeout=10_000)
            assert page.locator("#mag").input_value() == "20"  # the value in force, shown
            assert "still ×20" in page.locator("#mag-error").inner_text()
        page.evaluate(change, "35")
        page.wait_for_function("window.trep.mag === 35")
        assert page.locator("#mag-error").inner_text() == ""
        page.evaluate(change, "20")
    finally:
        c.page.context.close()


def test_garbage_in_every_numeric_mode_field_changes_nothing_and_says_why(browser, server):
    """Typed as an operator types: what is not a number ("1e", "--2": a number field
    then reads as "", which is not clearing it) and what is out of range are refused
    in place with the reason, and the value in force stays, in the field and in the
    loop.  (Before: "1e" in G_b silently set it back to auto.)"""
    c = _open(browser, server)
    try:
        page = c.page
        page.wait_for_function("document.querySelector('[data-key=\"vs.gain\"]').max !== ''")
        before = server.get("/api/modes")["config"]
        keys = page.eval_on_selector_all(
            "[data-type=number]", "els => els.filter(e => e.offsetParent).map(e => e.dataset.key)"
        )
        assert {"sc.b0", "vs.gain", "input.deadzone", "input.speed"} <= set(keys)
        for key in keys:
            field = page.locator(f'[data-key="{key}"]')
            shown = field.input_value()
            # ("0.5.5": a number field let the browser repair it into 0.55, #35)
            for bad, why in (("1e", "is not a number"), ("--2", "is not a number"),
                             ("0.5.5", "is not a number"), ("-5", "greater than")):  # fmt: skip
                page.evaluate("document.getElementById('modes-error').textContent = ''")
                field.focus()  # (a click could land on its spin buttons)
                field.press("Control+a")
                field.press_sequentially(bad)
                field.press("Tab")  # (a change event, as a person leaving the field)
                page.locator("#modes-error", has_text=why).wait_for(timeout=10_000)
                assert key in page.locator("#modes-error").inner_text()
                # (the value in force, shown again with the reason)
                page.wait_for_function("([k, v]) => document.querySelector(`[data-key='${k}']`)"
                                       ".value === v", arg=[key, shown], timeout=5_000)  # fmt: skip
                assert server.get("/api/modes")["config"] == before, (key, bad)
    finally:
        c.page.context.close()


def test_settings_changed_from_a_preset_say_so_and_the_log_says_what_changed(browser, server):
    """#35: a modes edit was logged "custom modes" and the page said "custom": now the
    page says "sc, modified" with what changed, the event log has the key and old →
    new, and setting it back is the preset again."""
    server.send("PUT", "/api/modes", {"preset": "sc"})
    c = _open(browser, server)
    try:
        page = c.page
        page.wait_for_function("document.querySelector('[data-key=\"vs.gain\"]').max !== ''")
        field = page.locator('[data-key="input.deadzone"]')
        was = field.input_value()
        field.focus()
        field.press("Control+a")
        field.press_sequentially("0.2")
        field.press("Tab")
        help_line = page.locator("#preset-help", has_text="sc, modified: input.deadzone")
        help_line.wait_for(timeout=10_000)
        assert f"input.deadzone {was} → 0.2" in page.inner_text("#preset-help")
        assert page.locator('#preset option[value=""]').inner_text() == "sc, modified"
        modes = server.get("/api/modes")
        assert modes["preset"] is None and modes["based_on"] == "sc"
        assert modes["modified"] == {"input.deadzone": [float(was), 0.2]}
        texts = [e["text"] for e in server.get("/api/events") if e["kind"] == "modes"]
        me = page.evaluate("window.trep.me")  # (the page's edit, by the page: #35 item 8)
        assert texts[-1] == f"modes: sc, modified: input.deadzone {was} → 0.2 (by page {me})"
        field.focus()
        field.press("Control+a")
        field.press_sequentially(was)
        field.press("Tab")
        page.wait_for_function("document.getElementById('preset').value === 'sc'", timeout=10_000)
        assert server.get("/api/modes")["preset"] == "sc"  # (back to the preset's own)
    finally:
        server.send("PUT", "/api/modes", {"preset": "sc"})
        c.page.context.close()


@pytest.mark.wallclock(WALL)
def test_the_2_link_arm_has_its_singularity_chip_and_margin(browser, server):
    reset_home(server)
    c = _open(browser, server)
    try:
        page = c.page
        page.wait_for_function("document.getElementById('sing-margin').textContent !== ''")
        assert page.locator("#sing").is_visible()
        assert page.locator("#sing").inner_text() == "singularity near"  # home: stretched
        assert page.locator("#sing-margin").inner_text() == "det J 0 % of its largest"
        c.pad((0, 0, 0, 0), [])
        time.sleep(0.2)
        c.pad(PULL, [DEADMAN])  # SC leaves the singularity
        page.wait_for_function(
            "document.getElementById('sing').textContent === 'no singularity near'", timeout=8000
        )
        c.pad((0, 0, 0, 0), [])
        c.wait_state(lambda s: s["dq_u1"] == s["dq_u2"] == 0.0 or (
            abs(s["dq_u1"]) + abs(s["dq_u2"]) < 1e-3), timeout=3.0)  # fmt: skip
        time.sleep(0.3)  # (the page's telemetry is 60 Hz)
        margin = int(page.locator("#sing-margin").inner_text().split()[2])
        s = c.state()
        assert abs(margin - 100 * abs(s["det_j_u"]) / 0.01) <= 2  # |det J| / (l1 l2)
    finally:
        c.page.context.close()
    reset_home(server)


def test_a_mark_from_the_page_is_in_the_event_log_and_the_strip(browser, server):
    c = _open(browser, server)
    try:
        page = c.page
        page.fill("#op-name", "Kenji")
        page.press("#op-name", "Enter")
        page.click("#mark")  # no note: refused in place
        assert "needs a note" in page.locator("#mark-error").inner_text()
        page.fill("#mark-note", "trial 3: start")
        page.press("#mark-note", "Enter")
        page.locator("#event-log li", has_text="mark by Kenji: trial 3: start").wait_for(
            timeout=5_000
        )
        page.wait_for_function("window.trep.strip.marksOf('mark') === 1")
        assert page.locator("#mark-note").input_value() == ""
        assert page.locator("#mark-error").inner_text() == ""
        c.shot("mark")
    finally:
        c.page.context.close()


def test_a_compare_on_a_chosen_subset_and_the_list_shows_each_recordings_preset(browser, server):
    reset_home(server)
    # a session of its own, a few seconds long: the one the module's tests made so far
    # is minutes long, and comparing it took over 60 s on a slow host
    server.post("/api/control/restart")
    time.sleep(2.0)
    rec = server.get("/api/health")["recording"]["recording"]
    b0 = server.get("/api/modes")["config"]["sc"]["b0"]
    server.send("PUT", "/api/modes", {"preset": "sc", "set": {"sc.b0": b0 / 2}})
    server.post("/api/control/restart")  # the session so far: a finished recording
    new = server.get("/api/health")["recording"]["recording"]  # (started with sc.b0 halved)
    c = _open(browser, server)
    try:
        row = c.page.locator(f'#rec-list .rec-item[data-id="{rec}"]')
        row.wait_for(timeout=10_000)
        preset = server.get(f"/api/recordings/{rec}")["preset"]
        assert row.locator(".rec-preset").inner_text() == (preset or "custom modes")
        # and the settings it started with beside its preset's, in the list too
        assert server.get(f"/api/recordings/{new}")["settings"] == {"sc.b0": b0 / 2}
        shown = c.page.locator(f'#rec-list .rec-item[data-id="{new}"] .rec-settings')
        assert shown.inner_text() == f"(sc.b0 {b0 / 2:g})"
        assert f"sc.b0 {b0 / 2:g}" in shown.get_attribute("title")
        c.page.fill("#compare-presets", "sc, dls")
        row.locator('button[data-act="compare"]').click()
        # by the job's own progress (`trep compare` beside the other worker's load took
        # over 60 s), then its report linked in the row
        row.locator(".cmp").first.wait_for(timeout=10_000)
        job_done(lambda: server.get(f"/api/recordings/{rec}/compare"), 300.0)
        row.locator("a.cmp", has_text="report").wait_for(timeout=10_000)
        assert server.get(f"/api/recordings/{rec}/compare")["presets"] == ["sc", "dls"]
    finally:
        c.page.context.close()
        server.send("PUT", "/api/modes", {"set": {"sc.b0": b0}})


@pytest.mark.wallclock(WALL)
def test_the_first_minute_at_the_singular_home_is_told_and_ready_is_a_reset_away(browser, server):
    """#35 item 6: home is exactly singular (the paper starts there, so it stays): the
    arming card says so before the first push, and Reset may take the arms to a bent
    "ready" posture instead, chosen in the page and kept by the browser."""
    reset_home(server)
    c = _open(browser, server)
    page = c.page
    try:
        why = page.inner_text("#arming-why")
        assert "stretched" in why and "pull the stick back, toward the base" in why, why
        assert page.inner_text("#reset") == "Reset to home"
        page.select_option("#reset-posture", "ready")
        assert page.inner_text("#reset") == "Reset to ready"
        page.reload()  # kept by the browser
        page.wait_for_function("window.trep && window.trep.last && window.trep.last.state")
        assert page.input_value("#reset-posture") == "ready"
        page.click("#reset")
        c.wait_state(lambda s: abs(s["q_u2"] - 0.8) < 2e-3 and not s["homing"], timeout=20.0)
        page.locator("#event-log li", has_text="travel to the bent ready posture").wait_for(
            timeout=10_000
        )
        page.wait_for_function(
            "!document.getElementById('arming-why').textContent.includes('stretched')"
        )
        page.select_option("#reset-posture", "home")
        page.click("#reset")
        c.wait_state(lambda s: abs(s["q_u2"]) < 2e-3 and not s["homing"], timeout=20.0)
        page.wait_for_function(
            "document.getElementById('arming-why').textContent.includes('stretched')"
        )
    finally:
        page.evaluate("localStorage.removeItem('trep.posture')")
        page.context.close()
    assert c.errors() == []


# Pixels of the 2D view near the lower arm's colour (top view COLOUR.l), and its size.
GREEN = """() => {
  const c = document.getElementById("top-view"), g = c.getContext("2d");
  const d = g.getImageData(0, 0, c.width, c.height).data;
  let n = 0;
  for (let i = 0; i < d.length; i += 4) {
    const near = (v, w) => Math.abs(v - w) < 30;
    if (near(d[i], 22) && near(d[i + 1], 163) && near(d[i + 2], 74)) n++;
  }
  return n;
}"""


def _box(page, sel: str) -> dict:
    box = page.locator(sel).bounding_box()
    assert box is not None, sel
    return box


@pytest.mark.wallclock(WALL)
def test_the_layout_fills_the_column_shows_both_arms_and_reads_at_600_px(browser, server):
    """#35 item 10: with the view off the plots take the column (~40 % of it was blank);
    the 2D view at home shows the lower arm beside the upper (it hid beneath) and a
    legend; the plan's Cancel sits inside its card; at 600 px the alerts and the plot
    controls do not overlap, each plot has the width, and the stop stays in view."""
    reset_home(server)
    c = _open(browser, server)  # (the view off)
    page = c.page
    try:
        left, plots = _box(page, "section.left"), _box(page, ".plots")
        assert left["y"] + left["height"] - (plots["y"] + plots["height"]) < 40, (left, plots)
        heights = page.evaluate("Object.values(window.trep.plots).filter((p) => p.chart)"
                                ".map((p) => p.chart.height)")  # fmt: skip
        assert heights and min(heights) > 200, heights  # (150 with the view on)
        page.click("#link summary")
        cancel, card = _box(page, "#plan-cancel"), _box(page, "#link")
        assert cancel["x"] + cancel["width"] <= card["x"] + card["width"], (cancel, card)
        page.select_option("#view-kind", "2d")
        page.check("#view-on")
        page.wait_for_function("(window.trep.topView.frames || 0) > 3")
        assert page.evaluate(GREEN) > 400  # the lower arm, stretched under the upper
        page.uncheck("#view-on")
        page.set_viewport_size({"width": 600, "height": 900})
        page.wait_for_timeout(500)
        alerts, controls = _box(page, "#alerts"), _box(page, ".plot-controls")
        assert alerts["y"] + alerts["height"] <= controls["y"] + 1, (alerts, controls)
        for fig in page.locator(".plots figure").all():
            assert fig.bounding_box()["width"] >= 500
        page.evaluate("window.scrollTo(0, document.body.scrollHeight)")
        page.wait_for_timeout(300)
        assert page.evaluate("window.scrollY") > 500  # (the page scrolled)
        stop = _box(page, "#estop")
        assert 0 <= stop["y"] and stop["y"] + stop["height"] <= 900, stop
    finally:
        page.evaluate("localStorage.setItem('trep.view', 'off')")
        page.context.close()
    assert c.errors() == []
