"""The console in a real headless Chromium with a faked gamepad (SPEC §5, §6, §10)."""

from __future__ import annotations

import time

import pytest

from tests.browser.conftest import CANVAS_MS, VIEW_ON, moving, stopped
from tests.conftest import report

PULL = (0.0, 0.8, 0.0, 0.0)  # left stick down: upper tip toward the base
DEADMAN, ESTOP = 4, 1


def _drive(c) -> dict:
    c.let_go()  # deadman let go once (arms the loop after a reset)
    c.pad(PULL, [DEADMAN])
    s, _ = c.wait_state(moving)
    return s


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
def test_page_loads_without_console_errors_and_shows_the_3d_view(console, server):
    console.page.add_init_script(VIEW_ON)
    c = console.open()
    frame = c.page.frame_locator("#view")
    frame.locator("canvas").first.wait_for(timeout=CANVAS_MS)
    time.sleep(2.0)
    loop_text = c.page.locator("#loop-text").inner_text()  # "1000 Hz · overruns …"
    hz = float(loop_text.split(" Hz")[0])
    assert abs(hz - 1000) <= 20, loop_text  # late ticks are caught up: ±, not exactly 1000
    assert "Fake pad" in c.page.locator("#pad-status").inner_text()
    c.shot("loaded")
    assert c.errors() == [], c.errors()
    assert server.get("/api/health")["clients"] >= 1


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
def test_deadman_and_stick_move_the_arm_and_releasing_the_deadman_stops_it(console):
    c = console.open()
    c.pad(PULL, [])  # stick pushed, no deadman: nothing moves
    time.sleep(0.3)
    assert stopped(c.state())
    s0 = _drive(c)
    time.sleep(0.5)
    s1 = c.state()
    assert s1["q_u2"] > s0["q_u2"] + 0.1 and s1["deadman"] == 1
    assert c.page.locator("#deadman.on").count() == 1
    c.shot("driving")
    c.pad(PULL, [])  # deadman released, stick still pushed
    _, dt = c.wait_state(stopped, timeout=1.0)
    assert dt < 0.2
    assert c.errors() == []


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
def test_closing_the_page_while_driving_stops_the_arm_quickly(console):
    c = console.open()
    _drive(c)
    t0 = time.monotonic()
    c.page.close()
    _, _ = c.wait_state(stopped, timeout=2.0, poll=0.002)
    elapsed = time.monotonic() - t0
    report("browser-close-stop", {"seconds_to_zero_command": elapsed})
    assert elapsed <= 0.5  # released at once (59 ms measured); the VM can stall


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
def test_switching_a_preset_in_the_ui_changes_api_modes_and_refusals_are_shown(console, server):
    c = console.open()
    c.page.select_option("#preset", "vs-lower")
    t0 = time.monotonic()
    while server.get("/api/modes")["preset"] != "vs-lower":
        assert time.monotonic() - t0 < 3.0, "preset not applied"
        time.sleep(0.05)
    assert server.get("/api/modes")["config"]["lower"]["role"] == "suppress"
    c.page.wait_for_function(
        "document.getElementById('preset-help').textContent.includes('suppresses vibration')"
    )
    # a combination that cannot work is refused, with the reason on screen
    c.page.select_option('[data-key="upper.vs"]', "released")
    c.page.wait_for_function("document.getElementById('modes-error').textContent.length > 0")
    assert "only one arm may suppress" in c.page.locator("#modes-error").inner_text()
    assert server.get("/api/modes")["config"]["upper"]["vs"] == "off"
    c.shot("modes-refused")
    c.page.select_option("#preset", "sc")
    c.page.wait_for_function("document.getElementById('modes-error').textContent === ''")


def test_the_forms_bounds_are_the_controllers_declaration(console, server):
    """Every numeric field of the modes panel takes its bounds from the served schema
    (the pydantic field), none from the page."""
    schema = server.get("/api/modes/schema")
    c = console.open()
    c.page.wait_for_function("document.querySelector('[data-key=\"vs.gain\"]').max !== ''")
    fields = c.page.eval_on_selector_all(
        "[data-type=number]", "els => els.map(e => [e.dataset.key, e.min, e.max])"
    )
    assert len(fields) >= 4
    for key, lo, hi in fields:
        section, name = key.split(".")
        ref = schema["properties"][section]["$ref"].split("/")[-1]
        f = schema["$defs"][ref]["properties"][name]
        f = next((x for x in f.get("anyOf", []) if x.get("type") == "number"), f)
        assert float(lo) == f.get("minimum", f.get("exclusiveMinimum")), key
        assert float(hi) == f.get("maximum", f.get("exclusiveMaximum")), key


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
def test_estop_button_and_escape_stop_the_arm_until_reset(console):
    c = console.open()
    _drive(c)
    c.page.click("#estop")
    _, dt = c.wait_state(lambda s: s["estop"] == 1 and stopped(s), timeout=1.0)
    assert dt < 0.1
    time.sleep(0.3)  # still driving the stick: nothing moves
    assert stopped(c.state()) and c.state()["estop"] == 1
    c.page.wait_for_selector(".alert.bad:has-text('EMERGENCY STOP')")
    c.shot("estop")
    # (when each click reached the page: a slow host can hold one back past the window)
    c.page.evaluate("""() => { window.__resets = [];
        document.getElementById('reset').addEventListener('click',
            () => window.__resets.push(performance.now()), true); }""")
    c.page.click("#reset")  # lifting an e-stop asks once more
    assert "Click again" in c.page.locator("#reset").inner_text()
    time.sleep(0.2)
    assert c.state()["estop"] == 1  # one click lifts nothing
    c.page.click("#reset")
    gap_ms = c.page.evaluate("window.__resets[1] - window.__resets[0]")
    if gap_ms > 3000:  # past the window: the page asks again and lifts nothing, as it should
        assert "Click again" in c.page.locator("#reset").inner_text(), gap_ms
        assert c.state()["estop"] == 1, gap_ms
        c.page.click("#reset")
    try:
        c.wait_state(lambda s: s["estop"] == 0, timeout=1.0)
    except AssertionError as exc:  # (what the page saw, for the one who reads the failure)
        seen = c.page.evaluate("[window.__resets, document.getElementById('reset').textContent]")
        raise AssertionError(f"{exc}\nthe page's clicks and button: {seen}") from None
    c.page.wait_for_selector(".alert.info:has-text('homing')")
    c.wait_state(lambda s: s["homing"] == 0, timeout=15.0)  # home, through the loop
    assert stopped(c.state())  # the held stick does not move it after the reset
    _drive(c)
    c.page.keyboard.press("Escape")
    c.wait_state(lambda s: s["estop"] == 1 and stopped(s), timeout=1.0)
    c.page.click("#reset")
    c.page.click("#reset")
    c.wait_state(lambda s: s["estop"] == 0 and s["homing"] == 0, timeout=15.0)


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
def test_pad_estop_button_stops_the_arm(console):
    c = console.open()
    _drive(c)
    c.pad(PULL, [DEADMAN, ESTOP])
    c.wait_state(lambda s: s["estop"] == 1 and stopped(s), timeout=1.0)


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
def test_unplugged_pad_stops_the_arm_and_keyboard_fallback_drives(console):
    c = console.open()
    _drive(c)
    c.page.evaluate("window.__unplug()")
    c.wait_state(stopped, timeout=1.0)
    c.page.wait_for_function(
        "document.getElementById('pad-status').textContent.startsWith('No gamepad')"
    )
    c.page.locator("body").click(position={"x": 700, "y": 880})
    c.page.keyboard.down("Space")
    c.page.keyboard.down("s")
    s, _ = c.wait_state(moving, timeout=2.0)
    assert s["cmd_u_y"] < 0  # S (stick down) = tip toward the base
    c.page.keyboard.up("Space")
    c.wait_state(stopped, timeout=1.0)
    c.page.keyboard.up("s")


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
def test_frames_held_back_leave_the_pad_input_flowing_and_the_arm_armed(console):
    """The compositor held a page's frames back for seconds while the 3D view was drawn
    in software (#24): the pad's input must not wait for them."""
    c = console.open()
    _drive(c)
    c.page.evaluate("window.requestAnimationFrame = () => 0")  # no more frames; timers run
    t_end = time.monotonic() + 2.5
    while time.monotonic() < t_end:
        s = c.state()
        assert s["status"]["stale"] == 0 and s["deadman"] == 1, s["status"]
        time.sleep(0.05)
    c.pad((0, 0, 0, 0), [DEADMAN])  # a new input still reaches the loop: the arm stops
    s, _ = c.wait_state(stopped, timeout=1.0)
    assert s["status"]["armed"] == 1  # and it was not disarmed: it drives on at once
    c.pad(PULL, [DEADMAN])
    c.wait_state(moving, timeout=1.0)
    c.pad((0, 0, 0, 0), [])


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
def test_hidden_tab_goes_stale_and_the_console_says_why(console):
    c = console.open()
    _drive(c)
    # The page hidden, as a tab put behind another (no more animation frames either):
    # it sends nothing more.
    c.page.evaluate("""() => { Object.defineProperty(document, "hidden", { get: () => true });
                               window.requestAnimationFrame = () => 0; }""")
    _, dt = c.wait_state(lambda s: s["status"]["stale"] == 1 and stopped(s), timeout=1.0)
    # The staleness limit, counted from the last frame: one already scheduled still runs
    # after the swap (software-rendered frames come up to ~50 ms apart here), plus the
    # 10 ms poll.  The command is zeroed in the same tick as stale is raised.
    assert dt < 0.5  # functional: timing figures are `trep bench`'s (the VM stalls)
    c.page.wait_for_selector(".alert:has-text('no fresh input')")
