"""Every stop path the same (SPEC §10), in real pages with fake pads: a pad's e-stop
from a watcher, from a page that has just taken control, during a replay; one event
a press; the button's look from telemetry; the page's mapping from the server."""

from __future__ import annotations

import json
import time

import pytest

from tests.browser.conftest import (
    VIEW_OFF,
    Console,
    linked_page,
    moving,
    open_page,
    reset_home,
    stopped,
)
from tests.conftest import report

PULL = (0.0, 0.8, 0.0, 0.0)
DEADMAN, ESTOP = 4, 1
WALL = "a real browser on a shared VM: a 100 ms stall makes input stale"


def _live_events(server) -> list[dict]:
    rec = server.get("/api/health")["recording"]["recording"]
    time.sleep(0.3)  # the recorder writes its events every 0.1 s
    lines = (server.recordings / rec / "events.jsonl").read_text().splitlines()
    return [json.loads(x) for x in lines if x.strip()]


def _estops_since(server, t0: float) -> list[dict]:
    return [e for e in _live_events(server) if e["type"] == "estop" and e["t_wall"] >= t0]


def _drive(page) -> None:
    page.pad((0, 0, 0, 0), [])
    time.sleep(0.2)
    page.pad(PULL, [DEADMAN])
    page.wait_state(moving)


@pytest.mark.wallclock(WALL)
def test_a_watchers_pad_stops_the_arm_once_and_its_button_shows_it(browser, server):
    reset_home(server)
    a = open_page(browser, server)
    b = open_page(browser, server)  # idle: it watches
    try:
        _drive(a)
        b.page.wait_for_function("document.querySelector('#role').textContent.startsWith('watch')")
        t0 = time.time()
        t_press = time.monotonic()
        b.pad((0, 0, 0, 0), [ESTOP])
        _, _ = b.wait_state(lambda s: s["estop"] == 1 and stopped(s), timeout=1.0, poll=0.002)
        latency = time.monotonic() - t_press
        b.page.wait_for_selector("#estop.active", timeout=2_000)  # from telemetry
        a.page.wait_for_selector("#estop.active", timeout=2_000)  # every page sees it
        time.sleep(0.3)  # B still held: still one press, one event
        events = _estops_since(server, t0)
        assert [e["source"] for e in events] == [f"pad of page {b.page.evaluate('trep.me')}"]
        report("browser-watcher-estop", {"press_to_stopped_s": latency})
        assert latency < 0.5
        b.pad((0, 0, 0, 0), [])
        # the E-STOP button's look follows the loop, not the pad: still stopped after
        # B is let go, and lit until a reset
        time.sleep(0.3)
        assert b.page.locator("#estop.active").count() == 1
        reset_home(server)
        b.page.wait_for_selector("#estop:not(.active)", timeout=2_000)
    finally:
        a.page.context.close()
        b.page.context.close()


@pytest.mark.wallclock(WALL)
def test_a_page_that_has_just_taken_control_with_the_deadman_held_can_stop_the_arm(browser, server):
    reset_home(server)
    a = open_page(browser, server)
    b = open_page(browser, server)
    try:
        _drive(a)
        b.pad(PULL, [DEADMAN])  # held before it takes over: it moves nothing yet
        b.page.click("#take")
        b.page.wait_for_function("document.querySelector('#role').textContent.startsWith('you')")
        time.sleep(0.2)
        assert stopped(b.state())
        b.pad(PULL, [DEADMAN, ESTOP])
        b.wait_state(lambda s: s["estop"] == 1, timeout=1.0)
    finally:
        a.page.context.close()
        b.page.context.close()
    reset_home(server)


@pytest.mark.wallclock(WALL)
def test_the_button_is_one_estop_event_and_a_pad_stops_a_replay(browser, server):
    reset_home(server)
    a = open_page(browser, server)
    try:
        _drive(a)
        time.sleep(0.5)
        a.pad((0, 0, 0, 0), [])
        time.sleep(0.3)
        t0 = time.time()
        a.page.click("#estop")
        a.wait_state(lambda s: s["estop"] == 1, timeout=1.0)
        assert [e["source"] for e in _estops_since(server, t0)] == [
            f"page {a.page.evaluate('trep.me')}"
        ]  # the socket's, not also the HTTP one
        reset_home(server)
        # a finished recording (the session just driven) replayed; the pad stops it
        done = server.post("/api/control/restart")
        assert done["status"] == "control process restarted"
        rec = next(r for r in server.get("/api/recordings") if not r["active"])
        assert server.get("/api/recordings/" + rec["id"])["ticks"] > 1000
        server.send("POST", "/api/replay", {"recording": rec["id"], "preset": "sc"})
        a.page.wait_for_function("document.querySelector('#role').textContent === 'replay drives'")
        a.pad((0, 0, 0, 0), [ESTOP])
        a.wait_state(lambda s: s["estop"] == 1, timeout=1.0)
        t_end = time.monotonic() + 3
        while server.get("/api/replay")["state"] != "stopped":
            assert time.monotonic() < t_end, server.get("/api/replay")
            time.sleep(0.05)
        a.pad((0, 0, 0, 0), [])
    finally:
        a.page.context.close()
    reset_home(server)


@pytest.mark.wallclock(WALL)
def test_a_remapped_deadman_works_in_the_page_and_is_named(browser, server):
    reset_home(server)
    server.send("PUT", "/api/modes", {"set": {"input.deadman_button": 5}})  # RB
    a = open_page(browser, server)
    try:
        a.page.wait_for_function("document.querySelector('#deadman .small').textContent"
                                 ".startsWith('RB')")  # fmt: skip
        a.pad((0, 0, 0, 0), [])
        time.sleep(0.2)
        a.pad(PULL, [DEADMAN])  # LB is no longer the deadman: nothing moves
        time.sleep(0.4)
        assert stopped(a.state())
        a.pad(PULL, [5])
        a.wait_state(moving, timeout=2.0)
        assert a.page.locator("#deadman.on").count() == 1
        a.pad((0, 0, 0, 0), [])
        a.page.wait_for_selector(".alert:has-text('hold RB')")
    finally:
        a.page.context.close()
        server.send("PUT", "/api/modes", {"set": {"input.deadman_button": 4}})


@pytest.mark.wallclock(WALL)
def test_the_first_space_press_after_a_load_moves_and_escape_in_a_field_is_no_estop(
    browser, server
):
    reset_home(server)
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    page = ctx.new_page()
    page.add_init_script(VIEW_OFF)  # no fake pad: the keyboard
    c = Console(page, server).open()
    try:
        page.locator("body").click(position={"x": 700, "y": 880})
        time.sleep(0.3)
        page.keyboard.down("Space")  # the first press, never released before
        page.keyboard.down("s")
        c.wait_state(moving, timeout=2.0)
        page.keyboard.up("s")
        page.keyboard.up("Space")
        c.wait_state(stopped, timeout=2.0)
        page.locator("button[data-act='rename']").first.click()
        page.wait_for_selector("input.rename")
        page.keyboard.press("Escape")  # cancels the edit...
        page.keyboard.press("Escape")  # (a reflexive second one closes nothing more)
        page.wait_for_selector("input.rename", state="detached")
        time.sleep(0.2)
        assert c.state()["estop"] == 0  # ...and stops nothing
        time.sleep(0.6)  # past the dismissal (700 ms): Escape is the stop again
        page.keyboard.press("Escape")  # with no field focused it is the e-stop
        c.wait_state(lambda s: s["estop"] == 1, timeout=1.0)
    finally:
        ctx.close()
    reset_home(server)


# ---- the console, round 3: the e-stop always seen and never swallowed (#35, 1-3) ------


@pytest.mark.wallclock("a stop through a 6 s round trip, watched in real time")
def test_an_estop_through_a_6_s_link_is_shown_at_once_then_confirmed_and_so_is_a_reset(
    browser, server, no_link_left
):
    c = linked_page(browser, server, 3.0, 3.0)
    page = c.page
    try:
        page.wait_for_function("document.getElementById('arming-state').textContent"
                               " === 'HOLD DEADMAN'", timeout=10_000)  # fmt: skip
        t0 = time.monotonic()
        page.keyboard.press("Escape")
        page.wait_for_function("document.getElementById('arming-state').textContent"
                               " === 'E-STOP'", timeout=2_000)  # fmt: skip
        page.wait_for_selector("#estop.active", timeout=2_000)
        seen = time.monotonic() - t0
        text = page.inner_text("#estop-countdown")
        assert text.startswith("E-STOP sent: landed onboard now, confirmed in "), text
        confirm = float(text.split("confirmed in ")[1].split(" s")[0])
        assert 2.0 < confirm <= 3.0, text
        assert "landed onboard now" in page.inner_text("#arming-why")
        assert seen < 0.6, f"the page said nothing for {seen:.2f} s"
        assert c.state()["estop"] == 0  # what the ground sees is still 3 s old
        c.wait_state(lambda s: s["estop"] == 1, timeout=5.0)  # then it comes down
        page.locator("#estop-countdown").wait_for(state="hidden", timeout=3_000)
        assert page.inner_text("#arming-state") == "E-STOP"
        page.click("#reset")
        page.click("#reset")  # (lifting a stop asks once more)
        page.wait_for_function("document.getElementById('estop-countdown').textContent"
                               ".startsWith('Reset sent')", timeout=2_000)  # fmt: skip
        text = page.inner_text("#estop-countdown")
        lands = float(text.split("lands in ")[1].split(" s")[0])
        confirm = float(text.split("confirmed in ")[1].split(" s")[0])
        assert 2.0 < lands <= 3.0 and 5.0 < confirm <= 6.0, text
        c.wait_state(lambda s: s["estop"] == 0, timeout=8.0)
        page.locator("#estop-countdown").wait_for(state="hidden", timeout=3_000)
        assert c.errors() == []
    finally:
        page.context.close()


@pytest.mark.wallclock(WALL)
def test_escape_stops_a_moving_arm_just_after_a_menu_change_and_from_a_text_field(browser, server):
    reset_home(server)
    a = open_page(browser, server)
    page = a.page
    try:
        # nothing can move: Escape just after a menu closes it, and stops nothing
        page.select_option("#plot-window", "30")
        page.keyboard.press("Escape")
        time.sleep(0.3)
        assert a.state()["estop"] == 0
        # driving: the same Escape, 0.3 s after a menu change, stops the arm
        a.let_go()  # (this page's frames reach the loop)
        _drive(a)
        page.select_option("#plot-window", "10")
        page.locator("#tips").click()
        time.sleep(0.3)
        page.keyboard.press("Escape")
        a.wait_state(lambda s: s["estop"] == 1 and stopped(s), timeout=1.0)
        a.pad((0, 0, 0, 0), [])
        reset_home(server)
        # driving, the focus in a text field: Escape stops too
        _drive(a)
        page.locator("#mark-note").click()
        page.keyboard.press("Escape")
        a.wait_state(lambda s: s["estop"] == 1 and stopped(s), timeout=1.0)
        a.pad((0, 0, 0, 0), [])
    finally:
        page.context.close()
    reset_home(server)


@pytest.mark.parametrize("size", [(1280, 800), (1600, 1000), (1920, 1080)])
def test_the_estop_and_the_arming_card_stay_in_view_whatever_the_column_scrolls_to(
    browser, server, size
):
    ctx = browser.new_context(viewport={"width": size[0], "height": size[1]})
    page = ctx.new_page()
    page.add_init_script(VIEW_OFF)
    try:
        Console(page, server).open()
        for card in (".card.recs", ".card.joints", ".card.modes", ".card.events"):
            page.locator(card).scroll_into_view_if_needed()
            page.evaluate("document.querySelector('.right').scrollBy(0, 5000)")
            for sel in ("#estop", "#arming"):
                box = page.locator(sel).bounding_box()
                assert box and box["y"] >= 0 and box["y"] + box["height"] <= size[1], (card, sel)
                hit = page.evaluate(
                    "([s, x, y]) => document.querySelector(s).contains("
                    "document.elementFromPoint(x, y))",
                    [sel, box["x"] + box["width"] / 2, box["y"] + box["height"] / 2],
                )
                assert hit, f"{sel} is covered after scrolling to {card} at {size}"
        assert page.evaluate("document.querySelector('.right').scrollTop") > 100  # it scrolled
    finally:
        ctx.close()
