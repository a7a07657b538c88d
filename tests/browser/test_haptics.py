"""Haptics (SPEC §6) in real Chromium with a fake pad whose vibrationActuator records
every effect: near a singularity, a latched mismatch, the base deflection, an e-stop;
the switch in the page; only the driving page rumbles."""

from __future__ import annotations

import time

import pytest

from tests.browser.conftest import moving, open_page, reset_home

PULL = (0.0, 0.8, 0.0, 0.0)
DEADMAN, ESTOP = 4, 1
WALL = "a real browser on a shared VM: a 100 ms stall makes input stale"

MAPPING = """async (cases) => {
  const { hapticEffect } = await import('/static/js/haptics.js');
  return cases.map(([s, opts]) => hapticEffect(s, opts));
}"""


@pytest.mark.wallclock(WALL)
def test_the_cues_map_the_state_to_the_two_motors(browser, server):
    page = open_page(browser, server)
    try:
        base = {"estop": 0, "deadman": 1, "det_j_u": 0.05, "mismatch_u": 0, "mismatch_l": 0,
                "x_b": 0.0}  # fmt: skip
        far, near, sing = dict(base), dict(base, det_j_u=0.004), dict(base, det_j_u=0.0)
        mism = dict(base, mismatch_u=1)
        defl = dict(base, x_b=0.0011)
        opts = {"detMax": 0.0625, "driving": True, "now": 0}
        out = page.page.evaluate(MAPPING, [
            [far, opts], [near, opts], [sing, opts], [mism, opts],
            [mism, {**opts, "now": 300}], [defl, opts], [defl, {**opts, "driving": False}],
            [dict(base, estop=1), {**opts, "estopEdge": True}], [dict(base, deadman=0), opts],
        ])  # fmt: skip
        assert out[0] is None  # far from a singularity, quiet base: nothing
        assert 0 < out[1]["weakMagnitude"] < out[2]["weakMagnitude"] <= 0.65  # rises
        assert out[1]["strongMagnitude"] == 0 and "singularity" in out[1]["cue"]
        assert out[3]["weakMagnitude"] == 0.8 and "mismatch" in out[3]["cue"]  # a pulse on
        assert out[4] is None  # ...and off: pulses
        assert out[5]["strongMagnitude"] == pytest.approx(0.5) and out[5]["cue"] == "deflection"
        assert out[6] is None  # a watcher's pad does not rumble
        assert out[7] == {"duration": 300, "weakMagnitude": 1.0, "strongMagnitude": 1.0,
                          "cue": "estop"}  # fmt: skip
        assert out[8] is None  # not driving (deadman let go), quiet: nothing
    finally:
        page.page.context.close()


@pytest.mark.wallclock(WALL)
def test_the_driving_pad_rumbles_near_a_singularity_and_once_hard_on_an_estop(browser, server):
    reset_home(server)
    a = open_page(browser, server)  # drives
    b = open_page(browser, server)  # watches: its pad never rumbles
    try:
        a.pad((0, 0, 0, 0), [])
        time.sleep(0.2)
        a.page.evaluate("window.__rumbles.length = 0")
        a.pad(PULL, [DEADMAN])  # from home (outstretched: det J = 0) into the workspace
        a.wait_state(moving)
        time.sleep(0.4)
        rumbles = a.page.evaluate("window.__rumbles")
        assert rumbles and all(r["type"] == "dual-rumble" for r in rumbles)
        assert max(r["weakMagnitude"] for r in rumbles) > 0.15  # near the singularity
        a.pad((0, 0, 0, 0), [ESTOP])
        a.wait_state(lambda s: s["estop"] == 1)
        time.sleep(0.3)
        hard = [r for r in a.page.evaluate("window.__rumbles") if r["strongMagnitude"] == 1.0]
        assert len(hard) == 1 and hard[0]["duration"] == 300  # one hard pulse
        assert b.page.evaluate("window.__rumbles") == []
        # switched off in the page: nothing more
        a.pad((0, 0, 0, 0), [])  # (B held would stop the arm again at once)
        time.sleep(0.1)
        reset_home(server)
        a.page.uncheck("#haptics-on")
        a.page.evaluate("window.__rumbles.length = 0")
        a.pad((0, 0, 0, 0), [])
        time.sleep(0.2)
        a.pad(PULL, [DEADMAN])
        a.wait_state(moving)
        time.sleep(0.3)
        assert a.page.evaluate("window.__rumbles") == []
        assert a.page.evaluate("localStorage.getItem('trep.haptics')") == "off"
        a.page.check("#haptics-on")
    finally:
        a.page.context.close()
        b.page.context.close()
    reset_home(server)
