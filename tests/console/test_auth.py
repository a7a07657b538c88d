"""Operator token and same-origin rules (SPEC §10) on the real app and control process."""

from __future__ import annotations

import hmac
import json
import re
import time
from types import SimpleNamespace

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from server.console import auth
from server.console.settings import Settings
from tests.serve_util import console_app, guard_of

TOKEN = "correct-horse-battery-staple"
BEARER = {"authorization": f"Bearer {TOKEN}"}


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    return console_app(tmp_path_factory.mktemp("recordings"), token=TOKEN)


@pytest.fixture(scope="module")
def server(app):
    with TestClient(app) as c:
        yield c


@pytest.fixture
def fresh(app, server):
    """A client without cookies (sharing the running app), and clean failure and change
    counts (every TestClient is the same client to the guard: 'testclient')."""
    guard_of(app)._failures.clear()
    guard_of(app)._changes.clear()
    return TestClient(app)


def _every_route(app) -> list[tuple[str, str]]:
    """(method, concrete path) for every HTTP route: the whole API and the pages."""
    out = [("GET", p) for p in ("/", "/docs", "/openapi.json", "/static/js/main.js", "/viser/")]
    for path, ops in app.openapi()["paths"].items():
        concrete = re.sub(r"\{[^}]+\}", "20260101-000000-abcd", path)
        out += [(m.upper(), concrete) for m in ops if m != "head"]
    return out


def test_every_http_route_needs_the_token(app, fresh):
    routes = _every_route(app)
    assert len(routes) > 20  # the whole API, the page, the docs and the static files
    for method, path in routes:
        r = fresh.request(method, path, follow_redirects=False)
        assert r.status_code == 401, (method, path, r.status_code)
        assert "log in on /login" in r.json()["detail"]
        assert r.headers["www-authenticate"] == "Bearer"


def test_wrong_tokens_are_refused_and_the_right_one_lets_in(fresh):
    for bad in ("", "x", TOKEN[:-1], TOKEN + "x", TOKEN.upper(), "Basic " + TOKEN):
        r = fresh.get("/api/health", headers={"authorization": f"Bearer {bad}"})
        assert r.status_code == 401, bad
    assert fresh.get("/api/health", headers=BEARER).status_code == 200


def test_tokens_are_compared_in_constant_time(fresh, monkeypatch):
    calls = []
    real = hmac.compare_digest

    def spy(a, b):
        calls.append((len(a), len(b)))
        return real(a, b)

    monkeypatch.setattr(auth.hmac, "compare_digest", spy)
    fresh.get("/api/health", headers={"authorization": "Bearer short"})
    fresh.get("/api/health", headers=BEARER)
    fresh.post("/login", data={"token": "nope"})
    # Every check, right or wrong, long or short, went through compare_digest.
    assert len(calls) >= 5 and (5, len(TOKEN)) in calls


def test_a_browser_is_sent_to_the_login_page_and_kept_in_by_a_cookie(fresh):
    r = fresh.get("/", headers={"accept": "text/html"}, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/login"
    page = fresh.get("/login")
    assert page.status_code == 200 and 'name="token"' in page.text and TOKEN not in page.text
    r = fresh.post("/login", data={"token": TOKEN}, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/"
    cookie = r.headers["set-cookie"]
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie and TOKEN not in cookie
    assert fresh.get("/").status_code == 200  # the cookie jar carries it from now on
    assert fresh.get("/api/health").status_code == 200
    with fresh.websocket_connect("/ws") as ws:
        hello = json.loads(ws.receive_text())
        assert hello["auth"] is True and hello["viser_path"] == "/viser/"
    r = fresh.post("/logout", follow_redirects=False)
    assert r.status_code == 303
    fresh.cookies.clear()
    assert fresh.get("/api/health").status_code == 401


def test_a_forged_cookie_is_refused(fresh):
    fresh.cookies.set(auth.COOKIE, auth.session_value("some-other-token-entirely"))
    assert fresh.get("/api/health").status_code == 401
    fresh.cookies.set(auth.COOKIE, TOKEN)  # the token itself is not the session value
    assert fresh.get("/api/health").status_code == 401


def test_the_websocket_needs_the_token(fresh):
    with pytest.raises(WebSocketDisconnect) as err, fresh.websocket_connect("/ws"):
        pass
    assert err.value.code == 1008
    with fresh.websocket_connect("/ws", headers=BEARER) as ws:
        assert json.loads(ws.receive_text())["type"] == "hello"


def test_the_token_is_never_taken_from_a_url(fresh):
    r = fresh.get(f"/api/health?token={TOKEN}")
    assert r.status_code == 400 and "not accepted in a URL" in r.json()["detail"]
    r = fresh.get(f"/api/health?token={TOKEN}", headers=BEARER)
    assert r.status_code == 400  # refused even when otherwise authorised: it would be logged


def test_repeated_wrong_logins_are_slowed_down(fresh):
    for _ in range(auth.MAX_FAILURES):
        assert fresh.post("/login", data={"token": "guess"}).status_code == 401
    r = fresh.post("/login", data={"token": TOKEN})  # even the right one, for a while
    assert r.status_code == 429 and int(r.headers["retry-after"]) > 0
    assert "Too many wrong tokens" in r.text


def test_a_download_needs_no_token_in_its_url(app, server):
    guard_of(app)._failures.clear()
    guard_of(app)._changes.clear()  # (the tests before it posted as the same client)
    assert server.post("/login", data={"token": TOKEN}).status_code == 200  # after redirect
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        recs = server.get("/api/recordings").json()
        if recs and recs[0]["ticks"] > 0:
            break
        time.sleep(0.2)
    rid = recs[0]["id"]
    r = server.get(f"/api/recordings/{rid}.csv")
    assert r.status_code == 200 and r.text.startswith("t,x_b,dx_b")
    assert TOKEN not in str(r.url)


# -- same origin, with or without a token ----------------------------------------------


@pytest.fixture(scope="module")
def open_client(tmp_path_factory):
    with TestClient(console_app(tmp_path_factory.mktemp("recordings-open"))) as c:
        yield c


def test_another_site_cannot_drive_or_change_a_loopback_console(open_client):
    evil = {"origin": "http://evil.example"}
    with (
        pytest.raises(WebSocketDisconnect) as err,
        open_client.websocket_connect("/ws", headers=evil),
    ):
        pass
    assert err.value.code == 1008
    for method, path in (
        ("POST", "/api/control/restart"),
        ("POST", "/api/reset"),
        ("PUT", "/api/modes"),
    ):
        r = open_client.request(method, path, headers=evil)
        assert r.status_code == 403 and "cross-origin" in r.json()["detail"], path
    assert open_client.get("/api/health", headers=evil).status_code == 200  # reading is fine
    own = {"origin": "http://testserver"}
    with open_client.websocket_connect("/ws", headers=own) as ws:
        hello = json.loads(ws.receive_text())
        assert hello["auth"] is False and hello["viser_path"] == "/viser/"  # (always relayed)
    assert open_client.post("/api/reset", headers=own).status_code == 200


def test_a_short_token_is_refused_at_start():
    with pytest.raises(ValueError, match="shorter than 12 characters"):
        Settings(token="abc")


def test_no_other_site_may_frame_the_console(open_client, fresh):
    for client, path in ((open_client, "/"), (fresh, "/login"), (fresh, "/api/health")):
        h = client.get(path).headers
        assert h["x-frame-options"] == "SAMEORIGIN", path
        assert "frame-ancestors 'self'" in h["content-security-policy"]
        assert h["x-content-type-options"] == "nosniff"


def test_a_flood_of_changes_gets_429_and_the_console_carries_on(open_client, monkeypatch):
    # The guard's clock, frozen: the 60 requests fall into one second however slowly
    # a loaded machine serves them; then a second passes.
    clock = [1e6]
    monkeypatch.setattr(auth, "time", SimpleNamespace(monotonic=lambda: clock[0]))
    guard_of(open_client.app)._changes.clear()
    codes = [open_client.post("/api/estop").status_code for _ in range(60)]
    assert codes[:20] == [200] * 20 and set(codes[20:]) == {429}
    r = open_client.post("/api/reset")
    assert r.status_code == 429 and r.headers["retry-after"] == "1"
    assert "at most 20 changes per second" in r.json()["detail"]
    assert open_client.get("/api/health").status_code == 200  # reading is not limited
    clock[0] += 1.1
    assert open_client.post("/api/reset").status_code == 200
