"""The lease in two real pages: the watcher sees who drives and takes control with a
button; the former driver is told and its stick no longer moves the arm."""

from __future__ import annotations

import time

import pytest

from tests.browser.conftest import moving, open_page, reset_home, stopped

PULL = (0.0, 0.8, 0.0, 0.0)
# (the other way: a's pull may have folded the elbow to its 175° stop by the time b
# takes over, on a loaded machine, and a pull then moves nothing)
PUSH = (0.0, -0.8, 0.0, 0.0)
DEADMAN = 4


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
def test_a_watcher_takes_control_explicitly_and_the_driver_is_told(browser, server):
    reset_home(server)
    a = open_page(browser, server)
    a.pad((0, 0, 0, 0), [])
    time.sleep(0.2)
    a.pad(PULL, [DEADMAN])
    a.wait_state(moving)
    b = open_page(browser, server)  # its fake pad is idle: it watches
    try:
        b.page.wait_for_function(
            "document.querySelector('#role').textContent.startsWith('watching: page')"
        )
        assert a.page.locator("#role").inner_text().startswith("you drive")
        assert a.page.locator("#take").is_hidden()
        b.page.click("#take")
        a.page.locator(".alert", has_text="took control").wait_for(timeout=5_000)
        a.wait_state(stopped, timeout=2.0)  # a's pad still pulls: nothing moves
        time.sleep(0.3)
        assert stopped(a.state())
        b.page.wait_for_function(
            "document.querySelector('#role').textContent.startsWith('you drive')"
        )
        b.pad((0, 0, 0, 0), [])
        time.sleep(0.2)
        b.pad(PUSH, [DEADMAN])
        b.wait_state(moving)  # the new holder drives
        a.shot("lease-taken")
        assert a.errors() == [] and b.errors() == []
    finally:
        a.page.context.close()
        b.page.context.close()
        time.sleep(0.1)
