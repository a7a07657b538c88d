"""The space link panel in Chromium (SPEC §12): the link in force, changed from the
page while nobody drives, a bad value refused in place, the confirmed state's age."""

from __future__ import annotations

import time

import pytest

from tests.browser.conftest import FAKE_PAD, VIEW_2D, Console, linked_page, put_link, reset_home
from tests.conftest import SCREENSHOTS

pytestmark = pytest.mark.usefixtures("no_link_left")


def test_the_link_panel_changes_the_link_and_refuses_a_bad_value_in_place(console):
    c = console.open()
    page = c.page
    try:
        page.click("#link summary")
        page.wait_for_selector("#link-up_s")
        assert float(page.get_attribute("#link-up_s", "max")) == 30.0  # the server's bounds
        assert "none" in page.inner_text("#link-summary")
        assert page.evaluate(AHEAD)[0::2] == [0, False]  # in the room: nothing foretold
        page.fill("#link-up_s", "0.3")
        page.fill("#link-down_s", "0.2")
        page.click("#link-apply")
        page.wait_for_function("document.getElementById('link-summary').textContent"
                               ".includes('round trip 0.5 s')")  # fmt: skip
        assert c.server.get("/api/link") == {"up_s": 0.3, "down_s": 0.2, "jitter_s": 0.0,
                                             "loss": 0.0}  # fmt: skip
        page.wait_for_function("document.getElementById('link-age').textContent"
                               ".includes('0.2 s old')")  # fmt: skip
        page.fill("#link-loss", "7")
        page.click("#link-apply")
        page.wait_for_function("document.getElementById('link-error').textContent.length > 0")
        assert "loss" in page.inner_text("#link-error")
        assert page.input_value("#link-loss") == "0"  # the value in force, shown again
        assert c.server.get("/api/link")["loss"] == 0.0
        page.screenshot(
            path=str(SCREENSHOTS / "link-panel.png"), clip=page.locator("#link").bounding_box()
        )
    finally:
        c.server.send("PUT", "/api/link", {"up_s": 0.0, "down_s": 0.0})
    assert c.errors() == []


# The x_b plot's points past its newest confirmed sample: how many of the foretold
# series, how far past it the last one is (s), and whether that series is shown.
AHEAD = """() => {
  const p = window.trep.plots.defl, d = p.chart.data;
  const i = p.chart.series.findIndex((s) => s.label === 'x_b foretold');
  let k = d[0].length - 1;
  while (k > 0 && d[1][k] == null) k--;
  let n = 0;
  for (let j = k + 1; j < d[0].length; j++) if (d[i][j] != null) n++;
  return [n, d[0][d[0].length - 1] - d[0][k], p.chart.series[i].show];
}"""


# The band's points ahead on the x_b plot where the foretold x_b has one: [high, x,
# low] lists, whether the band's series are shown, and the y scale shown with them.
BAND = """() => {
  const p = window.trep.plots.defl, d = p.chart.data;
  const at = (label) => p.chart.series.findIndex((s) => s.label === label);
  const [x, hi, lo] = [at('x_b foretold'), at('band high'), at('band low')];
  const out = [[], [], [], p.chart.series[hi].show && p.chart.series[lo].show,
               [p.chart.scales.y.min, p.chart.scales.y.max]];
  for (let j = 0; j < d[0].length; j++) {
    if (d[x][j] != null && d[hi][j] != null && d[lo][j] != null && d[1][j] == null) {
      out[0].push(d[hi][j]); out[1].push(d[x][j]); out[2].push(d[lo][j]);
    }
  }
  return out;
}"""


@pytest.mark.wallclock("a real browser driven through a 1 s round trip in real time")
def test_the_phantom_is_drawn_ahead_of_the_state_shown_and_its_error_told(browser, server):
    """SPEC §12: through a delayed link the 2D view draws the phantom (translucent) in
    its band, the link panel says how far ahead it is, how well it foretold what came
    down and how wide its band is, and the x_b plot runs ahead inside the band."""
    c = linked_page(browser, server, 0.5, 0.5)
    page = c.page
    try:
        page.click("#link summary")
        c.pad((0.0, 0.0, 0.0, 0.0), [])
        time.sleep(0.8)  # the release crosses the uplink: the loop arms
        c.pad((0.5, -0.4, 0.0, 0.0), [4])
        page.wait_for_function("(window.trep.topView.phantomFrames || 0) > 10", timeout=15_000)
        page.wait_for_function(
            "document.getElementById('link-phantom').textContent.includes('foretold')",
            timeout=15_000,
        )
        c.wait_state(lambda s: abs(s["dq_cmd_u1"]) > 0.05, timeout=10.0)  # seen moving
        time.sleep(0.3)
        text = page.inner_text("#link-phantom")
        ahead = float(text.split("phantom (translucent): ")[1].split(" s ahead")[0])
        assert ahead == pytest.approx(1.0, abs=0.15), text
        # the phantom is where the arm will be: ahead of the confirmed tip while it moves
        last = page.evaluate("window.trep.last")
        p, s = last["predicted"], last["state"]
        assert abs(p["ee_u_x"] - s["ee_u_x"]) + abs(p["ee_u_y"] - s["ee_u_y"]) > 1e-3
        # the x_b plot runs on past the confirmed state with what the phantom foretold,
        # up to where the input lands: a round trip ahead
        n, lead, shown = page.evaluate(AHEAD)
        assert shown and n >= 10, (n, lead, shown)
        assert lead == pytest.approx(1.0, abs=0.15)
        # the band: ahead of "now" on the x_b plot, around what was foretold; in the 2D
        # view; told in the panel
        page.wait_for_function("(window.trep.topView.bandFrames || 0) > 5", timeout=10_000)
        hi, x, lo, shown_band, (y_min, y_max) = page.evaluate(BAND)
        assert shown_band and len(x) >= 10, (hi, x, lo)
        assert all(h >= v >= low for h, v, low in zip(hi, x, lo, strict=True)), (hi, x, lo)
        # "auto" fits what is foretold and its band too (#35: it stayed at ±0.2 mm)
        assert y_min <= min(lo) and y_max >= max(hi), (y_min, y_max, min(lo), max(hi))
        assert "band: tip ±" in page.inner_text("#link-band")
        page.screenshot(path=str(SCREENSHOTS / "phantom.png"))
        c.pad((0.0, 0.0, 0.0, 0.0), [])
    finally:
        page.context.close()
    assert c.errors() == []


# What the arming card and the alerts said, sampled every 25 ms from the page's start,
# and what each telemetry frame said of the loop's input (stale, whose it took).
SAID = """if (window === window.top) {
  window.__said = [];
  window.__tel = [];
  const Socket = window.WebSocket;
  window.WebSocket = class extends Socket {
    constructor(...args) {
      super(...args);
      this.addEventListener("message", (ev) => {
        const m = JSON.parse(ev.data);
        if (m.type === "telemetry" && m.status) {
          const st = m.status;
          window.__tel.push([performance.now(), st.stale === 1, st.input_seq, m.input_from, m.you]);
        }
      });
    }
  };
  setInterval(() => {
    const card = document.getElementById("arming-state"), al = document.getElementById("alerts");
    if (card && al && window.trep && window.trep.last) {
      const st = window.trep.last.status || {};
      window.__said.push([performance.now(), card.textContent, al.innerText, st.stale === 1]);
    }
  }, 25);
}"""


def own_stale_times(page) -> list[float]:
    """When a telemetry frame said the loop's input was stale and the input it had
    taken was this page's own (the ground's `input_from`, and a seq the page sent)."""
    tel = page.evaluate("window.__tel")
    sent = set(page.evaluate("[...window.trep.sent.keys()]"))
    return [t for t, stale, seq, whose, you in tel if stale and whose == you and seq in sent]


@pytest.mark.wallclock("a real browser through a 3 s round trip in real time")
def test_a_fresh_page_through_a_link_says_what_the_ground_knows_not_a_stale_alarm(browser, server):
    """#35 item 7: a page loaded through a 3 s round trip showed STALE and "stopped: no
    fresh input" (the state shown predates its input), and READY beside "deadman
    released" (the alerts read the 3-s-old deadman).  Now the onboard flag is said with
    its time while the page's input is still on its way, and the deadman and the arming
    are the ground's own (what it sends now)."""
    reset_home(server)
    assert put_link(server, 1.5, 1.5)["up_s"] == 1.5
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    page = ctx.new_page()
    page.add_init_script(FAKE_PAD)
    page.add_init_script(VIEW_2D)
    page.add_init_script(SAID)
    c = Console(page, server)
    try:
        c.open()
        page.wait_for_timeout(3500)  # past a round trip: the page's input is in the state
        early = page.evaluate("window.__said")
        assert early, "nothing sampled"
        assert any(s[3] for s in early), "the state shown was never stale: nothing tested"
        # STALE only where the loop had taken this page's own input and then went
        # without one for 100 ms (a busy page or ground, the staleness stop acting):
        # never from a state that predates the page's input
        stale_own = own_stale_times(page)
        told = [s for s in early if s[1] == "STALE" or "stopped: no fresh input" in s[2]]
        assert not [s for s in told if not any(t <= s[0] for t in stale_own)], early[:5]
        assert page.inner_text("#arming-state") == "HOLD DEADMAN"
        assert "deadman released" in page.inner_text("#alerts")
        # released once, then held: READY at once (the ground's lease is armed), and no
        # "deadman released" beside it while the old state comes down
        n = len(page.evaluate("window.__said"))
        c.pad((0.0, 0.0, 0.0, 0.0), [4])
        page.wait_for_function("document.getElementById('arming-state').textContent === 'READY'",
                               timeout=3_000)  # fmt: skip
        assert "lands onboard in 1.5 s" in page.inner_text("#arming-why")
        page.wait_for_timeout(3500)
        held = page.evaluate("window.__said")[n:]
        ready = [s for s in held if s[1] == "READY"]
        assert ready and not [s for s in ready if "deadman released" in s[2]], ready[:3]
        c.pad((0.0, 0.0, 0.0, 0.0), [])
    finally:
        ctx.close()
    assert c.errors() == []
