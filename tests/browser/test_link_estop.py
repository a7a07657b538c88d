"""The travelling e-stop's countdown in Chromium (`--link-estop delayed`, SPEC §12): the
page says when the stop lands onboard, then shows the arms stopped."""

from __future__ import annotations

import pytest

from tests.conftest import SCREENSHOTS
from tests.serve_util import ServerProcess


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = ServerProcess(tmp_path_factory.mktemp("serve") / "serve.log", 300, "--uplink-delay",
                        "2", "--downlink-delay", "0.2", "--link-estop", "delayed")  # fmt: skip
    srv.wait_healthy()
    yield srv
    srv.stop()


@pytest.mark.wallclock("a stop travelling a 2 s uplink, watched in real time")
def test_the_page_counts_down_to_the_travelling_stop_and_then_shows_it(console):
    c = console.open()
    page = c.page
    assert "travels the uplink" in page.inner_text("#estop-help")  # not "at once"
    page.click("#estop")
    box = page.locator("#estop-countdown")
    # (the fixture's reset may still be on its way up too: the stop's line is first)
    page.wait_for_function("document.getElementById('estop-countdown').textContent"
                           ".startsWith('E-STOP sent')", timeout=5_000)  # fmt: skip
    text = box.inner_text()
    left = float(text.split("lands in ")[1].split(" s")[0])
    assert 0.5 < left <= 2.0 and "training" in text, text
    page.screenshot(path=str(SCREENSHOTS / "estop-countdown.png"),
                    clip=page.locator("#estop").locator("..").bounding_box())  # fmt: skip
    assert c.state()["estop"] == 0  # on its way: the arms not yet told
    box.wait_for(state="hidden", timeout=5_000)
    page.wait_for_function("window.trep.last.state && window.trep.last.state.estop === 1",
                           timeout=5_000)  # fmt: skip
    # (the readouts are written up to 20 times a second, after the message: not at once)
    page.wait_for_function("document.getElementById('estop').classList.contains('active')",
                           timeout=5_000)  # fmt: skip
    assert page.locator("#estop").get_attribute("class").split().count("active") == 1
    assert c.errors() == []
