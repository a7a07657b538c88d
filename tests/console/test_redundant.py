"""The console on the redundant model (SPEC §2.6, §4.5): its presets, its columns in the
telemetry and the recording, refusals of what the model cannot take."""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from server.console.settings import Settings
from server.control.modes import PRESETS_2, PRESETS_3
from server.plant.factory import make_plant
from server.plant.sim import REDUNDANT_MODEL, SimConfig
from server.signals import REDUNDANT_COLUMNS, log_columns
from tests.serve_util import console_app


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = console_app(tmp_path_factory.mktemp("recordings"), model="redundant")
    with TestClient(app) as c:
        yield c


def _wait_state(client, until, timeout=10.0) -> dict:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        r = client.get("/api/state")
        if r.status_code == 200 and until(r.json()):
            return r.json()
        time.sleep(0.05)
    raise AssertionError("the state never got there")


def test_the_model_offers_its_own_presets_and_starts_on_sc_e(client):
    assert client.get("/api/presets").json().keys() == PRESETS_3.keys()
    modes = client.get("/api/modes").json()
    assert modes["preset"] == "redundant-reactionless" and modes["links_u"] == 3
    assert modes["config"]["upper"]["ik"] == "sc-e"
    r = client.put("/api/modes", json={"preset": "sc"})
    assert r.status_code == 422 and "redundant-free" in r.json()["detail"]
    r = client.put("/api/modes", json={"set": {"upper.ik": "dls"}})
    assert r.status_code == 422 and "2x2 Jacobian" in r.json()["detail"]
    r = client.put("/api/modes", json={"set": {"links_u": 2}})
    assert r.status_code == 422
    assert client.get("/api/modes").json()["preset"] == "redundant-reactionless"  # unchanged
    r = client.put("/api/modes", json={"preset": "redundant-vs"})
    assert r.status_code == 200 and r.json()["config"]["upper"]["vs"] == "always"


def test_the_telemetry_and_the_recording_carry_the_3_link_columns(client):
    s = _wait_state(client, lambda s: s.get("q_u1") is not None)
    assert set(REDUNDANT_COLUMNS) <= set(s)
    assert s["sing_u"] == 1  # home is stretched: kinematically singular
    assert s["q_u3"] == pytest.approx(0.0, abs=1e-5)
    with client.websocket_connect("/ws") as ws:
        hello = ws.receive_json()
        assert hello["type"] == "hello" and hello["links_u"] == 3
        assert hello["columns"] == list(log_columns(3))
    rec = client.get("/api/recordings").json()[0]
    assert rec["links_u"] == 3
    header = client.get(f"/api/recordings/{rec['id']}.csv").text.partition("\n")[0]
    assert header.split(",") == list(log_columns(3))
    import io

    from mcap.reader import make_reader

    data = client.get(f"/api/recordings/{rec['id']}.mcap").content
    schemas = {s.name: s for s in make_reader(io.BytesIO(data)).get_summary().schemas.values()}
    props = __import__("json").loads(schemas["trep.State"].data)["properties"]
    assert set(REDUNDANT_COLUMNS) <= set(props)


def test_a_2_link_preset_or_the_hardware_plant_is_refused_for_it_at_start(tmp_path):
    with pytest.raises(ValidationError, match="is for a 2-link upper arm"):
        Settings(model="redundant", preset="sc", recordings=tmp_path)
    with pytest.raises(ValidationError, match="I/O box protocol"):
        Settings(model="redundant", plant="hardware", io="127.0.0.1:9999", recordings=tmp_path)
    with pytest.raises(ValidationError, match="is for a 3-link upper arm"):
        Settings(preset="redundant-vs", recordings=tmp_path)
    assert Settings(recordings=tmp_path).start_preset == "sc" in PRESETS_2
    from server.errors import PlantError

    with pytest.raises(PlantError, match="use --plant sim"):
        make_plant("hardware", SimConfig(model_path=REDUNDANT_MODEL), "127.0.0.1:9", tmp_path)


def test_a_replayed_mode_set_of_the_other_model_is_not_applied(client):
    from server.control.controller import ControlConfig
    from server.inputfile import SessionEvent

    console = client.app.state.console
    before = client.get("/api/modes").json()
    two = ControlConfig(**PRESETS_2["vs-lower"]).model_dump(mode="json")
    console._replayed_event(SessionEvent(tick=0, config=two))
    assert client.get("/api/modes").json() == before  # refused, the modes in force kept
    three = ControlConfig(links_u=3, **PRESETS_3["redundant-dual"]).model_dump(mode="json")
    console._replayed_event(SessionEvent(tick=0, config=three))
    assert client.get("/api/modes").json()["config"]["lower"]["role"] == "teleop"
