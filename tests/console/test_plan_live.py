"""Preview, then commit, through a 2 s round trip (SPEC §12): in preview the stick
moves nothing onboard; the plan's path and what it meets come from the twin, under
the modes in force and another preset; committed, it runs onboard within 1 mm of the
preview; a pushed base makes it abort itself; bad requests are refused and move
nothing."""

from __future__ import annotations

import math
import time

import pytest

from server.control.modes import presets_for
from server.merit import FOLLOWED_FRAC
from tests.conftest import report
from tests.serve_util import console_app, pad_frame, replay_of


@pytest.fixture(scope="module")
def linked(tmp_path_factory):
    from fastapi.testclient import TestClient

    app = console_app(tmp_path_factory.mktemp("recordings"), uplink_delay=1.0,
                      downlink_delay=1.0)  # fmt: skip
    with TestClient(app) as client:
        time.sleep(2.2)  # the ground has seen the robot (a round trip)
        yield client, app.state.console


def _onboard(console) -> dict:
    return console.control.inner.snapshot()


def _let_go(ws, seq: int, n: int = 20) -> int:
    for _ in range(n):
        ws.send_text(pad_frame(seq))
        seq += 1
        time.sleep(0.016)
    return seq


def _preview_a_drive(client, ws, seq: int, tolerance_mm: float = 5.0) -> int:
    r = client.post("/api/plan", json={"action": "preview", "tolerance_mm": tolerance_mm})
    assert r.status_code == 200 and r.json()["state"] == "preview", r.text
    t0 = time.monotonic()
    while (t := time.monotonic() - t0) < 1.5:
        ws.send_text(pad_frame(seq, (0.6 * math.sin(2 * t), -0.5, 0.0, 0.0), deadman=True))
        seq += 1
        time.sleep(0.016)
        assert abs(_onboard(client.app.state.console)["state"]["dq_cmd_u2"]) < 1e-9
    return _let_go(ws, seq)


def _follow(client, console, ws, seq: int, until=("done", "aborted"), timeout=10.0):
    t_end = time.monotonic() + timeout
    states = []
    while time.monotonic() < t_end:
        seq = _let_go(ws, seq, 3)
        st = console.telemetry().plan
        if not states or states[-1] != st["state"]:
            states.append(st["state"])
        if st["state"] in until:
            return states, st, seq
    raise AssertionError(f"the plan did not end: {states}")


def _rest(client) -> None:
    t_end = time.monotonic() + 10.0
    while any(abs(client.get("/api/state").json()[f"dq_cmd_{j}"]) > 1e-9
              for j in ("u1", "u2", "l1", "l2")):  # fmt: skip
        assert time.monotonic() < t_end, "the arm did not come to rest"
        time.sleep(0.1)


@pytest.mark.wallclock("a plan through a 2 s round trip, run in wall-clock time")
def test_a_previewed_plan_runs_onboard_within_a_millimetre_of_its_preview(linked):
    client, console = linked
    with client.websocket_connect("/ws") as ws:
        ws.receive_json()
        seq = _let_go(ws, 1, 30)
        seq = _preview_a_drive(client, ws, seq)
        plan = client.get("/api/plan").json()
        assert plan["state"] == "preview" and plan["frames"] > 20
        assert plan["duration_s"] > 1.5 and len(plan["path"]) > 150
        assert all(len(r) == 5 for r in plan["path"])  # [t, ee_u_x, ee_u_y, x_b, band mm]
        # (sc feeds no noise into motion: its band is as narrow as the input timing, 0)
        assert all(r[4] is not None and 0.0 <= r[4] < 0.1 for r in plan["path"][1:])
        xs = [r[1] for r in plan["path"]]
        assert max(xs) - min(xs) > 0.01  # the planned tip goes somewhere
        assert any(e["kind"] == "limit" for e in plan["events"])  # (its starts are limited)
        other = client.get("/api/plan?preset=dls").json()
        assert other["preset"] == "dls" and other["path"] != plan["path"]
        assert client.get("/api/plan?preset=nosuch").status_code == 422
        assert client.get("/api/plan?preset=redundant-vs").status_code == 422  # another model's
        # side by side: a row per preset, each its own path from the same state
        table = client.get("/api/plan/compare?presets=sc,dls,vs-upper").json()
        assert [r["preset"] for r in table] == ["sc", "dls", "vs-upper"], table
        assert table[1]["x_b_peak_mm"] == other["x_b_peak_mm"]
        assert table[0]["x_b_peak_mm"] == client.get("/api/plan?preset=sc").json()["x_b_peak_mm"]
        assert table[0]["events"]["limit"] >= 1 and len(table[0]["tip_end"]) == 2
        assert table[0]["tip_end"] != table[1]["tip_end"]
        everyone = client.get("/api/plan/compare").json()
        assert [r["preset"] for r in everyone] == list(presets_for(2))
        longest = max(r["tip_path_m"] for r in everyone)
        assert longest > 0.01 and all(r["followed"] == (r["tip_path_m"] >= FOLLOWED_FRAC * longest)
                                      for r in everyone), everyone  # fmt: skip
        # J⁻¹ cannot leave the stretched home: it stalls, and its quiet base is no merit
        jinv = next(r for r in everyone if r["preset"] == "jinv")
        assert jinv["events"]["stall"] >= 1 and not jinv["followed"], jinv
        for bad in ("sc,redundant-vs", "SC;rm", "sc," * 20 + "sc", ""):
            assert client.get("/api/plan/compare", params={"presets": bad}).status_code == 422
        r = client.post("/api/plan", json={"action": "commit"})
        assert r.status_code == 200 and r.json()["state"] == "sent", r.text
        states, _st, seq = _follow(client, console, ws, seq)
    assert states[:3] == ["sent", "running", "done"], states
    status = _onboard(console)["status"]
    dev = status["plan_dev_max_mm"]
    report("plan_executed", {"plan_dev_max_mm": dev, "duration_s": plan["duration_s"]})
    assert status["plan_dev_max_mm"] <= 1.0, status  # the executed tip vs the preview
    assert client.post("/api/plan", json={"action": "commit"}).status_code == 409  # used up


@pytest.mark.wallclock("a plan through a 2 s round trip, run in wall-clock time")
def test_a_pushed_base_aborts_the_plan_onboard_and_the_session_replays(linked, tmp_path):
    client, console = linked
    _rest(client)
    with client.websocket_connect("/ws") as ws:
        ws.receive_json()
        seq = _let_go(ws, 1, 30)
        seq = _preview_a_drive(client, ws, seq, tolerance_mm=0.1)
        assert client.post("/api/plan", json={"action": "commit"}).status_code == 200
        console.disturb(0.08, "test")  # lands with the plan: the base kicked mid-plan
        states, st, seq = _follow(client, console, ws, seq)
    report("plan_aborted", {"reason": st["reason"], "states": states})
    assert st["state"] == "aborted", (states, st)
    assert "left the planned path" in st["reason"] or "limit" in st["reason"], st
    events = client.get("/api/events").json()
    assert any(e["kind"] == "plan" and "aborted onboard" in e["text"] for e in events)
    _rest(client)  # it stopped by itself
    _replays_to_the_last_bit(client, console, tmp_path)


def test_bad_plan_requests_are_refused_with_the_reason_and_move_nothing(linked):
    client, console = linked
    for bad in ({"action": "go"}, {"action": "preview", "tolerance_mm": 0.0},
                {"action": "preview", "tolerance_mm": 51}, {"action": "preview",
                "tolerance_mm": "5"}, {"x": 1}, {}):  # fmt: skip
        r = client.post("/api/plan", json=bad)
        assert r.status_code == 422, (bad, r.text)
    r = client.post("/api/plan", content=b'{"action": "preview", "tolerance_mm": NaN}',
                    headers={"content-type": "application/json"})  # fmt: skip
    assert r.status_code == 422, r.text
    if console.plan.state == "preview":
        client.post("/api/plan", json={"action": "cancel"})
    r = client.post("/api/plan", json={"action": "commit"})
    assert r.status_code == 409 and "no plan to commit" in r.json()["detail"]
    assert client.post("/api/plan", json={"action": "cancel"}).status_code == 409
    assert console.plan.state in ("idle", "done", "aborted")


def _replays_to_the_last_bit(client, console, tmp_path) -> None:
    """The recording holds what the loop applied (the plans' frames, the abort's let
    go, the kick), so its replay through the preset gives every column again.  (In the
    test that made the session: under xdist a module's tests may run on two workers.)"""
    import numpy as np

    from server.signals import LOG_COLUMNS

    rec_id = console.recorder.status()["recording"]
    assert client.post("/api/control/restart").status_code == 200  # the session ends
    recorded, _path, replayed = replay_of(client, rec_id, tmp_path)
    assert len(replayed) == recorded.height
    for c in LOG_COLUMNS:
        np.testing.assert_array_equal(recorded[c].to_numpy().astype(float),
                                      replayed[:, LOG_COLUMNS.index(c)], err_msg=c)  # fmt: skip
    # the plans moved the arm (run alone, the aborted one moves it ~0.03 rad)
    assert np.ptp(recorded["q_u1"].to_numpy()) > 0.02
