"""The 3D view through the console's own port, behind its token (SPEC §10).

viser listens on loopback only.  A page that reached the console from another
machine cannot reach that port, so the console serves viser's client page at
/viser/ and relays its websocket at /viser to the loopback server.  viser's client
derives its socket URL from the page URL, so nothing in it needs configuring.
The scene has no controls: the view cannot move anything.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from functools import lru_cache
from pathlib import Path

import viser
import websockets
from fastapi import APIRouter, HTTPException, Request, Response, WebSocket, WebSocketDisconnect

from server.console.routers.deps import ConsoleDep

log = logging.getLogger(__name__)

router = APIRouter(include_in_schema=False)

CLIENT_PAGE = Path(viser.__file__).parent / "client" / "build" / "index.html"


# The operator's view, not a scene editor (SPEC §6): viser's panel (scene tree, URL
# field, dev settings) hidden, and its camera keys off: every key pressed in the view
# goes to the console page instead, which drives the arm with it (or stops it).
OPERATOR_VIEW = b"""<style>
[data-dock-region], [data-floating-window], [data-dock-leaf], [data-dock-header],
[data-dock-group], [data-dock-resize], .mantine-Notifications-root { display: none !important; }
[data-dock-root] > :not([data-dock-region]) { width: 100% !important; max-width: none !important;
  flex: 1 1 auto !important; }
</style>
<script>
(() => {
  for (const kind of ["keydown", "keyup"]) {
    window.addEventListener(kind, (e) => {
      e.stopImmediatePropagation();
      e.preventDefault();
      parent.postMessage({ trep: "key", kind, code: e.code, key: e.key }, "*");
    }, true);
  }
})();
</script>
"""


@lru_cache(maxsize=1)
def _operator_page() -> bytes:
    html = CLIENT_PAGE.read_bytes()
    return html.replace(b"</head>", OPERATOR_VIEW + b"</head>", 1)


@router.get("/viser/")
def view_page(request: Request, console: ConsoleDep) -> Response:
    if console.scene is None or not CLIENT_PAGE.is_file():
        raise HTTPException(503, "the 3D view is not running on this console")
    # Framed by the console page on this port under either loopback name (the other
    # name keeps the view's WebGL in its own renderer process), by nothing else.
    port = request.url.port or (443 if request.url.scheme == "https" else 80)
    own = " ".join(
        f"{sch}://{h}:{port}" for sch in ("http", "https") for h in ("127.0.0.1", "localhost")
    )
    return Response(
        _operator_page(),
        media_type="text/html",
        headers={
            "cache-control": "no-cache",
            "content-security-policy": f"frame-ancestors 'self' {own}",
        },
    )


@router.websocket("/viser")
async def view_socket(ws: WebSocket) -> None:
    console = ws.app.state.console
    if console.scene is None:
        await ws.close(code=1011, reason="the 3D view is not running")
        return
    offered = list(ws.scope.get("subprotocols") or [])
    url = f"ws://{console.settings.viser_host}:{console.settings.viser_port}/"
    try:
        upstream = await websockets.connect(
            url, subprotocols=offered or None, max_size=None, open_timeout=5
        )
    except (OSError, websockets.WebSocketException, TimeoutError) as exc:
        log.warning("3D view relay: cannot reach viser at %s: %s", url, exc)
        await ws.close(code=1011, reason="the 3D view is not reachable")
        return
    await ws.accept(subprotocol=upstream.subprotocol)

    async def down() -> None:  # viser -> page
        async for message in upstream:
            if isinstance(message, bytes):
                await ws.send_bytes(message)
            else:
                await ws.send_text(message)

    async def up() -> None:  # page -> viser (camera and handshake messages)
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return
            data = msg.get("bytes")
            await upstream.send(data if data is not None else msg.get("text") or "")

    tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(
                asyncio.CancelledError,
                WebSocketDisconnect,
                websockets.WebSocketException,
                RuntimeError,
            ):
                await t
        await upstream.close()
        with contextlib.suppress(RuntimeError, WebSocketDisconnect):
            await ws.close()  # the page may be gone already
