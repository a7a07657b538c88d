"""Training through the API with the real control process and a real PostgreSQL
server (SPEC §13): a scripted operator completes a task live; `trep score` of its
recording gives exactly the live result; the database server stopped mid-attempt
loses nothing; bad requests are refused with the reason and move nothing."""

from __future__ import annotations

import contextlib
import io
import json
import time

import polars as pl
import pytest
from fastapi.testclient import TestClient

from server.cli import main
from server.training.tasks import load_tasks
from tests.serve_util import console_app, pad_frame
from tests.training.conftest import Postgres
from tests.training_util import operate

TASKS = load_tasks()


@pytest.fixture(scope="module")
def pg():
    p = Postgres()
    yield p
    p.close()


@pytest.fixture(scope="module")
def live(tmp_path_factory, pg):
    root = tmp_path_factory.mktemp("recordings")
    with TestClient(console_app(root, db=pg.url)) as client:
        with client.websocket_connect("/ws") as ws:
            json.loads(ws.receive_text())
            seq = [1]

            def push(axes, deadman):
                ws.send_text(pad_frame(seq[0], axes, deadman))
                seq[0] += 1

            yield client, root, push


def _attempt(client, push, name: str, operator: str = "Ada") -> dict:
    r = client.post("/api/training/attempts", json={"task": name, "operator": operator})
    assert r.status_code == 201, r.text
    assert r.json()["state"] == "countdown" and r.json()["countdown_s"] > 0
    return operate(TASKS[name], lambda: client.get("/api/state").json(),
                   lambda: client.get("/api/training/attempts/current").json(), push)  # fmt: skip


@pytest.mark.wallclock("a scripted operator drives the live loop in real time, on the clock")
def test_a_live_attempt_is_scored_as_trep_score_scores_its_recording(live):
    client, root, push = live
    end = _attempt(client, push, "reach-basics")
    push([0.0] * 4, False)
    assert end["state"] == "done" and end["stored"] is True, end
    res = end["result"]
    assert res["completed"] and res["targets_reached"] == 3 and 0 < res["total"] <= 100
    rec = client.get(f"/api/recordings/{end['recording']}").json()
    assert not rec["active"] and rec["operator"] == "Ada" and rec["task"]["name"] == "reach-basics"
    assert rec["name"].startswith("reach-basics · Ada · "), rec["name"]  # (#35: not "session …")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["score", str(root / end["recording"])]) == 0
    assert json.loads(out.getvalue()) == res  # exactly the live result
    rows = client.get("/api/training/attempts", params={"operator": "Ada"}).json()
    assert rows[0]["total"] == res["total"] and rows[0]["recording"] == end["recording"]
    board = client.get("/api/training/leaderboard", params={"task": "reach-basics"}).json()
    assert board[0]["operator"] == "Ada" and board[0]["best"] == res["total"]
    csv = client.get("/api/training/attempts.csv")
    assert csv.headers["content-type"].startswith("text/csv")
    assert "reach-basics,reach,trep,Ada" in csv.text and str(res["total"]) in csv.text


@pytest.mark.wallclock("a scripted operator drives the live loop in real time, on the clock")
def test_the_database_stopped_mid_attempt_loses_nothing(live, pg):
    client, root, push = live
    r = client.post("/api/training/attempts", json={"task": "damp-by-hand", "operator": "Bo"})
    assert r.status_code == 201, r.text
    t_end = time.monotonic() + 20.0
    while client.get("/api/training/attempts/current").json()["state"] == "countdown":
        assert time.monotonic() < t_end
        push([0.0] * 4, False)
        time.sleep(0.05)
    pg.stop()  # mid-attempt
    try:
        end = operate(
            TASKS["damp-by-hand"],
            lambda: client.get("/api/state").json(),
            lambda: client.get("/api/training/attempts/current").json(),
            push,
        )
        push([0.0] * 4, False)
        assert end["state"] == "done" and end["stored"] is False, end
        assert end["result"]["base_peak_m"] > 2e-3  # the task kicked the base (3 mm)
        st = client.get("/api/training").json()
        assert st["pending"] == 1 and st["error"]
        assert client.get("/api/training/leaderboard", params={"task": "damp-by-hand"}
                          ).status_code == 503  # fmt: skip
    finally:
        pg.start()
    t_end = time.monotonic() + 20.0
    while client.get("/api/training").json()["pending"]:
        assert time.monotonic() < t_end, "the kept attempt was not written"
        time.sleep(0.2)
    rows = client.get("/api/training/attempts", params={"task": "damp-by-hand"}).json()
    assert [(a["operator"], a["stored"], a["total"]) for a in rows] == [
        ("Bo", True, end["result"]["total"])]  # fmt: skip
    # the kick is a recorded event: a replay of the attempt kicks the base at its tick
    out = root / "replayed.csv"
    assert main(["replay", str(root / end["recording"]), "--out", str(out), "-q"]) == 0
    x_b = pl.read_csv(out)["x_b"].abs()
    assert x_b.max() == pytest.approx(end["result"]["base_peak_m"], rel=0.05)


def _still(client) -> None:
    s = client.get("/api/state").json()
    assert [s[f"dq_cmd_{j}"] for j in ("u1", "u2", "l1", "l2")] == [0.0] * 4, s


@pytest.mark.parametrize(("body", "code", "why"), [
    ({"task": "no-such-task", "operator": "Ada"}, 404, "no training task"),
    ({"task": "redundant-reach", "operator": "Ada"}, 409, "redundant"),
    ({"task": "reach-basics", "operator": "Ada\x1b[31m"}, 422, "operator"),
    ({"task": "reach-basics", "operator": "   "}, 422, "operator"),
    ({"task": "reach-basics", "operator": "x" * 61}, 422, "operator"),
    ({"task": "Reach Basics!", "operator": "Ada"}, 422, "task"),
    ({"task": "reach-basics"}, 422, "operator"),
    ({"task": 7, "operator": "Ada"}, 422, "task"),
    ({"task": "reach-basics", "operator": "Ada", "extra": 1}, 422, "extra"),
])  # fmt: skip
def test_a_bad_start_is_refused_with_its_reason_and_moves_nothing(live, body, code, why):
    client, _root, _push = live
    before = client.get("/api/training/attempts/current").json()
    r = client.post("/api/training/attempts", json=body)
    assert r.status_code == code, r.text
    assert why in r.text
    after = client.get("/api/training/attempts/current").json()
    assert (after or {}).get("uid") == (before or {}).get("uid")
    _still(client)


def test_while_an_attempt_runs_a_second_and_a_mode_change_are_refused(live):
    client, _root, _push = live
    assert client.delete("/api/training/attempts/current").status_code == 409  # none runs
    r = client.post("/api/training/attempts", json={"task": "reach-basics", "operator": "Cy"})
    assert r.status_code == 201
    again = client.post("/api/training/attempts", json={"task": "dual-arms", "operator": "Di"})
    assert again.status_code == 409 and "an attempt is running" in again.text
    modes = client.put("/api/modes", json={"preset": "dls"})
    assert modes.status_code in (409, 422) and "locks its modes" in modes.text
    watch = client.post("/api/training/attempts/1/watch")
    assert watch.status_code == 409
    gone = client.delete("/api/training/attempts/current")
    assert gone.status_code == 200 and gone.json()["state"] == "failed"
    assert "abandoned" in gone.json()["result"]["reason"]
    assert client.put("/api/modes", json={"preset": "sc"}).status_code == 200


def _wait_at_rest(client) -> None:
    """Until the arm is at rest (the link changes only then), for half a second: a reset
    that has just landed from the uplink is acted on at the loop's next tick and shown a
    frame later, so one still frame can be the one before it moves."""
    t_end = time.monotonic() + 20.0
    still_since = None
    while still_since is None or time.monotonic() - still_since < 0.5:
        assert time.monotonic() < t_end, "the arm did not come to rest"
        state = client.get("/api/state").json()
        if any(state[f"dq_cmd_{j}"] for j in ("u1", "u2", "l1", "l2")):
            still_since = None
        elif still_since is None:
            still_since = time.monotonic()
        time.sleep(0.05)


def _start_linked(client, operator: str) -> float:
    """reach-through-the-link started, once the arm is at rest (the link changes only
    then); the monotonic time it was started at."""
    _wait_at_rest(client)
    r = client.post("/api/training/attempts",
                    json={"task": "reach-through-the-link", "operator": operator})  # fmt: skip
    assert r.status_code == 201, r.text
    return time.monotonic()


def _link_back_direct(client) -> None:
    """After an attempt through its task's link: the console's own (direct) link back
    (refused while the arm still moves: then retried), and what was on its way down
    arrived, so the next test sees now."""
    direct = {"up_s": 0.0, "down_s": 0.0, "jitter_s": 0.0, "loss": 0.0}
    t_end = time.monotonic() + 10.0
    while client.get("/api/link").json() != direct:
        assert time.monotonic() < t_end, client.get("/api/link").json()
        time.sleep(0.05)
    link = client.app.state.console.link
    while not link.drained():
        assert time.monotonic() < t_end + 5.0
        time.sleep(0.05)


def test_a_task_through_the_link_sets_it_for_the_attempt_and_gives_it_back(live):
    """The task's 6 s round trip is the attempt's link (half each way): set at the
    start, locked while it runs, the console's own again when it ends."""
    client, _root, _push = live
    direct = {"up_s": 0.0, "down_s": 0.0, "jitter_s": 0.0, "loss": 0.0}
    assert client.get("/api/link").json() == direct
    _start_linked(client, "Fay")
    assert client.get("/api/link").json() == direct | {"up_s": 3.0, "down_s": 3.0}
    events = client.get("/api/events").json()
    assert any("link: up 3 s, down 3 s" in e["text"] and "training" in e["text"]
               for e in events), events  # fmt: skip
    bad = client.put("/api/link", json=direct)
    assert bad.status_code == 409 and "reach-through-the-link" in bad.text
    assert client.get("/api/link").json()["up_s"] == 3.0  # (moved nothing)
    gone = client.delete("/api/training/attempts/current")
    assert gone.status_code == 200 and gone.json()["state"] == "failed"
    _link_back_direct(client)
    # (the attempt's reset home may still be on its way: the link is the console's own
    # again once the arm is at rest)
    _wait_at_rest(client)
    assert client.put("/api/link", json=direct).status_code == 200


@pytest.mark.wallclock("a 3 s downlink and a live score read against the wall clock")
def test_through_the_tasks_link_the_live_score_is_what_has_come_down(live):
    """The trainee sees the robot a downlink late: the panel's score and the attempt's
    end follow what has come down, and the result still counts every row recorded."""
    client, _root, _push = live
    t_start = _start_linked(client, "Gus")
    now = "/api/training/attempts/current"
    while (a := client.get(now).json())["state"] == "countdown":
        assert time.monotonic() < t_start + 30.0, a  # (the countdown, and the arm home)
        time.sleep(0.02)
    t_run = time.monotonic()
    assert a["state"] == "running", a
    time.sleep(max(0.0, t_run + 1.5 - time.monotonic()))
    early = client.get(now).json()
    assert early["elapsed_s"] == 0.0, early  # nothing of the attempt has come down yet
    time.sleep(max(0.0, t_run + 4.5 - time.monotonic()))
    later = client.get(now).json()
    assert later["elapsed_s"] == pytest.approx(1.5, abs=0.6), later  # 3 s behind onboard
    gone = client.delete(now).json()
    assert gone["state"] == "failed"  # abandoned; its result counts every row recorded
    assert gone["result"]["time_s"] >= later["elapsed_s"] + 2.5, gone["result"]
    _link_back_direct(client)


def test_an_estopped_arm_refuses_a_start_until_reset(live):
    client, _root, push = live
    assert client.post("/api/estop").status_code == 200
    r = client.post("/api/training/attempts", json={"task": "reach-basics", "operator": "Ed"})
    assert r.status_code == 409 and "e-stopped" in r.text
    assert client.post("/api/reset").status_code == 200
    t_end = time.monotonic() + 20.0
    while client.get("/api/state").json()["estop"] or client.get("/api/state").json()["homing"]:
        assert time.monotonic() < t_end
        push([0.0] * 4, False)
        time.sleep(0.05)


def test_split_ends_the_live_recording_and_begins_the_next(live):
    client, _root, _push = live
    before = client.get("/api/recordings/status").json()["recording"]
    r = client.post("/api/recordings/split")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["ended"] == before and body["recording"] != before
    ended = client.get(f"/api/recordings/{before}").json()
    assert not ended["active"]
    assert client.get("/api/recordings/status").json()["recording"] == body["recording"]
