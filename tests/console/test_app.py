"""HTTP API and websocket (SPEC §6, §10) on the real app and control process,
through FastAPI's TestClient (the 3D view is covered by the browser tests)."""

from __future__ import annotations

import json
import math
import re
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError
from starlette.websockets import WebSocketDisconnect

from server.console.app import WEB
from server.console.settings import Settings
from server.signals import STATE_COLUMNS
from tests.serve_util import console_app

RELEASED = {"type": "input", "seq": 1, "t": 0.0, "axes": [0.0] * 4, "buttons": [0.0] * 17}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with TestClient(console_app(tmp_path_factory.mktemp("recordings"))) as c:
        yield c


def _input(seq: int, axes=(0.0, 0.0, 0.0, 0.0), deadman=False, **kw) -> dict:
    b = [0.0] * 17
    b[4] = 1.0 if deadman else 0.0
    return {**RELEASED, "seq": seq, "axes": list(axes), "buttons": b, **kw}


def _state(client) -> dict:
    r = client.get("/api/state")
    assert r.status_code == 200
    return r.json()


@pytest.mark.wallclock("a rate measured over wall-clock seconds (loop_hz, telemetry_hz)")
def test_health_and_state_speak_the_spec_vocabulary(client):
    time.sleep(2.2)  # loop_hz is measured over whole seconds
    h = client.get("/api/health").json()
    assert h["status"] == "ok" and h["control"]["running"]
    assert h["control"]["loop_hz"] == pytest.approx(1000, abs=30)  # catch-up after stalls
    s = _state(client)
    assert all(c in s for c in STATE_COLUMNS)
    assert s["q_u1"] == pytest.approx(1.5707963, abs=1e-6)
    assert client.get("/api/columns").json()[: len(STATE_COLUMNS)] == list(STATE_COLUMNS)


def test_modes_get_put_and_refusals_name_the_problem(client):
    assert client.get("/api/modes").json()["preset"] == "sc"
    r = client.put("/api/modes", json={"preset": "reactionless-dual"})
    assert r.status_code == 200 and r.json()["config"]["lower"]["role"] == "compensate"
    r = client.put("/api/modes", json={"set": {"sc.b_mode": "tracking"}})
    assert r.json()["config"]["sc"]["b_mode"] == "tracking" and r.json()["preset"] is None
    r = client.put("/api/modes", json={"preset": "sc"})  # a preset keeps other settings
    assert r.json()["config"]["sc"]["b_mode"] == "tracking"
    for body, pattern in [
        ({"preset": "warp"}, "unknown preset 'warp'"),
        ({"set": {"sc.nope": 1}}, "unknown --set key 'sc.nope'"),
        ({"set": {"upper.role": "mirror"}}, "only the lower arm"),
        ({"set": {"vs.gain": -1}}, "vs.gain"),
        ({"set": {"sim.seed": 3}}, "unknown --set key 'sim.seed'"),
    ]:
        r = client.put("/api/modes", json=body)
        assert r.status_code == 422, body
        assert re.search(pattern, r.json()["detail"]), r.json()
    assert client.put("/api/modes", json={"set": "x"}).status_code == 422
    assert client.put("/api/modes", json={"bogus": 1}).status_code == 422
    assert client.get("/api/modes").json()["config"]["upper"]["role"] == "teleop"  # unchanged


def test_a_mode_set_the_control_loop_refuses_is_reported_and_not_shown_as_applied(
    client, monkeypatch
):
    console = client.app.state.console
    before = client.get("/api/modes").json()
    sup = console.control
    real = sup.set_config

    def corrupt(cfg):  # a loop that disagrees with the server (another model, a bug)
        doc = cfg.model_dump(mode="json")
        doc["lower"]["role"] = "no-such-role"
        sup.config = cfg
        return sup.ex.publish_modes(doc)

    monkeypatch.setattr(sup, "set_config", corrupt)
    r = client.put("/api/modes", json={"preset": "reactionless-dual"})
    assert r.status_code == 422
    assert r.json()["detail"].startswith("the control loop refused these modes: lower.role")
    assert client.get("/api/modes").json() == before  # what is in force, still
    monkeypatch.setattr(sup, "set_config", real)
    assert client.put("/api/modes", json={"preset": before["preset"]}).status_code == 200


def test_estop_and_reset_over_http(client):
    assert client.post("/api/estop").status_code == 200
    time.sleep(0.02)
    assert _state(client)["estop"] == 1
    client.post("/api/reset")
    time.sleep(0.02)
    assert _state(client)["estop"] == 0


def test_everything_the_page_loads_is_served_locally(client):
    html = client.get("/").text
    refs = re.findall(r'(?:src|href)="([^"]+)"', html)
    local = ("/static/", "/docs", "/api/", "data:", "about:")  # (/api/: a CSV download)
    assert refs and all(r.startswith(local) for r in refs), refs
    for r in refs:
        if r.startswith(("/static/", "/api/")):
            assert client.get(r).status_code == 200, r
    for js in (WEB / "js").glob("*.js"):
        assert "http://" not in js.read_text() and "https://" not in js.read_text(), js
    docs = client.get("/docs").text
    assert "cdn" not in docs.lower()
    for r in re.findall(r'(?:src|href)="(/static/[^"]+)"', docs):
        assert client.get(r).status_code == 200, r


@pytest.mark.wallclock("waits out the 100 ms staleness limit of SPEC §5 in real time")
def test_websocket_drives_the_arm_and_echoes_the_applied_sequence(client):
    with client.websocket_connect("/ws") as ws:
        hello = json.loads(ws.receive_text())
        assert hello["type"] == "hello" and hello["columns"][:3] == ["t", "x_b", "dx_b"]
        ws.send_text(json.dumps(_input(1)))  # released first: arms the loop
        time.sleep(0.05)  # (the loop reads the newest input once a tick: let it see this one)
        for seq in range(2, 40):
            ws.send_text(json.dumps(_input(seq, (0.0, 0.8, 0.0, 0.0), deadman=True)))
            time.sleep(1 / 60)
        tel = None
        for _ in range(500):  # telemetry queued while we sent: read up to the newest
            msg = json.loads(ws.receive_text())
            if msg["type"] == "telemetry" and msg["status"]["input_seq"] >= 39:
                tel = msg
                break
        assert tel is not None and tel["driver"] == tel["you"]
        assert tel["status"]["input_seq"] > 30
        assert abs(tel["state"]["dq_cmd_u2"]) > 0.05
    # the page left: its input was released at once
    time.sleep(0.1)
    s = _state(client)
    assert s["deadman"] == 0 and s["dq_cmd_u2"] == 0.0


@pytest.mark.parametrize(
    ("payload", "pattern"),
    [
        (
            '{"type": "input", "seq": 1, "t": 0, "axes": [NaN, 0, 0, 0], "buttons": '
            + json.dumps([0] * 17)
            + "}",
            "axes.0",
        ),
        (json.dumps(_input(1, (1.5, 0.0, 0.0, 0.0))), "axes.0.*less than or equal to 1"),
        (json.dumps(_input(1, buttons_extra=1)), "buttons_extra"),
        (json.dumps({**_input(1), "buttons": [0.0] * 3}), "buttons"),
        (json.dumps({**_input(1), "seq": "one"}), "seq"),
        (json.dumps({"type": "warp"}), "type|tag"),
        ("not json", "not JSON"),
    ],
)
def test_bad_websocket_messages_get_a_clear_error_and_move_nothing(client, payload, pattern):
    with client.websocket_connect("/ws") as ws:
        json.loads(ws.receive_text())
        ws.send_text(payload)
        while True:
            msg = json.loads(ws.receive_text())
            if msg["type"] == "error":
                break
        assert re.search(pattern, msg["message"]), msg
    assert _state(client)["dq_cmd_u2"] == 0.0


def test_oversized_and_repeatedly_bad_messages_close_the_socket(client):
    with client.websocket_connect("/ws") as ws:
        json.loads(ws.receive_text())
        ws.send_text("x" * 10_000)
        with pytest.raises(WebSocketDisconnect) as exc:
            while True:
                ws.receive_text()
        assert exc.value.code == 1009
    with client.websocket_connect("/ws") as ws:
        json.loads(ws.receive_text())
        for _ in range(25):
            ws.send_text("{}")
        with pytest.raises(WebSocketDisconnect) as exc:
            while True:
                ws.receive_text()
        assert exc.value.code == 1008
    assert client.get("/api/health").json()["status"] == "ok"  # the server is fine


@pytest.mark.wallclock("a lease expires after 1 s without input: a CPU stall can expire it")
def test_a_second_page_watches_while_the_first_drives(client):
    with client.websocket_connect("/ws") as a, client.websocket_connect("/ws") as b:
        ha, hb = json.loads(a.receive_text()), json.loads(b.receive_text())
        a.send_text(json.dumps(_input(1)))
        time.sleep(0.05)
        for seq in range(2, 20):  # the watcher pushes its stick: nothing happens
            b.send_text(json.dumps(_input(seq, (0.0, 0.8, 0.0, 0.0), deadman=True)))
            a.send_text(json.dumps(_input(seq)))
            time.sleep(1 / 60)
        s = _state(client)
        assert s["deadman"] == 0 and s["dq_cmd_u2"] == 0.0
        drivers = []  # telemetry queued on b's socket, oldest first, up to a's driving
        while not drivers or drivers[-1] != ha["you"]:
            msg = json.loads(b.receive_text())
            if msg["type"] == "telemetry":
                drivers.append(msg["driver"])
            assert len(drivers) < 500, "the first page never became the driver"
        assert hb["you"] not in drivers


@pytest.mark.parametrize(
    ("kw", "pattern"),
    [
        ({"host": "0.0.0.0"}, "token is required"),
        ({"port": 70000}, "port"),
        ({"preset": "warp"}, "unknown preset"),
        ({"plant": "hardware"}, "--io"),
        ({"plant": "hardware", "io": "box"}, "not HOST:PORT"),
        (
            {"plant": "hardware", "io": "box:5005", "calibration": "/nonexistent.toml"},
            "cannot read calibration file",
        ),
        ({"io": "box:5005"}, "--io is for --plant hardware"),
        ({"staleness_ms": 5}, "staleness_ms"),
        ({"keep_gb": 0}, "keep_gb"),
        ({"keep_gb": -2}, "keep_gb"),
        ({"bogus": 1}, "bogus"),
    ],
)
def test_bad_configuration_fails_at_start_naming_the_field(kw, pattern):
    with pytest.raises(ValidationError, match=pattern):
        Settings(**kw)


def test_token_from_the_environment_allows_another_host(monkeypatch):
    monkeypatch.setenv("TREP_TOKEN", "s3cret-operator-token")
    s = Settings(host="0.0.0.0", insecure_http=True)  # (TLS: tests/console/test_tls.py)
    assert s.token is not None and "s3cret-operator-token" not in repr(s)


@pytest.mark.wallclock("a rate measured over wall-clock seconds (loop_hz, telemetry_hz)")
def test_telemetry_reaches_every_page_at_60_hz(client):
    with client.websocket_connect("/ws") as a, client.websocket_connect("/ws") as b:
        for ws in (a, b):
            json.loads(ws.receive_text())
        t0 = time.monotonic()
        counts = {"a": 0, "b": 0}
        while time.monotonic() - t0 < 2.0:
            for name, ws in (("a", a), ("b", b)):
                msg = json.loads(ws.receive_text())
                counts[name] += msg["type"] == "telemetry"
        elapsed = time.monotonic() - t0
        for name in counts:
            assert counts[name] / elapsed >= 50.0, counts
        assert set(msg["state"]) >= set(STATE_COLUMNS)


def test_a_body_that_is_not_utf8_gets_a_clear_422_that_does_not_echo_it(client):
    # FastAPI's own handler answered this with a 500 (found by tests/console/test_fuzz.py).
    r = client.post("/api/replay", content=b"\x80\xff", headers={"content-type": "text/plain"})
    assert r.status_code == 422
    detail = r.json()["detail"]
    assert detail and detail[0]["loc"] == ["body"] and detail[0]["msg"]
    assert "input" not in detail[0] and "\\x80" not in r.text


def test_a_failed_start_up_leaves_nothing_running(tmp_path, monkeypatch):
    """The 3D view starts while the control process comes up; when that process is not
    seen running, start-up fails and takes the view, the process and the recorder down."""
    import socket

    from server.console.app import create_app
    from server.console.supervisor import ControlSupervisor
    from tests.serve_util import free_port

    monkeypatch.setattr(ControlSupervisor, "wait_running", lambda self, timeout=20.0: False)
    viser_port = free_port()
    app = create_app(Settings(port=free_port(), viser_port=viser_port, recordings=tmp_path))
    with pytest.raises(RuntimeError, match="control process did not start"):
        with TestClient(app):
            pass
    console = app.state.console
    assert console.scene is not None  # it was started...
    with pytest.raises(OSError), socket.create_connection(("127.0.0.1", viser_port), 1.0):
        pass  # ...and is gone
    assert not console.control.process_alive()
    assert console.recorder._thread is not None and not console.recorder._thread.is_alive()


def test_a_request_from_a_page_is_logged_with_its_operators_name(client):
    """A page's HTTP requests say which page they are (x-trep-page): the event log names
    its operator; a number that is no page connected now is "api", as no header is."""
    from server.console.messages import PAGE_HEADER
    from server.control.config import ControlConfig

    default = ControlConfig().input.deadzone
    assert client.put("/api/modes", json={"preset": "sc"}).is_success
    t_end = time.monotonic() + 20.0  # (the link changes only with the arm at rest)
    while _state(client)["homing"] or any(_state(client)[f"dq_cmd_{j}"] for j in ("u1", "u2")):
        assert time.monotonic() < t_end, "the arm did not come to rest"
        time.sleep(0.05)
    with client.websocket_connect("/ws") as ws:
        me = ws.receive_json()["you"]
        ws.send_text(json.dumps({"type": "name", "name": "Hiro"}))
        t_end = time.monotonic() + 5.0
        while client.app.state.console.clients[me].name != "Hiro":
            assert time.monotonic() < t_end, "the page's name was not taken"
            time.sleep(0.01)
        seen = client.get("/api/events").json()
        after = seen[-1]["seq"] if seen else 0
        for header, who in ((str(me), "Hiro"), ("9999", "api"), ("x", "api"), (None, "api")):
            headers = {PAGE_HEADER: header} if header is not None else {}
            link = {"up_s": 0.0, "down_s": 0.0, "jitter_s": 0.01 if header else 0.0}
            assert client.put("/api/link", json=link, headers=headers).status_code == 200
            for dz in (0.07, default):  # (and back: each a change)
                r = client.put("/api/modes", json={"set": {"input.deadzone": dz}}, headers=headers)
                assert r.status_code == 200, r.text
            events = client.get(f"/api/events?after={after}").json()
            after = events[-1]["seq"]
            texts = [e["text"] for e in events]
            assert any(e.startswith("link: up 0 s") and e.endswith(f"(by {who})") for e in texts)
            assert f"modes: sc, modified: input.deadzone {default} → 0.07 (by {who})" in texts
            assert f"modes: sc, modified: input.deadzone 0.07 → {default} (by {who})" in texts
    client.put("/api/link", json={"up_s": 0.0, "down_s": 0.0})


def test_a_reset_to_ready_travels_to_the_bent_posture_and_is_recorded_so(client):
    """#35 item 6: a reset from the page may travel to the bent "ready" posture instead
    of the singular home; the event log says which, the recording holds it (a replay
    resets the same way), and a posture that is none is refused, moving nothing."""
    from server.control.config import READY_SLOTS
    from server.recording.track import track_from_recording

    ready = np.array(READY_SLOTS[2])[[0, 1, 3, 4]]

    def q() -> np.ndarray:
        s = _state(client)
        return np.array([s[f"q_{j}"] for j in ("u1", "u2", "l1", "l2")])

    def travelled(to: np.ndarray) -> None:
        t_end = time.monotonic() + 20.0
        time.sleep(0.05)
        while _state(client)["homing"] or np.abs(q() - to).max() > 2e-3:
            assert time.monotonic() < t_end, (q(), to)
            time.sleep(0.05)

    assert client.post("/api/reset?posture=sideways").status_code == 422
    with client.websocket_connect("/ws") as ws:
        ws.receive_json()
        before = q()
        ws.send_text(json.dumps({"type": "reset", "posture": "bent"}))
        for _ in range(200):  # (telemetry meanwhile)
            if (m := ws.receive_json())["type"] == "error":
                break
        assert m["type"] == "error" and "posture" in m["message"], m
        time.sleep(0.1)
        s = _state(client)  # nothing commanded (the joints settle where they were)
        assert not s["homing"] and not any(s[f"dq_cmd_{j}"] for j in ("u1", "u2", "l1", "l2"))
        assert np.abs(q() - before).max() < 1e-3
        ws.send_text(json.dumps({"type": "reset", "posture": "ready"}))
        travelled(ready)
    events = client.get("/api/events").json()
    assert any(e["text"].endswith("the arms travel to the bent ready posture") for e in events)
    console = client.app.state.console
    rec = client.get("/api/recordings/status").json()["recording"]
    time.sleep(0.3)  # (the writer's next flush)
    resets = [e for e in track_from_recording(console.store, rec, 2).events if e.reset]
    assert resets and resets[-1].ready
    assert client.post("/api/reset").is_success  # home again: stretched along +y
    travelled(np.array([math.pi / 2, 0.0, math.pi / 2, 0.0]))
    time.sleep(0.3)
    resets = [e for e in track_from_recording(console.store, rec, 2).events if e.reset]
    assert not resets[-1].ready  # (home: the bit is the reset's own)
