"""The browser tests' own guard (conftest `_Chromium`): a Playwright call that would wait
for ever on a wedged Chromium fails at once when the watchdog kills it, and the next
test gets a Chromium launched again; a Playwright driver that died is started again."""

from __future__ import annotations

import threading
import time

import pytest
from playwright.sync_api import Error as PlaywrightError

from tests.browser.conftest import _Chromium


def test_a_killed_chromium_ends_a_waiting_call_and_is_launched_again(_playwright):
    chromium = _Chromium(_playwright)  # (one of its own, beside the suite's)
    try:
        first = chromium.healthy()
        assert chromium.pids, "the watchdog found no Chromium process to kill"
        page = first.new_page()
        threading.Timer(1.0, chromium.kill).start()
        t0 = time.monotonic()
        with pytest.raises(PlaywrightError, match="closed"):
            # (a call with no timeout of its own; were the kill to miss, it would
            # return after 15 s, and this test fail rather than hang)
            page.evaluate("new Promise((done) => setTimeout(done, 15000))")
        assert time.monotonic() - t0 < 10.0
        assert not first.is_connected()
        again = chromium.healthy()
        assert again is not first and again.is_connected()
        assert again.new_page().evaluate("1 + 1") == 2
    finally:
        chromium.close()


def test_a_dead_playwright_driver_is_started_again(_playwright):
    chromium = _Chromium(_playwright)
    try:
        first = chromium.healthy()
        node = _playwright.process()
        assert node is not None, "no Playwright driver process found to kill"
        node.kill()
        node.wait(10)
        with pytest.raises(PlaywrightError, match="closed"):
            first.new_page()
        again = chromium.healthy()
        assert _playwright.process() is not None
        assert _playwright.process().pid != node.pid
        assert again.new_page().evaluate("1 + 1") == 2
    finally:
        chromium.close()
