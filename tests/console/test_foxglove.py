"""`trep serve --foxglove` (SPEC §6.1): the live session in the Foxglove app, tested
with a WebSocket client that speaks the Foxglove protocol (advertise, subscribe,
binary message data), and the same 3D channels decoded from an MCAP download."""

from __future__ import annotations

import json
import struct
import time

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError
from websockets.sync.client import connect

from server.console.settings import Settings
from tests.serve_util import console_app, free_port, pad_frame

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    port = free_port()
    app = console_app(tmp_path_factory.mktemp("rec"), foxglove=f"127.0.0.1:{port}")
    with TestClient(app) as client:
        yield client, port


def _advertised(ws) -> dict[str, dict]:
    channels: dict[str, dict] = {}
    t_end = time.monotonic() + 10
    while time.monotonic() < t_end and not {"/state", "/tf", "/scene", "/events"} <= set(channels):
        msg = ws.recv(timeout=5)
        if isinstance(msg, str):
            m = json.loads(msg)
            if m.get("op") == "advertise":
                channels.update({c["topic"]: c for c in m["channels"]})
    return channels


def test_the_live_server_advertises_and_streams_state_robot_and_events(live):
    client, port = live
    with connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, open_timeout=10) as ws:
        channels = _advertised(ws)
        assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"
        assert channels["/scene"]["schemaName"] == "foxglove.SceneUpdate"
        assert channels["/state"]["encoding"] == "json"
        subs = {1: "/state", 2: "/tf", 3: "/scene", 4: "/events"}
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": channels[t]["id"]} for i, t in subs.items()]}))  # fmt: skip
        with client.websocket_connect("/ws") as page:  # an event for /events
            page.receive_text()
            page.send_text(json.dumps({"type": "estop"}))
            got: dict[str, list[bytes]] = {t: [] for t in subs.values()}
            t0 = time.monotonic()

            def enough() -> bool:
                streams = all(len(v) >= 5 for k, v in got.items() if k != "/events")
                return streams and bool(got["/events"])

            while time.monotonic() - t0 < 5.0 and not enough():
                msg = ws.recv(timeout=5)
                if isinstance(msg, bytes) and msg[0] == 0x01:  # message data
                    sub, _log_time = struct.unpack_from("<IQ", msg, 1)
                    got[subs[sub]].append(msg[13:])
            page.send_text(pad_frame(1))
        elapsed = time.monotonic() - t0
    state = json.loads(got["/state"][-1])
    assert {"x_b", "q_u1", "det_j_u", "estop", "status"} <= set(state)
    assert len(got["/state"]) / elapsed >= 40  # ≥ 50 Hz nominal, minus the start
    assert len(got["/tf"][-1]) > 100 and len(got["/scene"][-1]) > 100  # protobuf messages
    assert any(json.loads(e)["kind"] == "estop" for e in got["/events"])
    client.post("/api/reset")


def test_the_foxglove_address_is_checked_at_start():
    with pytest.raises(ValidationError, match=r"not .HOST:.PORT"):
        Settings(foxglove="nope")
    with pytest.raises(ValidationError, match="needs a token and TLS"):
        Settings(foxglove="0.0.0.0:8765")
    assert Settings(foxglove="8765").foxglove_address == ("127.0.0.1", 8765)


def test_the_layout_in_the_repo_is_current_and_plots_what_state_carries():
    from server.signals import LOG_COLUMNS
    from server.tools.foxglove_layout import OUT, layout

    assert OUT.read_text().strip() == layout().to_json()  # python -m server.tools.foxglove_layout
    text = OUT.read_text()
    paths = set(__import__("re").findall(r'"/state\.([a-z_0-9]+)"', text))
    assert paths and paths <= set(LOG_COLUMNS)
    assert '"world"' in text  # the 3D panel's frame, as /tf names it


def test_an_mcap_download_carries_the_3d_channels_decodable(tmp_path):
    """The /tf and /scene messages of a recording are Foxglove's protobuf messages of the
    recorded ticks, byte for byte what the live server would send for them."""
    import numpy as np
    from mcap.reader import make_reader

    from server.control.exchange import RING_ROW, Exchange
    from server.recording import robot3d
    from server.recording.as_mcap import mcap_chunks
    from server.recording.store import RecordingStore
    from server.recording.writer import Recorder
    from server.signals import LOG_COLUMNS

    store = RecordingStore(tmp_path)
    ex = Exchange.create()
    try:
        rec = Recorder(store, ex, 0.001, lambda: True)
        rec_id = rec.begin("sc", {})
        rows = np.zeros((100, RING_ROW))
        rows[:, LOG_COLUMNS.index("q_u1")] = np.linspace(1.0, 1.2, 100)
        for k in range(100):
            ex.ring_push(k, rows[k])
        rec.end("test")
    finally:
        ex.close()
    data = b"".join(mcap_chunks(store, rec_id))
    reader = make_reader(__import__("io").BytesIO(data))
    tf = [(m.log_time, m.data) for _s, _c, m in reader.iter_messages(topics=["/tf"])]
    assert len(tf) == 5  # 50 Hz over 0.1 s
    t0 = tf[0][0]
    state = dict(zip(LOG_COLUMNS, rows[20, : len(LOG_COLUMNS)].tolist(), strict=True))
    assert tf[1][1] == robot3d.transforms(state, t0 + 20_000_000).encode()


def test_a_training_attempts_targets_are_in_its_scene_live_and_in_its_mcap(tmp_path):
    """SPEC §13: the targets drawn in the Foxglove scene: rings in each arm's layer,
    the one to reach now, those reached and the rest apart."""
    import numpy as np
    from mcap.reader import make_reader

    from server.control.exchange import RING_ROW, Exchange
    from server.recording import robot3d
    from server.recording.as_mcap import mcap_chunks
    from server.recording.store import RecordingStore
    from server.recording.writer import Recorder
    from server.training.tasks import load_tasks

    task = load_tasks()["dual-arms"]
    targets = [t.model_dump(exclude={"step"}) for t in task.targets]
    lines = robot3d.target_lines(targets, now=[2, 3], reached=2)
    assert [w for w, _ in lines] == ["reached", "reached", "now", "now"]
    for (_w, pts), t in zip(lines, targets, strict=True):  # each ring around its target
        xs, ys = [p[0] for p in pts], [p[1] for p in pts]
        assert (
            abs((max(xs) + min(xs)) / 2 - t["x"]) < 1e-9
            and abs(max(ys) - min(ys) - 2 * t["r"]) < 1e-3
        )
        assert {p[2] for p in pts} == {robot3d.LAYER[t["arm"]]}  # in its arm's layer
    live = robot3d.scene({}, 0, None, {"targets": targets, "now": [0, 1], "reached": 0}).encode()
    assert b"targets" in live and b"targets" not in robot3d.scene({}, 0).encode()

    store = RecordingStore(tmp_path)
    ex = Exchange.create()
    try:
        rec = Recorder(store, ex, 0.001, lambda: True)
        rec_id = rec.begin("sc", {})
        for k in range(40):
            ex.ring_push(k, np.zeros(RING_ROW))
        rec.end("test")
    finally:
        ex.close()
    meta = store.meta(rec_id)
    meta.task = task.model_dump(mode="json")
    store.write_meta(meta)
    reader = make_reader(__import__("io").BytesIO(b"".join(mcap_chunks(store, rec_id))))
    scenes = [m.data for _s, _c, m in reader.iter_messages(topics=["/scene"])]
    assert scenes and all(b"targets" in d for d in scenes)


def test_the_phantoms_band_is_in_the_scene_as_wide_as_it_is():
    """SPEC §12: the Foxglove scene draws the phantom's tips with their band, at the
    phantom's own predicted base, and not without a phantom."""
    from server.recording import robot3d

    p = {"x_b": 0.001, "ee_u_x": 0.1, "ee_u_y": 0.15, "ee_l_x": 0.0, "ee_l_y": 0.2,
         "band": {"tip_mm": 3.0, "x_b_mm": 0.01}}  # fmt: skip
    import struct

    def has(msg, v: float) -> bool:  # (a double of the protobuf message, as encoded)
        return struct.pack("<d", v) in msg.encode()

    e = robot3d.phantom_band(p, robot3d._ts(0))
    assert b"phantom_band" in e.encode()
    assert has(e, 0.006) and not has(e, 0.004)  # (a 3 mm band: 6 mm across)
    assert has(e, 0.1 + 0.001) and has(e, 0.15)  # the tip at the phantom's own base
    narrow = robot3d.phantom_band({**p, "band": {"tip_mm": None}}, robot3d._ts(0))
    assert has(narrow, 0.004) and not has(narrow, 0.006)  # (none yet: the least drawn)
    assert b"phantom_band" in robot3d.scene({}, 0, phantom=p).encode()
    assert b"phantom_band" not in robot3d.scene({}, 0).encode()
