"""The phantom in a live console (SPEC §12): through a 2 s round trip it is one round
trip ahead of the state shown, re-synced at ≥ 10 Hz, within 0.5 mm of what then came
down, and its worker starts only once the link delays anything."""

from __future__ import annotations

import math
import time

import pytest

from tests.conftest import report
from tests.serve_util import console_app, pad_frame


@pytest.fixture(scope="module")
def console(tmp_path_factory):
    from fastapi.testclient import TestClient

    app = console_app(tmp_path_factory.mktemp("recordings"))
    with TestClient(app) as client:
        # nothing delayed yet: no phantom, no worker (checked once: a rerun reuses it)
        assert client.get("/api/health").json()["phantom"]["pid"] is None
        assert app.state.console.telemetry() is None or (
            app.state.console.telemetry().predicted is None
        )
        yield client, app.state.console


DRIVE_S = 7.0


def _release(ws, seq: int) -> int:
    """The stick and the deadman let go for 0.3 s (after a reset: the loop arms)."""
    for _ in range(30):
        ws.send_text(pad_frame(seq))
        seq += 1
        time.sleep(0.01)
    return seq


def _drive(ws, seconds: float, seq: int, t_from: float = 0.0) -> int:
    """The sticks on a smooth path (from `t_from` s into it) for `seconds`."""
    t0 = time.monotonic() - t_from
    while (t := time.monotonic() - t0) < t_from + seconds:
        axes = (0.6 * math.sin(1.3 * t), 0.5 * math.cos(0.9 * t), 0.0, 0.0)
        ws.send_text(pad_frame(seq, axes, deadman=True))
        seq += 1
        time.sleep(0.016)
    return seq


@pytest.mark.wallclock("a link of seconds and a phantom re-synced at 10 Hz, in wall-clock time")
# (beside the other worker's tests the band covered 0.8947 of 114 states, alone 1.0 of
# 173, in one suite run: a loaded ground's delays are more than its members draw)
@pytest.mark.alone
def test_the_phantom_runs_one_round_trip_ahead_and_foretells_what_comes_down(console):
    client, c = console
    r = client.put("/api/link", json={"up_s": 1.0, "down_s": 1.0})
    assert r.status_code == 200, r.text
    try:
        with client.websocket_connect("/ws") as ws:
            ws.receive_json()
            seq = _release(ws, 1)
            t0 = time.monotonic()
            r0 = client.get("/api/health").json()["phantom"]["resyncs"]
            # (7 s: the band is checked from its members' first re-syncs on, ~2 s in, and
            # a loaded machine's phantom steps fewer times: >100 states checked either way)
            seq = _drive(ws, DRIVE_S, seq)
            ahead = []  # (the phantom's last cycle may be late by one under load: a median)
            for i in range(9):
                seq = _drive(ws, 0.05, seq, t_from=DRIVE_S + 0.05 * i)
                tel = c.telemetry()
                if tel.predicted is not None:
                    ahead.append(tel.predicted["t_onboard"] - tel.t_onboard)
            health = client.get("/api/health").json()["phantom"]
            elapsed = time.monotonic() - t0
            _release(ws, seq)
        p, err = tel.predicted, tel.predict_err
        report("phantom_live", {"health": health, "err": err, "predicted": p})
        assert p is not None and set(p) >= {"t_onboard", "q_u1", "ee_u_x", "ee_l_y", "x_b"}
        assert sorted(ahead)[len(ahead) // 2] == pytest.approx(2.0, abs=0.1), ahead  # up + down
        assert health["active"] and health["error"] is None
        assert (health["resyncs"] - r0) / elapsed >= 8.0, health  # ~10 Hz
        assert err is not None and err["checked"] > 100, err
        assert err["tip_p95_mm"] <= 0.5 and err["x_b_p95_mm"] <= 0.05, err
        assert tel.state["ee_u_x"] != pytest.approx(p["ee_u_x"], abs=1e-3)  # it is ahead
        # the band (SPEC §12): its members re-synced in turn beside the twin; under `sc`
        # the noise reaches no arm, and all that is uncertain is when each input is taken
        # onboard (the uplink's lateness spreads ~2.5 ms): narrow, and covering
        assert health["band_members"] == 8 and health["member_resyncs"] >= 8, health
        assert 0.0 < health["ensemble_cpu_share"] <= 0.6, health
        assert health["uplink_late_spread_ms"][1] > 0.0, health
        band = p["band"]
        assert band["tip_mm"] is not None and 0.0 <= band["tip_mm"] <= 0.3, band
        assert band["x_b_mm"] is not None and band["x_b_mm"] >= 0.0, band
        assert err["band_checked"] > 100 and err["band_coverage"] >= 0.9, err
    finally:  # (once the arm is at rest: the page's release crosses the uplink)
        t_end = time.monotonic() + 10.0
        while client.put("/api/link", json={"up_s": 0.0, "down_s": 0.0}).status_code == 409:
            assert time.monotonic() < t_end, "the link could not be set direct again"
            time.sleep(0.2)
    # a direct link again: no phantom
    t_end = time.monotonic() + 2.0
    while c.telemetry().predicted is not None:
        assert time.monotonic() < t_end, "the phantom stayed after the link was set direct"
        time.sleep(0.05)


@pytest.mark.wallclock("a link of seconds and a phantom re-synced at 10 Hz, in wall-clock time")
def test_modes_changed_while_driving_are_foretold_from_the_tick_they_land(console):
    """Through a 2 s round trip the modes go from `sc` to `dls` mid-drive: they reach
    the robot 1 s later, and the phantom takes them then too, so what comes down stays
    as foretold (neither preset feeds the gauge's noise back: the prediction is exact
    but for reading the path between its points).  The PUT holds this test's pad for
    the second it waits for the loop's verdict: an outage of the input that the loop
    stops the arm for (staleness), and that the phantom foretells as well.  (Modes
    taken when sent, 9 mm; the outage not foretold, 40 mm.)"""
    client, c = console
    assert client.put("/api/modes", json={"preset": "sc"}).status_code == 200
    assert client.put("/api/link", json={"up_s": 1.0, "down_s": 1.0}).status_code == 200
    worst: list[float] = []
    try:
        with client.websocket_connect("/ws") as ws:
            ws.receive_json()
            seq = _drive(ws, 3.0, _release(ws, 1))
            r = client.put("/api/modes", json={"preset": "dls"})
            assert r.status_code == 200, r.text
            t_end = time.monotonic() + 3.5  # the change lands, and comes down a second on
            while time.monotonic() < t_end:
                seq = _drive(ws, 0.1, seq)
                err = c.telemetry().predict_err
                if err is not None:
                    worst.append(err["tip_mm"])
            _release(ws, seq)
        report("phantom_modes_live", {"newest_tip_mm": worst})
        assert len(worst) > 20
        assert max(worst) <= 0.5, " ".join(f"{w:.3f}" for w in worst)
    finally:
        t_end = time.monotonic() + 10.0
        while client.put("/api/link", json={"up_s": 0.0, "down_s": 0.0}).status_code == 409:
            assert time.monotonic() < t_end, "the link could not be set direct again"
            time.sleep(0.2)
        client.put("/api/modes", json={"preset": "sc"})
