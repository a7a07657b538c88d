"""Property-based fuzzing of the websocket and the HTTP API (SPEC §10).

Generated garbage, near-misses of valid messages and floods go at the real app and
control process.  The properties: the server keeps answering, no request is a
server error, and the arm never moves unless a valid deadman command was sent.
Whether a message is a valid deadman command is decided here, independently of
the server's own pydantic models.
"""

from __future__ import annotations

import json
import math
import time
from types import SimpleNamespace
from urllib.parse import quote

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from starlette.websockets import WebSocketDisconnect

from server.console.routers import ws as ws_router
from tests.serve_util import console_app, guard_of

DEADMAN = 4
FUZZ = settings(
    max_examples=120,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    database=None,
)


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with TestClient(console_app(tmp_path_factory.mktemp("recordings"))) as c:
        yield c


def _num(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def valid_deadman_command(text: str) -> bool:
    """The SPEC §5/§6 input message, deadman pressed: decided without the server's code."""
    try:
        m = json.loads(text)
    except ValueError:
        return False
    if not isinstance(m, dict) or m.get("type") != "input":
        return False
    if set(m) - {"type", "seq", "t", "axes", "buttons", "source"}:
        return False
    axes, buttons = m.get("axes"), m.get("buttons")
    ok = (
        isinstance(m.get("seq"), int)
        and not isinstance(m.get("seq"), bool)
        and 0 <= m["seq"] <= 2**53
        and _num(m.get("t"))
        and math.isfinite(m["t"])
        and isinstance(axes, list)
        and len(axes) == 4
        and all(_num(a) and math.isfinite(a) and -1 <= a <= 1 for a in axes)
        and isinstance(buttons, list)
        and len(buttons) == 17
        and all(_num(b) and math.isfinite(b) and 0 <= b <= 1 for b in buttons)
        and m.get("source", "gamepad") in ("gamepad", "keyboard", "none")
    )
    return ok and buttons[DEADMAN] >= 0.5


def _state(client) -> dict:
    r = client.get("/api/state")
    assert r.status_code == 200
    return r.json()


def _still(client) -> None:
    """The arm is commanded to rest (a few ticks after the last message).  A reset (a
    POST /api/reset takes any body) sends the arms home first: the rest comes after."""
    time.sleep(0.01)
    s = _state(client)
    t_end = time.monotonic() + 20.0
    while s["homing"] and time.monotonic() < t_end:
        time.sleep(0.05)
        s = _state(client)
    cmd = [s[f"dq_cmd_{j}"] for j in ("u1", "u2", "l1", "l2")]
    assert cmd == [0.0, 0.0, 0.0, 0.0], s


# -- strategies ------------------------------------------------------------------------

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20),
    lambda inner: (
        st.lists(inner, max_size=20) | st.dictionaries(st.text(max_size=8), inner, max_size=8)
    ),
    max_leaves=40,
)
wild_number = (
    st.floats(allow_nan=True, allow_infinity=True)
    | st.integers(-(10**20), 10**20)
    | st.sampled_from([1.0000001, -1.0000001, 1e308, -0.0, 2**53 + 1])
    | st.text(max_size=4)
    | st.none()
    | st.booleans()
)


@st.composite
def near_miss_inputs(draw) -> dict:
    """A valid-looking input with the deadman held, then one or more fields broken."""
    msg = {
        "type": "input",
        "seq": draw(st.integers(0, 10**6)),
        "t": draw(st.floats(0, 1e7)),
        "axes": draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)),
        "buttons": [0.0] * 17,
        "source": draw(st.sampled_from(["gamepad", "keyboard"])),
    }
    msg["buttons"][DEADMAN] = 1.0
    for _ in range(draw(st.integers(1, 3))):
        how = draw(st.sampled_from(["axis", "button", "len", "type", "extra", "drop", "seq"]))
        key = {"axis": "axes", "button": "buttons"}.get(how)
        if key is not None:
            values = msg.get(key)
            if isinstance(values, list) and values:
                values[draw(st.integers(0, len(values) - 1))] = draw(wild_number)
        elif how == "len":
            key = draw(st.sampled_from(["axes", "buttons"]))
            n = draw(st.integers(0, 40).filter(lambda k: k not in (4, 17)))
            msg[key] = ([0.5] * 40)[:n]
        elif how == "type":
            msg["type"] = draw(st.text(max_size=8) | st.sampled_from(["Input", "estopp", None]))
        elif how == "extra":
            msg[draw(st.text(min_size=1, max_size=8))] = draw(json_values)
        elif how == "drop":
            msg.pop(draw(st.sampled_from(sorted(msg))), None)
        else:
            msg["seq"] = draw(wild_number)
    return msg


def _encode(draw_value) -> str:
    # Python's json writes NaN/Infinity as bare words; browsers never would, but a
    # hostile client can: the server must refuse them, not read them as floats.
    return json.dumps(draw_value, allow_nan=True)


frames = st.lists(
    st.one_of(
        st.text(max_size=200),  # not JSON at all, mostly
        json_values.map(_encode),
        near_miss_inputs().map(_encode),
        st.binary(max_size=64).map(lambda b: b.decode("latin-1")),
    ),
    min_size=1,
    max_size=30,
)


# -- properties ------------------------------------------------------------------------


@FUZZ
@given(batch=frames)
def test_websocket_garbage_never_moves_the_arm_and_the_server_keeps_answering(client, batch):
    drives = any(valid_deadman_command(f) for f in batch)
    try:
        with client.websocket_connect("/ws") as ws:
            assert json.loads(ws.receive_text())["type"] == "hello"
            for frame in batch:
                ws.send_text(frame)
    except WebSocketDisconnect as exc:  # closed for too many bad messages: fine
        assert exc.code in (1008, 1009), exc.code
    assert client.get("/api/health").status_code == 200
    if not drives:
        _still(client)


API_PATHS = [
    "/api/health", "/api/state", "/api/columns", "/api/presets", "/api/modes", "/api/view",
    "/api/estop", "/api/reset", "/api/recordings", "/api/recordings/status",
    "/api/recordings/{x}", "/api/recordings/{x}.csv", "/api/recordings/{x}.mcap",
    "/api/replay", "/api/replay/{x}", "/api/{x}", "/{x}", "/static/{x}",
]  # fmt: skip
path_fragments = st.text(
    alphabet=st.characters(codec="utf-8", exclude_categories=["Cs"]), max_size=30
) | st.sampled_from(
    ["..", "../../etc/passwd", "%2e%2e%2f", "20260101-000000-abcd", "\x00", "a" * 300]
)


@FUZZ
@given(
    method=st.sampled_from(["GET", "POST", "PUT", "PATCH", "DELETE"]),
    path=st.sampled_from(API_PATHS),
    fragment=path_fragments,
    body=st.one_of(st.none(), json_values, st.binary(max_size=200)),
    content_type=st.sampled_from(
        ["application/json", "text/plain", "application/x-www-form-urlencoded", None]
    ),
)
def test_api_garbage_is_refused_cleanly_and_never_moves_the_arm(
    client, method, path, fragment, body, content_type
):
    guard_of(client.app)._changes.clear()  # the flood limit is tested on its own
    url = path.replace("{x}", quote(fragment, safe="%.~-_"))  # what a client can put on the wire
    headers = {"content-type": content_type} if content_type else {}
    if isinstance(body, bytes):
        content = body
    elif body is None:
        content = None
    else:
        content = _encode(body).encode()
    r = client.request(method, url, content=content, headers=headers)
    assert r.status_code < 500, (method, url, r.status_code, r.text[:300])
    assert client.get("/api/health").status_code == 200
    _still(client)


def test_a_flood_is_limited_told_and_then_cut_off_and_moves_nothing(client, monkeypatch):
    # The rate window is one second of the server's clock: frozen here, so the whole
    # flood falls into one window however slowly a loaded machine processes it.
    monkeypatch.setattr(ws_router, "time", SimpleNamespace(monotonic=lambda: 1e6))
    released = {"type": "input", "seq": 0, "t": 0.0, "axes": [0.0] * 4, "buttons": [0.0] * 17}
    flood = ws_router.FLOOD_CLOSE * ws_router.MAX_RATE + 1
    errors, closed = [], None
    try:
        with client.websocket_connect("/ws") as ws:
            ws.receive_text()
            for i in range(flood):
                ws.send_text(json.dumps({**released, "seq": i}))
            for _ in range(600):  # until the server closes it (10 s of telemetry at most)
                m = json.loads(ws.receive_text())
                if m["type"] == "error":
                    errors.append(m["message"])
    except WebSocketDisconnect as exc:
        closed = exc.code
    assert any("rate limit" in e for e in errors), errors
    assert closed == 1008
    assert client.get("/api/health").status_code == 200
    _still(client)
