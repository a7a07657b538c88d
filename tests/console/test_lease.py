"""Control authority: one page holds the lease; others watch and cannot move the arm;
taking over is explicit and the holder is told; a silent holder loses the lease."""

from __future__ import annotations

import json
import time

import pytest
from fastapi.testclient import TestClient

from server.console.app import create_app
from server.console.lease import Lease
from server.console.settings import Settings
from tests.serve_util import free_port, pad_frame

PULL = (0.0, 0.8, 0.0, 0.0)


def test_lease_rules():
    lease = Lease()
    assert lease.offer(1, live=True, deadman=True) == "neutral"  # held from the first: not yet
    assert lease.offer(1, live=True, deadman=False) == "drive"
    assert lease.offer(1, live=True, deadman=True) == "drive"
    lease.release(1)
    assert lease.offer(1, live=False, deadman=False) == "ignore"  # an idle page takes nothing
    # ...but it was seen with nothing held: its first press (Space, LB) drives at once
    assert lease.offer(1, live=True, deadman=True) == "drive"
    lease.disarm()  # a reset: the deadman must be let go once more
    assert lease.offer(1, live=True, deadman=True) == "neutral"
    assert lease.offer(1, live=True, deadman=False) == "drive"
    assert lease.offer(2, live=True, deadman=True) == "ignore"  # a watcher moves nothing
    assert lease.take(2) == 1 and lease.status()["previous"] == 1
    assert lease.offer(1, live=True, deadman=True) == "ignore"
    assert lease.offer(2, live=True, deadman=True) == "neutral"  # must let go once
    assert lease.offer(2, live=True, deadman=False) == "drive"
    assert lease.expire(10.0) is None
    time.sleep(0.06)
    assert lease.expire(0.05) == 2 and lease.holder is None
    assert lease.offer(1, live=True, deadman=False) == "drive"
    time.sleep(0.06)
    assert lease.expire(0.05) == 1  # page 1's frames hiccup: its lease lapses...
    assert lease.take(3) == 1  # ...and a take-over right after still tells page 1


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    settings = Settings(
        port=free_port(), viser_port=free_port(), recordings=tmp_path_factory.mktemp("rec")
    )
    with TestClient(create_app(settings, scene=False)) as c:
        yield c


def _telemetry(ws) -> dict:
    while True:
        msg = json.loads(ws.receive_text())
        if msg["type"] == "telemetry":
            return msg


def _latest_telemetry(ws) -> dict:
    """The first telemetry sent after now (older ones queued while the test slept)."""
    t = time.time()
    msg = _telemetry(ws)
    while msg["t_server"] < t:
        msg = _telemetry(ws)
    return msg


@pytest.mark.wallclock("a lease expires after 1 s without input: a CPU stall can expire it")
def test_take_over_is_explicit_told_to_the_holder_and_watchers_never_move_the_arm(client):
    with client.websocket_connect("/ws") as a, client.websocket_connect("/ws") as b:
        ha, hb = json.loads(a.receive_text()), json.loads(b.receive_text())
        seq = 1
        for _ in range(10):  # a takes the free lease and drives
            a.send_text(pad_frame(seq))
            seq += 1
            time.sleep(0.01)
        for _ in range(40):
            a.send_text(pad_frame(seq, PULL, deadman=True))
            b.send_text(pad_frame(seq, (0.0, -0.8, 0.0, 0.0), deadman=True))  # ignored
            seq += 1
            time.sleep(0.01)
        s = client.get("/api/state").json()
        assert s["dq_cmd_u2"] > 0.05  # a's pull, not b's push
        tel = _latest_telemetry(b)
        assert tel["lease"]["holder"] == ha["you"] and tel["lease"]["since"] > 0
        # b takes control: the arm stops, a is told, and b's held deadman moves nothing yet
        b.send_text(json.dumps({"type": "take"}))
        for _ in range(30):
            a.send_text(pad_frame(seq, PULL, deadman=True))
            b.send_text(pad_frame(seq, (0.0, -0.8, 0.0, 0.0), deadman=True))
            seq += 1
            time.sleep(0.01)
        s = client.get("/api/state").json()
        assert s["dq_cmd_u2"] == 0.0 and s["deadman"] == 0
        told = None
        for _ in range(200):
            msg = json.loads(a.receive_text())
            if msg["type"] == "lease":
                told = msg
                break
        assert told == {
            "type": "lease",
            "event": "taken",
            "by": hb["you"],
            "at": told["at"],
            "by_name": None,
        }
        for _ in range(5):  # b lets go once, then drives
            b.send_text(pad_frame(seq))
            seq += 1
            time.sleep(0.01)
        for _ in range(40):
            b.send_text(pad_frame(seq, (0.0, -0.8, 0.0, 0.0), deadman=True))
            seq += 1
            time.sleep(0.01)
        assert client.get("/api/state").json()["dq_cmd_u2"] < -0.05
        assert _latest_telemetry(a)["lease"]["holder"] == hb["you"]
        # b goes silent (tab hidden, page frozen): its arm stops at the staleness limit,
        # and the lease is freed a second later (LEASE_IDLE_S)
        time.sleep(0.3)
        assert client.get("/api/state").json()["dq_cmd_u2"] == 0.0
        assert _latest_telemetry(a)["lease"]["holder"] == hb["you"]
        time.sleep(1.0)
        assert _latest_telemetry(a)["lease"]["holder"] is None
        a.send_text(pad_frame(seq))  # and a free lease goes to the next live input
        time.sleep(0.05)
        assert _latest_telemetry(b)["lease"]["holder"] == ha["you"]
