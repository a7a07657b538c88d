"""The console on the hardware backend (against the emulator) in headless Chromium:
it names the plant and its link figures, and shows a dead box as a fault."""

from __future__ import annotations

import os
import signal

import pytest

from tests.browser.conftest import FAKE_PAD, VIEW_OFF, Console
from tests.plant.test_hardware_e2e import hardware_rig


@pytest.fixture
def hw_server(tmp_path):
    with hardware_rig(tmp_path) as pair:
        yield pair


@pytest.mark.wallclock("a real browser on a shared VM: a 100 ms stall makes input stale")
def test_the_console_shows_the_hardware_link_and_a_dead_box(browser, hw_server):
    emu, srv = hw_server
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    page = ctx.new_page()
    page.add_init_script(FAKE_PAD)
    page.add_init_script(VIEW_OFF)  # the emulator needs the CPU more than the view does
    c = Console(page, srv).open()
    try:
        page.wait_for_function(
            "document.querySelector('#plant').textContent.startsWith('hardware · lost')"
        )
        os.killpg(emu.proc.pid, signal.SIGSTOP)
        try:
            alert = page.locator(".alert.bad", has_text="PLANT FAULT: I/O box silent")
            alert.wait_for(timeout=5_000)
            c.shot("hardware-fault")
        finally:
            os.killpg(emu.proc.pid, signal.SIGCONT)
        assert "press Reset" in alert.inner_text()
        page.click("#reset")  # a fault holds like an e-stop: lifting it asks once more
        page.click("#reset")
        alert.wait_for(state="detached", timeout=5_000)
        assert c.errors() == [], c.errors()
    finally:
        ctx.close()
