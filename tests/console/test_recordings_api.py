"""Recordings through the HTTP API with the real control process: a driven session is
recorded tick for tick, downloads as MCAP and CSV, replays to the same trajectory,
and no id reaches outside the recordings folder."""

from __future__ import annotations

import io
import json
import time

import numpy as np
import polars as pl
import pytest
from fastapi.testclient import TestClient
from mcap.reader import make_reader

from server.cli import main
from server.console.app import create_app
from server.console.settings import Settings
from server.signals import LOG_COLUMNS
from tests.conftest import report
from tests.serve_util import drive, free_port, job_done, pad_frame, replay_of


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """A console whose first session is driven (released, a stick push, released) and
    then ended by a restart of the control process."""
    root = tmp_path_factory.mktemp("recordings")
    app = create_app(
        Settings(port=free_port(), viser_port=free_port(), recordings=root), scene=False
    )
    with TestClient(app) as client:
        with client.websocket_connect("/ws") as ws:
            json.loads(ws.receive_text())
            seq = drive(ws.send_text, 1, 0.3)  # released first: arms the loop
            seq = drive(ws.send_text, seq, 1.0, (0.0, -0.9, 0.0, 0.0), deadman=True)
            # the session's own events, which a replay applies at their ticks (SPEC §7)
            assert client.put("/api/modes", json={"preset": "reactionless-dual"}).is_success
            seq = drive(ws.send_text, seq, 0.8, (0.7, 0.4, 0.0, 0.0), deadman=True)
            ws.send_text(json.dumps({"type": "estop"}))
            seq = drive(ws.send_text, seq, 0.3, (0.7, 0.4, 0.0, 0.0), deadman=True)
            assert client.post("/api/reset").is_success  # the arms travel home...
            seq = drive(ws.send_text, seq, 0.3)
            t_end = time.monotonic() + 15.0
            while client.get("/api/state").json()["homing"] and time.monotonic() < t_end:
                seq = drive(ws.send_text, seq, 0.1)
            assert client.get("/api/state").json()["homing"] == 0, "not home in 15 s"
            seq = drive(ws.send_text, seq, 0.6, (-0.5, 0.0, 0.0, 0.0), deadman=True)
            seq = drive(ws.send_text, seq, 0.5)
            sent = seq - 1
        time.sleep(0.1)
        first = client.get("/api/recordings").json()
        assert len(first) == 1 and first[0]["active"]
        assert client.post("/api/control/restart").status_code == 200
        yield client, root, first[0]["id"], sent


def test_a_driven_session_is_listed_with_the_spec_fields(session):
    client, _root, rec_id, _sent = session
    items = {r["id"]: r for r in client.get("/api/recordings").json()}
    assert len(items) == 2  # the ended session and the one the restart began
    rec = items[rec_id]
    for key in ("id", "name", "started", "duration_s", "active", "size"):
        assert key in rec
    assert rec["active"] is False and rec["duration_s"] > 2.5 and rec["size"] > 1e5
    gb_per_hour = rec["size"] / rec["duration_s"] * 3600 / 1e9  # ticks, events and meta
    report("recording_size", {"bytes": rec["size"], "duration_s": rec["duration_s"],
                              "gb_per_hour": gb_per_hour})  # fmt: skip
    assert gb_per_hour <= 0.6  # SPEC §7 (was 2.1 raw)
    assert [r for r in items.values() if r["active"]]  # recording again, at once


def test_mcap_round_trip_schemas_channels_and_one_message_per_tick(session, tmp_path):
    client, _root, rec_id, sent = session
    ticks = client.get(f"/api/recordings/{rec_id}").json()["ticks"]
    r = client.get(f"/api/recordings/{rec_id}.mcap")
    assert r.status_code == 200
    assert f"trep-{rec_id}.mcap" in r.headers["content-disposition"]
    reader = make_reader(io.BytesIO(r.content))
    summary = reader.get_summary()
    by_topic = {c.topic: c for c in summary.channels.values()}
    assert {"/state", "/input", "/modes", "/events"} <= set(by_topic)
    for ch in by_topic.values():  # JSON schemas, Foxglove's protobuf ones for the 3D channels
        want = "protobuf" if ch.topic in ("/tf", "/scene") else "jsonschema"
        assert summary.schemas[ch.schema_id].encoding == want, ch.topic
    counts = summary.statistics.channel_message_counts
    assert counts[by_topic["/state"].id] == ticks
    assert counts[by_topic["/input"].id] == sent  # every frame as received, none dropped
    inputs = [json.loads(m.data) for _s, _c, m in reader.iter_messages(topics=["/input"])]
    assert [i["seq"] for i in inputs] == list(range(1, sent + 1))
    report(
        "recording_round_trip",
        {"ticks": ticks, "input_messages": sent, "mcap_bytes": len(r.content)},
    )


def test_csv_round_trip_has_every_tick_at_full_rate(session):
    client, _root, rec_id, _sent = session
    ticks = client.get(f"/api/recordings/{rec_id}").json()["ticks"]
    r = client.get(f"/api/recordings/{rec_id}.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    frame = pl.read_csv(io.BytesIO(r.content))
    assert frame.columns == list(LOG_COLUMNS)
    assert frame.height == ticks
    assert np.allclose(np.diff(frame["t"].to_numpy()), 0.001)
    assert frame["deadman"].max() == 1 and np.abs(frame["dq_u2"].to_numpy()).max() > 0.1


def test_replaying_the_recording_through_its_preset_reproduces_the_trajectory(session, tmp_path):
    client, _root, rec_id, _sent = session
    recorded, path, replayed = replay_of(client, rec_id, tmp_path)
    assert len(replayed) == recorded.height
    # One tick function for the loop and every replay: equal by construction, every
    # column, to the last bit (the columns that may be NaN compared as NaN).
    worst = {}
    for c in LOG_COLUMNS:
        a = recorded[c].to_numpy().astype(float)
        b = replayed[:, LOG_COLUMNS.index(c)]
        np.testing.assert_array_equal(a, b, err_msg=c)
        worst[c] = float(np.max(np.abs(a - b)))
    assert np.ptp(recorded["q_u2"].to_numpy()) > 0.1  # the arm really moved
    assert recorded["estop"].max() == 1 and recorded["homing"].max() == 1  # its events
    assert recorded["ee_l_x"].n_unique() > 1  # the lower arm compensated (the mode change)
    # The input alone, without the session's events, departs from what happened.
    alone = tmp_path / "alone.csv"
    assert main(["replay", str(path), "--events", "ignore", "--preset", "sc", "--out",
                 str(alone), "-q"]) == 0  # fmt: skip
    other = pl.read_csv(alone)
    q = [f"q_{j}" for j in ("u1", "u2", "l1", "l2")]
    departs = float(np.abs(other.select(q).to_numpy() - recorded.select(q).to_numpy()).max())
    assert departs > 0.05
    report("recording_replay_reproduction", {**worst, "events_ignored_max_dq_rad": departs})


def test_replaying_a_bad_mcap_names_the_file_and_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "broken.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\0" * 64)
    out = tmp_path / "o.csv"
    assert main(["replay", str(bad), "--preset", "sc", "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert "broken.mcap" in err and "not a TREP recording" in err
    assert not out.exists()


@pytest.mark.parametrize(
    "path",
    [
        "/api/recordings/..%2F..%2Fetc%2Fpasswd.csv",
        "/api/recordings/%2e%2e.csv",
        "/api/recordings/..%252F..%252Fetc.mcap",
        "/api/recordings/%2Fetc%2Fpasswd.csv",
        "/api/recordings/20261213-120000-abcd%00.csv",
        "/api/recordings/nothere.mcap",
        "/api/recordings/20991231-235959-0000.csv",
        "/api/recordings/..",
    ],
)
def test_download_ids_cannot_leave_the_recordings_folder(session, path):
    client, _root, _id, _sent = session
    r = client.get(path)
    assert 400 <= r.status_code < 500, (path, r.status_code)
    assert "root:" not in r.text


def test_a_symlinked_recording_outside_the_folder_is_not_served(session, tmp_path):
    client, root, _id, _sent = session
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "meta.json").write_text(json.dumps({"id": "x", "name": "x", "started": "x"}))
    (outside / "ticks.trz").write_bytes(b"\0" * 8000)
    (root / "20261213-120000-beef").symlink_to(outside)
    r = client.get("/api/recordings/20261213-120000-beef.csv")
    assert r.status_code == 404 and "no recording" in r.json()["detail"]
    assert "20261213-120000-beef" not in [i["id"] for i in client.get("/api/recordings").json()]


def test_rename_and_bad_names(session):
    client, _root, rec_id, _sent = session
    r = client.patch(f"/api/recordings/{rec_id}", json={"name": "vs-upper, run 2"})
    assert r.status_code == 200 and r.json()["name"] == "vs-upper, run 2"
    assert client.get(f"/api/recordings/{rec_id}").json()["name"] == "vs-upper, run 2"
    assert client.patch(f"/api/recordings/{rec_id}", json={"name": ""}).status_code == 422
    assert client.patch(f"/api/recordings/{rec_id}", json={"name": "a\nb"}).status_code == 422
    assert client.patch(f"/api/recordings/{rec_id}", json={"title": "x"}).status_code == 422


def test_deleting_the_active_recording_is_refused_with_a_message(session):
    client, _root, _id, _sent = session
    active = next(r for r in client.get("/api/recordings").json() if r["active"])
    r = client.delete(f"/api/recordings/{active['id']}")
    assert r.status_code == 409 and "being recorded" in r.json()["detail"]
    assert active["id"] in [i["id"] for i in client.get("/api/recordings").json()]


def test_replay_in_the_console_moves_the_arm_with_pause_and_stop(session):
    client, _root, rec_id, _sent = session
    bad = client.post("/api/replay", json={"recording": rec_id, "preset": "warp"})
    assert bad.status_code == 422 and "known presets" in bad.json()["detail"]
    missing = client.post("/api/replay", json={"recording": "20991231-235959-0000", "preset": "sc"})
    assert missing.status_code == 404
    # Where the push came into the recording: 0.3 s after the page's first frame, which
    # a slow host sends a second or more after the session (and its recording) began.
    frame = pl.read_csv(io.BytesIO(client.get(f"/api/recordings/{rec_id}.csv").content))
    t_push = frame.filter(pl.col("dq_cmd_u2").abs() > 0.05)["t"][0] - frame["t"][0]
    st = client.post("/api/replay", json={"recording": rec_id, "preset": "sc"}).json()
    assert st["state"] == "playing" and st["duration_s"] > t_push + 1.0
    # Until the recorded push has been replayed: read by the replay's own position, not
    # by a wall-clock window, which a loaded machine can overrun.
    peak, t_end = 0.0, time.monotonic() + 30.0
    with client.websocket_connect("/ws") as ws:  # a page cannot drive during a replay
        json.loads(ws.receive_text())
        while peak <= 0.05 and time.monotonic() < t_end:
            pos = client.get("/api/replay").json()["position_s"]
            assert pos < t_push + 1.2, f"the push (at {t_push:.3f} s) not replayed by {pos} s"
            ws.send_text(pad_frame(10_000, (0.0, 0.0, 0.0, 0.0), deadman=False))
            peak = max(peak, abs(client.get("/api/state").json()["dq_cmd_u2"]))
            time.sleep(0.02)
    assert peak > 0.05  # the recorded stick push, replayed
    assert client.post("/api/replay/pause").json()["state"] == "paused"
    pos = client.get("/api/replay").json()["position_s"]
    time.sleep(0.3)
    assert client.get("/api/replay").json()["position_s"] == pos
    assert client.get("/api/state").json()["deadman"] == 0
    assert client.post("/api/replay/resume").json()["state"] == "playing"
    assert client.post("/api/replay/stop").json()["state"] == "stopped"
    assert client.post("/api/replay/stop").status_code == 409
    assert client.post("/api/replay/rewind").status_code == 422  # an enum in the contract


def test_a_replays_end_is_logged_and_puts_the_live_modes_back(session):
    """#35: the recording's own mode set (reactionless-dual) runs in the replay; when it
    ends, by its last frame or a stop, the live session's modes are in force again, and
    the log says both (SPEC §7)."""
    client, _root, rec_id, _sent = session
    assert client.put("/api/modes", json={"preset": "dls"}).is_success
    assert client.put("/api/modes", json={"set": {"input.deadzone": 0.11}}).is_success
    live = client.get("/api/modes").json()
    assert live["based_on"] == "dls" and live["modified"]
    for how in ("end", "stop"):
        after = client.get("/api/events").json()[-1]["seq"]
        st = client.post("/api/replay", json={"recording": rec_id, "preset": "sc"}).json()
        assert st["state"] == "playing"
        t_end = time.monotonic() + 60.0
        while client.get("/api/modes").json()["config"]["lower"]["role"] != "compensate":
            assert time.monotonic() < t_end, "the recording's own mode set was not replayed"
            time.sleep(0.05)
        if how == "stop":
            assert client.post("/api/replay/stop").json()["state"] == "stopped"
        while client.get("/api/replay").json()["state"] == "playing":
            assert time.monotonic() < t_end, "the replay did not end"
            time.sleep(0.05)
        back = client.get("/api/modes").json()
        assert (back["based_on"], back["modified"], back["config"]) == (
            live["based_on"], live["modified"], live["config"])  # fmt: skip
        texts = [e["text"] for e in client.get(f"/api/events?after={after}").json()]
        ended = [t for t in texts if t.startswith(f"the replay of {rec_id} ended: ")]
        why = "it ran to its end" if how == "end" else "stopped by api"
        assert len(ended) == 1 and why in ended[0], texts
        assert "modes: dls, modified (the live session's, back after the replay)" in texts
        assert texts.index(ended[0]) < texts.index(
            "modes: dls, modified (the live session's, back after the replay)")  # fmt: skip
    # what the loop runs is what the console says is in force
    t_end = time.monotonic() + 5.0
    while client.app.state.console.control.snapshot()["status"].get("modes_version") != (
        client.app.state.console.modes_sent
    ):
        assert time.monotonic() < t_end, "the loop did not take the live modes back"
        time.sleep(0.02)
    assert client.put("/api/modes", json={"preset": "sc"}).is_success


def test_presets_compared_on_a_recording_from_the_console(session, tmp_path):
    """POST starts `trep compare` on the recording's folder; GET tells its progress;
    the report, summary and plots are served from inside the recording."""
    client, root, rec_id, _sent = session
    bad = client.post(f"/api/recordings/{rec_id}/compare", json={"presets": ["sc", "warp"]})
    assert bad.status_code == 422
    assert client.get(f"/api/recordings/{rec_id}/compare").status_code == 404  # none yet
    r = client.post(f"/api/recordings/{rec_id}/compare", json={"presets": ["sc", "vs-lower"]})
    assert r.status_code == 202 and r.json()["state"] == "running", r.text
    again = client.post(f"/api/recordings/{rec_id}/compare", json={"presets": "all"})
    assert again.status_code == 409  # one at a time
    st = job_done(lambda: client.get(f"/api/recordings/{rec_id}/compare").json(), 120)
    assert st["state"] == "done", st
    assert st["done"] == st["total"] == 2
    assert {"report.html", "report.md", "summary.json", "sc.csv", "vs-lower.csv"} <= set(
        st["files"]
    )
    html = client.get(st["report"])
    assert html.status_code == 200 and "Preset comparison" in html.text
    rows = client.get(f"/api/recordings/{rec_id}/compare/summary.json").json()
    assert [x["preset"] for x in rows] == ["sc", "vs-lower"]
    png = client.get(f"/api/recordings/{rec_id}/compare/base_deflection.png")
    assert png.status_code == 200 and png.content[:4] == b"\x89PNG"
    # The compared sc log is the recording's input replayed through sc alone (each preset
    # throughout: the session's own mode changes are not applied), bit for bit.
    compared = pl.read_csv(
        io.BytesIO(client.get(f"/api/recordings/{rec_id}/compare/sc.csv").content)
    )
    alone = tmp_path / "alone.csv"
    args = ["replay", str(root / rec_id), "--events", "ignore", "--preset", "sc", "-q"]
    assert main([*args, "--out", str(alone)]) == 0
    np.testing.assert_array_equal(compared.to_numpy(), pl.read_csv(alone).to_numpy())
    for name in ("meta.json", "..%2Fmeta.json", "x.exe", "report.html.bak"):
        assert client.get(f"/api/recordings/{rec_id}/compare/{name}").status_code == 404, name
    assert (root / rec_id / "compare" / "report.md").is_file()  # kept with the recording


def test_a_recording_is_marked_keep_and_bad_updates_change_nothing(session):
    client, _root, rec_id, _sent = session
    r = client.patch(f"/api/recordings/{rec_id}", json={"keep": True})
    assert r.status_code == 200 and r.json()["keep"] is True
    items = {x["id"]: x for x in client.get("/api/recordings").json()}
    assert items[rec_id]["keep"] is True
    for body in ({}, {"keep": "yes please"}, {"keep": None, "name": None}, {"x": 1}):
        assert client.patch(f"/api/recordings/{rec_id}", json=body).status_code == 422, body
    assert client.patch(f"/api/recordings/{rec_id}", json={"keep": False}).json()["keep"] is False
    status = client.get("/api/recordings/status").json()
    assert status["used_bytes"] > 0 and status["free_bytes"] > 0
    assert status["keep_bytes"] == 20e9


def test_the_live_recording_is_replayed_and_compared_up_to_now(session):
    """SPEC §7: without a restart, what the live recording holds so far."""
    client, _root, _rec_id, _sent = session
    time.sleep(1.0)  # a second of the live session written
    live = next(r for r in client.get("/api/recordings").json() if r["active"])
    r = client.post("/api/replay", json={"recording": live["id"], "preset": "sc"})
    assert r.status_code == 200, r.text
    assert r.json()["state"] == "playing" and r.json()["duration_s"] >= live["duration_s"] - 0.2
    assert client.post("/api/replay/stop").status_code == 200
    c = client.post(f"/api/recordings/{live['id']}/compare", json={"presets": ["sc", "dls"]})
    assert c.status_code == 202, c.text
    st = job_done(lambda: client.get(f"/api/recordings/{live['id']}/compare").json(), 120)
    assert st["state"] == "done", st
    summary = client.get(f"/api/recordings/{live['id']}/compare/summary.json").json()
    assert [s["preset"] for s in summary] == ["sc", "dls"]
    assert client.get("/api/recordings/status").json()["recording"] == live["id"]  # still live


def test_a_small_grid_swept_on_a_recording_from_the_console(session):
    """POST starts `trep sweep` on the recording's folder (one worker); GET tells its
    progress; the report, heat maps and results.parquet are served from inside it."""
    client, root, rec_id, _sent = session
    url = f"/api/recordings/{rec_id}/sweep"
    grid = {"vs.gain": ["15", "25"], "sc.b0": ["80", "120"]}
    body = {"presets": ["sc", "vs-upper"], "grid": grid}
    for grid, says in (({"vs.gian": ["1"]}, "--grid vs.gian=1"),
                       ({"vs.gain": ["-4"]}, "--grid vs.gain=-4"),
                       ({"vs.gain": [str(v) for v in range(1, 9)],
                         "sc.b0": [str(v) for v in range(1, 9)]}, "at most 120")):  # fmt: skip
        bad = client.post(url, json={"presets": "all", "grid": grid})
        assert bad.status_code == 422 and says in bad.json()["detail"], bad.text
    assert client.post(url, json={"grid": {}}).status_code == 422  # a key at least
    assert client.get(url).status_code == 404  # none yet
    r = client.post(url, json=body)
    assert r.status_code == 202 and r.json()["state"] == "running", r.text
    assert r.json()["total"] == 8 and r.json()["grid"] == body["grid"]
    st = job_done(lambda: client.get(url).json(), 120)
    assert st["state"] == "done" and st["done"] == 8, st
    assert {"report.html", "results.parquet", "map-base_peak_m-sc.png"} <= set(st["files"])
    html = client.get(st["report"])
    assert html.status_code == 200 and "Parameter sweep" in html.text
    frame = pl.read_parquet(io.BytesIO(client.get(f"{url}/results.parquet").content))
    assert len(frame) == 8 and set(frame["vs.gain"]) == {15.0, 25.0}
    assert client.get(f"{url}/map-base_peak_m-sc.png").content[:4] == b"\x89PNG"
    for name in ("sweep.json", "..%2Fmeta.json", "cells", "x.exe"):
        assert client.get(f"{url}/{name}").status_code == 404, name
    assert (root / rec_id / "sweep" / "report.html").is_file()  # kept with the recording


def test_a_mark_goes_into_the_live_recording_with_its_note(session):
    client, root, _id, _sent = session
    live = next(r["id"] for r in client.get("/api/recordings").json() if r["active"])
    r = client.post("/api/recordings/mark", json={"note": "trial 3: start"})
    assert r.status_code == 200 and r.json()["recording"] == live, r.text
    for bad in ("", "a\nb", "<b>", "x" * 201, 5, None):
        assert client.post("/api/recordings/mark", json={"note": bad}).status_code == 422, bad
    assert client.post("/api/recordings/mark", json={}).status_code == 422
    assert any(e["kind"] == "mark" and e["text"] == "mark by api: trial 3: start"
               for e in client.get("/api/events").json())  # fmt: skip
    t_end = time.monotonic() + 5
    while time.monotonic() < t_end:  # the recorder writes its events every 0.2 s
        lines = (root / live / "events.jsonl").read_text().splitlines()
        marks = [json.loads(x) for x in lines if '"mark"' in x]
        if marks:
            break
        time.sleep(0.1)
    assert [m["note"] for m in marks] == ["trial 3: start"] and marks[0]["type"] == "mark"
    assert marks[0]["tick"] > 0  # at the loop's tick when it was made


def test_a_recordings_series_is_thinned_to_the_rate_asked(session):
    client, _root, rec_id, _sent = session
    r = client.get(f"/api/recordings/{rec_id}/series", params={"columns": "x_b,q_u2", "hz": 50})
    assert r.status_code == 200, r.text
    d = r.json()
    meta = client.get(f"/api/recordings/{rec_id}").json()
    assert d["hz"] == 50.0 and abs(len(d["t"]) - meta["duration_s"] * 50) <= 1
    assert d["t"][:3] == [0.0, 0.02, 0.04]
    csv = pl.read_csv(io.BytesIO(client.get(f"/api/recordings/{rec_id}.csv").content))
    assert d["columns"]["q_u2"][:50] == csv["q_u2"].to_list()[:1000:20]  # every 20th tick
    for bad in ({"columns": "x_b,warp"}, {"columns": "t"}, {"hz": 0}, {"hz": 1e6},
                {"columns": ",".join(["x_b"] * 9)}):  # fmt: skip
        assert client.get(f"/api/recordings/{rec_id}/series", params=bad).status_code == 422, bad


def test_a_recording_of_the_other_model_is_refused_with_the_reason(session, tmp_path):
    """#35: a 2-link recording replayed on the redundant console dropped its own mode
    changes without a word.  A recording replays on its own model only: the other's is
    refused, naming both and where it does replay; nothing moves, no modes change; the
    list says each recording's model."""
    import shutil
    from dataclasses import replace

    from server.recording.store import RecordingStore

    client, root, rec_id, _sent = session
    store = RecordingStore(root)
    other = "20260101-000000-0001"  # the session's recording, as if the 3-link model's
    shutil.copytree(root / rec_id, root / other)
    store.write_meta(replace(store.meta(other), id=other, name="redundant one", links_u=3))
    try:
        modes = client.get("/api/modes").json()
        r = client.post("/api/replay", json={"recording": other, "preset": "sc"})
        assert r.status_code == 422, r.text
        why = r.json()["detail"]
        assert "3-link model (redundant)" in why and "2-link model (trep)" in why, why
        assert "--model redundant" in why, why
        assert client.get("/api/replay").json() in (None, {}) or (
            client.get("/api/replay").json()["recording"] != other
        )
        assert client.get("/api/modes").json() == modes  # nothing changed
        listed = {x["id"]: x["links_u"] for x in client.get("/api/recordings").json()}
        assert listed[other] == 3 and listed[rec_id] == 2
    finally:
        shutil.rmtree(root / other)
