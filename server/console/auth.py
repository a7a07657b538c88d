"""Operator-token access (SPEC §10): every HTTP call and websocket needs the token.

With `--token`, a request is let in when it carries either
- the session cookie the login page sets (HttpOnly, SameSite=Strict; its value is
  an HMAC of the token, so the token itself is never stored in the browser), or
- `Authorization: Bearer TOKEN` (scripts, curl).
Both are compared in constant time.  The token is never accepted in a URL, so it
cannot leak into access logs, browser history or download links.

Always, with or without a token: a browser request that changes something, and
every websocket, must come from the console's own origin.  Otherwise any web page
open in the operator's browser could drive the arm on 127.0.0.1 (cross-site
websocket hijacking) or restart the control process.
"""

from __future__ import annotations

import hashlib
import hmac
import html
import json
import logging
import time
from collections import deque
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any
from urllib.parse import parse_qs, urlsplit

from pydantic import SecretStr

log = logging.getLogger(__name__)

COOKIE = "trep_session"
OPEN_PATHS = ("/login", "/logout")  # reachable without the token (the login page)
MAX_FAILURES = 5  # failed logins per client address within FAILURE_WINDOW_S
FAILURE_WINDOW_S = 60.0
UNSAFE = {"POST", "PUT", "PATCH", "DELETE"}
MAX_CHANGES_PER_S = 20  # requests that change something, per client address (a flood)
MAX_CLIENTS_TRACKED = 1024

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]


def session_value(token: str) -> str:
    """The cookie's value: proves the token was given without being the token."""
    return hmac.new(token.encode(), b"trep console session v1", hashlib.sha256).hexdigest()


def _headers(scope: Scope) -> dict[str, str]:
    return {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}


def _cookie(headers: dict[str, str], name: str) -> str | None:
    for part in headers.get("cookie", "").split(";"):
        key, _, value = part.strip().partition("=")
        if key == name:
            return value
    return None


def same_origin(headers: dict[str, str]) -> bool:
    """No Origin (not a browser, or a same-origin GET) or the Host the page was loaded from."""
    origin = headers.get("origin")
    if origin is None:
        return True
    return urlsplit(origin).netloc.lower() == headers.get("host", "").lower()


def _client(scope: Scope) -> str:
    return (scope.get("client") or ("?", 0))[0]


class _Window:
    """Times of events per client address over the last `span` seconds."""

    def __init__(self, span: float) -> None:
        self.span = span
        self._by: dict[str, deque[float]] = {}

    def recent(self, who: str, now: float) -> deque[float]:
        """The address's events still in the window (append to it to add one)."""
        if who not in self._by and len(self._by) >= MAX_CLIENTS_TRACKED:
            self._by.clear()  # bounded memory against many addresses
        events = self._by.setdefault(who, deque())
        while events and now - events[0] > self.span:
            events.popleft()
        return events

    def clear(self) -> None:
        self._by.clear()


class Guard:
    """ASGI middleware in front of the whole app, static files and websockets included."""

    def __init__(self, app: ASGIApp, token: SecretStr | None, secure: bool = False) -> None:
        self.app = app
        self._secure = secure
        self._token = token.get_secret_value().encode() if token else None
        self._session = session_value(token.get_secret_value()).encode() if token else None
        self._failures = _Window(FAILURE_WINDOW_S)  # wrong logins
        self._changes = _Window(1.0)  # requests that change something

    @property
    def enabled(self) -> bool:
        return self._token is not None

    def authorized(self, headers: dict[str, str]) -> bool:
        if self._token is None or self._session is None:
            return True
        auth = headers.get("authorization", "")
        scheme, _, given = auth.partition(" ")
        ok_bearer = hmac.compare_digest(
            given.strip().encode() if scheme.lower() == "bearer" else b"", self._token
        )
        cookie = _cookie(headers, COOKIE) or ""
        ok_cookie = hmac.compare_digest(cookie.encode(), self._session)
        return ok_bearer or ok_cookie

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = _headers(scope)
        path = scope["path"]
        if kind == "http":
            send = _with_security_headers(send)
        query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
        if "token" in query:
            await self._refuse(
                scope,
                send,
                400,
                "the token is not accepted in a URL (it would be logged); "
                "log in on /login or send 'Authorization: Bearer TOKEN'",
            )
            return
        if kind == "websocket" or scope["method"] in UNSAFE:
            if not same_origin(headers):
                log.warning("refused a %s %s from origin %s", kind, path, headers.get("origin"))
                await self._refuse(scope, send, 403, "cross-origin request refused")
                return
        if kind == "http" and scope["method"] in UNSAFE and self._flooding(scope):
            await _respond(
                send,
                429,
                json.dumps(
                    {
                        "detail": f"too many requests: at most {MAX_CHANGES_PER_S} changes per "
                        "second from one client; wait a second and try again"
                    }
                ).encode(),
                [(b"content-type", b"application/json"), (b"retry-after", b"1")],
            )
            return
        if path in OPEN_PATHS and kind == "http":
            await self._login(scope, receive, send, headers)
            return
        if not self.authorized(headers):
            if (
                kind == "http"
                and scope["method"] == "GET"
                and "text/html" in headers.get("accept", "")
            ):
                await _respond(send, 303, b"", [(b"location", b"/login")])
            else:
                await self._refuse(
                    scope,
                    send,
                    401,
                    "operator token required: log in on /login "
                    "or send 'Authorization: Bearer TOKEN'",
                )
            return
        await self.app(scope, receive, send)

    def _flooding(self, scope: Scope) -> bool:
        """More than MAX_CHANGES_PER_S changing requests in a second from one address."""
        now = time.monotonic()
        recent = self._changes.recent(_client(scope), now)
        if len(recent) >= MAX_CHANGES_PER_S:
            return True
        recent.append(now)
        return False

    async def _refuse(self, scope: Scope, send: Send, status: int, message: str) -> None:
        if scope["type"] == "websocket":
            # Closing before accepting makes the server answer the handshake with 403.
            await send({"type": "websocket.close", "code": 1008, "reason": message[:120]})
            return
        body = json.dumps({"detail": message}).encode()
        extra = [(b"www-authenticate", b"Bearer")] if status == 401 else []
        await _respond(send, status, body, [(b"content-type", b"application/json"), *extra])

    # -- the login page ------------------------------------------------------------------

    async def _login(self, scope: Scope, receive: Receive, send: Send, headers: dict[str, str]):
        method, path = scope["method"], scope["path"]
        if path == "/logout":
            if method != "POST":
                await self._refuse(scope, send, 405, "log out with POST /logout")
                return
            await _respond(
                send, 303, b"", [(b"location", b"/login"), _set_cookie("", 0, self._secure)]
            )
            return
        if method == "GET":
            await _page(send, 200, "" if self.enabled else "No token is set: nothing to log in.")
            return
        if method != "POST":
            await self._refuse(scope, send, 405, "use GET or POST on /login")
            return
        if self._token is None:
            await _respond(send, 303, b"", [(b"location", b"/")])
            return
        who = _client(scope)
        now = time.monotonic()
        recent = self._failures.recent(who, now)
        if len(recent) >= MAX_FAILURES:
            wait = int(FAILURE_WINDOW_S - (now - recent[0])) + 1
            await _page(
                send,
                429,
                f"Too many wrong tokens. Try again in {wait} s.",
                [(b"retry-after", str(wait).encode())],
            )
            return
        body = await _read_body(receive, limit=4096)
        given = (parse_qs(body.decode("utf-8", "replace")).get("token") or [""])[0]
        if not hmac.compare_digest(given.encode(), self._token):
            recent.append(now)
            log.warning("wrong operator token from %s (%d in the last minute)", who, len(recent))
            await _page(send, 401, "Wrong token.")
            return
        recent.clear()
        log.info("operator logged in from %s", who)
        cookie = _set_cookie(session_value(self._token.decode()), None, self._secure)
        await _respond(send, 303, b"", [(b"location", b"/"), cookie])


SECURITY_HEADERS = [
    # No other site may frame the console (a click on Take control or Reset through a
    # transparent frame); its own 3D view frame is same-origin when relayed.
    (b"x-frame-options", b"SAMEORIGIN"),
    (b"content-security-policy", b"frame-ancestors 'self'"),
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"same-origin"),  # "no-referrer" makes form posts say Origin: null
]


def _with_security_headers(send: Send) -> Send:
    async def wrapped(message: Message) -> None:
        if message["type"] == "http.response.start":
            own = {k for k, _ in message.get("headers", [])}
            # (a response that sets its own framing policy keeps it: the 3D view's)
            extra = [
                h
                for h in SECURITY_HEADERS
                if h[0] not in own
                and not (h[0] == b"x-frame-options" and b"content-security-policy" in own)
            ]
            message = {**message, "headers": [*message.get("headers", []), *extra]}
        await send(message)

    return wrapped


def _set_cookie(value: str, max_age: int | None, secure: bool = False) -> tuple[bytes, bytes]:
    parts = [f"{COOKIE}={value}", "Path=/", "HttpOnly", "SameSite=Strict"]
    if secure:  # served over TLS: the browser never sends it in clear (SPEC §10)
        parts.append("Secure")
    if max_age is not None:
        parts.append(f"Max-Age={max_age}")
    return (b"set-cookie", "; ".join(parts).encode())


async def _read_body(receive: Receive, limit: int) -> bytes:
    chunks, size = [], 0
    while True:
        msg = await receive()
        chunk = msg.get("body", b"")
        size += len(chunk)
        if size > limit:
            return b""
        chunks.append(chunk)
        if not msg.get("more_body"):
            return b"".join(chunks)


async def _respond(send: Send, status: int, body: bytes, headers: list[tuple[bytes, bytes]]):
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [(b"content-length", str(len(body)).encode()), *headers],
        }
    )
    await send({"type": "http.response.body", "body": body})


LOGIN_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>TREP console: log in</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>
body {{ font: 15px system-ui, sans-serif; background: #15181d; color: #e6e6e6;
       display: grid; place-items: center; height: 100vh; margin: 0; }}
form {{ background: #1f242b; padding: 24px 28px; border-radius: 8px; width: 320px; }}
h1 {{ font-size: 18px; margin: 0 0 16px; }}
input {{ width: 100%; box-sizing: border-box; padding: 8px; margin: 6px 0 14px;
        background: #101317; color: inherit; border: 1px solid #3a414b; border-radius: 4px; }}
button {{ padding: 8px 18px; background: #2f6fd6; color: white; border: 0; border-radius: 4px; }}
#msg {{ color: #ff8a80; min-height: 1.2em; margin: 0 0 10px; }}
</style></head><body>
<form method="post" action="/login">
  <h1>TREP operator console</h1>
  <p id="msg" role="alert">{message}</p>
  <label for="token">Operator token</label>
  <input id="token" name="token" type="password" autocomplete="current-password" autofocus>
  <button type="submit">Log in</button>
</form></body></html>
"""


async def _page(send: Send, status: int, message: str, extra: list | None = None) -> None:
    body = LOGIN_PAGE.format(message=html.escape(message)).encode()
    await _respond(
        send,
        status,
        body,
        [
            (b"content-type", b"text/html; charset=utf-8"),
            (b"cache-control", b"no-store"),
            *(extra or []),
        ],
    )
