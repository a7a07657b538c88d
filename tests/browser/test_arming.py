"""One arming state, large, with its reason (issue: "will the arm move if I push the
stick?"), and operator names on the lease, typed once and kept per browser."""

from __future__ import annotations

import time

import pytest

from tests.browser.conftest import moving, open_page, reset_home

PULL = (0.0, 0.8, 0.0, 0.0)
DEADMAN, ESTOP = 4, 1
WALL = "a real browser on a shared VM: a 100 ms stall makes input stale"


def _arming(page) -> str:
    return page.page.locator("#arming-state").inner_text()


def _wait(page, name: str, timeout: float = 3.0) -> None:
    page.page.wait_for_function(
        f"document.getElementById('arming-state').textContent === {name!r}", timeout=timeout * 1e3
    )


@pytest.mark.wallclock(WALL)
def test_the_arming_state_answers_will_it_move_with_its_reason(browser, server):
    reset_home(server)
    a = open_page(browser, server)
    b = None
    try:
        _wait(a, "HOLD DEADMAN")  # a pad, nothing held
        a.pad(PULL, [DEADMAN])
        _wait(a, "READY")
        a.wait_state(moving)
        server.post("/api/reset")  # held through a reset and the travel home...
        _wait(a, "HOMING")
        _wait(a, "RELEASE ONCE TO ARM", timeout=15.0)  # ...it must be let go once
        assert "let go of the deadman" in a.page.locator("#arming-why").inner_text()
        a.pad((0, 0, 0, 0), [])
        _wait(a, "HOLD DEADMAN")
        a.pad(PULL, [DEADMAN])
        _wait(a, "READY")
        a.wait_state(moving)
        a.page.locator("#op-name").fill("Ayaka")
        a.page.locator("#op-name").press("Enter")
        b = open_page(browser, server)
        _wait(b, "WATCHING", timeout=8.0)  # (a second page loading on 2 cores)
        assert "Ayaka drives" in b.page.locator("#arming-why").inner_text()
        b.page.wait_for_function("document.getElementById('role').textContent"
                                 ".includes('Ayaka drives')")  # fmt: skip
        a.pad((0, 0, 0, 0), [ESTOP])
        _wait(a, "E-STOP")
        _wait(b, "E-STOP")
        b.page.context.close()  # (an idle watcher's pad would take a lapsed lease)
        b = None
        a.pad((0, 0, 0, 0), [])
        time.sleep(0.2)  # (B still held would stop the arms again at once)
        server.post("/api/reset")
        _wait(a, "HOMING", timeout=2.0)
        reset_home(server)
        a.page.locator("#op-name").focus()
        a.page.evaluate("window.__unplug()")  # the keyboard now: it types into the field
        _wait(a, "KEYS GO TO A FIELD")
        a.page.keyboard.press("Escape")  # leaves the field, no e-stop
        time.sleep(0.2)
        assert a.state()["estop"] == 0
        assert _arming(a) != "KEYS GO TO A FIELD"
        a.shot("arming")
        # the name is kept by the browser: a reload sends it again
        a.page.reload()
        a.page.wait_for_function("document.getElementById('op-name').value === 'Ayaka'")
    finally:
        a.page.context.close()
        if b is not None:
            b.page.context.close()
    reset_home(server)
