"""The plots' controls (#24): the window length and the y scale, for every plot
together, and a recording overlaid on the live x_b and det J."""

from __future__ import annotations

import time

import pytest

from tests.browser.conftest import open_page, reset_home

X_SPAN = "(() => { const s = window.trep.plots.defl.chart.scales.x; return s.max - s.min; })()"
Y_RANGE = "(() => { const s = window.trep.plots.defl.chart.scales.y; return [s.min, s.max]; })()"


@pytest.mark.wallclock("the plots' window is wall-clock seconds of history")
def test_window_length_and_y_scale_change_every_plot(browser, server):
    reset_home(server)
    c = open_page(browser, server)
    page = c.page
    try:
        time.sleep(7.0)  # more than 5 s of history
        assert page.evaluate(X_SPAN) > 6.0
        page.select_option("#plot-window", "5")
        page.wait_for_function(f"{X_SPAN} <= 5.05", timeout=5_000)
        page.select_option("#plot-window", "60")
        page.wait_for_function(f"{X_SPAN} > 6.0", timeout=5_000)  # all it holds, up to 60 s
        # locked: the range shown now stays while the base swings beyond it
        page.select_option("#plot-y", "locked")
        locked = page.evaluate(Y_RANGE)
        c.pad((0.0, 0.0, 0.0, 0.0), [])
        time.sleep(0.3)
        c.pad((0.8, 0.6, 0.0, 0.0), [4])  # (in and across: sideways alone stalls at home)
        c.wait_state(lambda s: abs(s["x_b"]) > 5e-4, timeout=5.0)
        c.pad((0.0, 0.0, 0.0, 0.0), [])
        time.sleep(0.5)
        assert page.evaluate(Y_RANGE) == locked
        page.select_option("#plot-y", "auto")
        page.wait_for_function(f"{Y_RANGE}[1] > {locked[1]} + 0.2", timeout=5_000)
        assert not c.errors(), c.errors()
    finally:
        page.context.close()


def test_a_recording_is_overlaid_on_the_live_plots(browser, server):
    reset_home(server)
    server.post("/api/recordings/split")  # a finished recording to overlay
    done = next(r for r in server.get("/api/recordings") if not r["active"])
    c = open_page(browser, server)
    page = c.page
    try:
        assert not page.evaluate("window.trep.plots.defl.chart.series[3].show")
        page.focus("#plot-overlay")
        page.wait_for_selector(f"#plot-overlay option[value='{done['id']}']", state="attached",
                               timeout=5_000)  # fmt: skip
        page.select_option("#plot-overlay", done["id"])
        page.wait_for_function("window.trep.overlay && window.trep.overlay.t.length > 10",
                               timeout=10_000)  # fmt: skip
        assert "from now" in page.inner_text("#plot-overlay-note")
        page.wait_for_function(
            "window.trep.plots.defl.chart.series[3].show && "
            "window.trep.plots.defl.chart.data[3].some((v) => v !== null && !Number.isNaN(v))",
            timeout=10_000,
        )
        page.select_option("#plot-overlay", "")
        page.wait_for_function("!window.trep.plots.defl.chart.series[3].show", timeout=5_000)
        assert not c.errors(), c.errors()
    finally:
        page.context.close()


# A plot of the page's own module on a card of its own: 3 s of x_b within ±0.05 mm,
# then (ahead of "now") a foretold series out to `peak`; its y scale after a redraw.
AUTO_FITS = """async (peak) => {
  const { LivePlot } = await import('/static/js/plots.js');
  const el = document.createElement('div');
  el.style.width = '400px';
  document.body.appendChild(el);
  const p = new LivePlot(el, [{ label: 'x_b', color: '#111' }, { label: 'ahead', color: '#333' },
                              { label: 'hi', color: '#999' }, { label: 'lo', color: '#999' }],
                         { span: 0.2, bands: [['hi', 'lo', 'rgba(0,0,0,.1)']] });
  for (let i = 0; i < 180; i++) p.push(i / 60, [0.05 * Math.sin(i / 9), null, null, null]);
  p.setAhead('ahead', [[3.5, peak], [4.0, -peak / 2]]);
  p.setAhead('hi', [[3.5, peak + 0.3], [4.0, 0.1]], null);
  p.setAhead('lo', [[3.5, peak - 0.3], [4.0, -peak]], null);
  p.redraw();
  await new Promise((r) => requestAnimationFrame(() => setTimeout(r, 0)));  // (uPlot commits)
  const y = p.chart.scales.y;
  el.remove();
  return [y.min, y.max];
}"""


def test_auto_scale_fits_the_foretold_part_and_its_band(browser, server):
    """#35: through the link the x_b plot's "auto" scale stayed at ±0.2 mm through a
    drive whose base peak was 1.49 mm: auto means every shown series fits, the part
    ahead of "now" too; where the data are small the least span stays."""
    c = open_page(browser, server)
    page = c.page
    try:
        lo, hi = page.evaluate(AUTO_FITS, 1.49)
        assert hi >= 1.49 + 0.3 and lo <= -1.49, (lo, hi)
        lo, hi = page.evaluate(AUTO_FITS, 0.1)
        assert (lo, hi) == (-0.2, 0.4), (lo, hi)  # (±span, and the band's 0.4 above)
        assert not c.errors(), c.errors()
    finally:
        page.context.close()
