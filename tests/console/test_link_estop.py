"""Training with a travelling e-stop (`--link-estop delayed`, SPEC §12): the stop
crosses the uplink like a command, the telemetry counts down to its landing, and the
event log says so."""

from __future__ import annotations

import time

import pytest

from tests.serve_util import console_app


@pytest.fixture(scope="module")
def training(tmp_path_factory):
    from fastapi.testclient import TestClient

    app = console_app(tmp_path_factory.mktemp("recordings"), uplink_delay=1.0,
                      downlink_delay=0.2, link_estop="delayed")  # fmt: skip
    with TestClient(app) as client:
        yield client, app.state.console


def _onboard_estop(console) -> bool:
    return bool(console.control.inner.snapshot()["state"]["estop"])


@pytest.mark.wallclock("a stop travelling a 1 s uplink, timed in wall-clock seconds")
def test_the_stop_lands_after_the_uplink_and_the_page_is_told_when(training):
    client, console = training
    with client.websocket_connect("/ws") as ws:  # a page is told at once
        assert ws.receive_json()["link_estop"] == "delayed"
    t0 = time.monotonic()
    assert client.post("/api/estop").status_code == 200
    time.sleep(0.3)
    left = console.telemetry().estop_lands_in_s
    assert left is not None and 0.5 < left < 0.75, left  # 1 s up, 0.3 s gone
    assert not _onboard_estop(console)  # not yet landed
    while not _onboard_estop(console):
        assert time.monotonic() - t0 < 2.0, "the travelling stop never landed"
        time.sleep(0.005)
    landed = time.monotonic() - t0
    assert 0.95 < landed < 1.3, landed
    assert console.telemetry().estop_lands_in_s is None
    ev = client.get("/api/events").json()
    assert any(e["kind"] == "estop" and "travels the uplink" in e["text"] for e in ev), ev
