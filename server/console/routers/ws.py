"""The operator websocket: pad input in; telemetry out at telemetry_hz (SPEC §5, §6)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import time

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from server.console.clients import Client
from server.console.messages import ClientMsg, CommandMsg, ErrorMsg, InputMsg, PingMsg, PongMsg
from server.console.state import Console
from server.errors import problems

router = APIRouter()

MAX_ERRORS = 20  # bad messages before the socket is closed
MAX_RATE = 250  # messages per second a page may send (a 240 Hz display, with margin)
FLOOD_CLOSE = 4  # a page sending this many times MAX_RATE in a second is cut off


async def _sender(c: Client) -> None:
    while True:
        await c.wake.wait()
        c.wake.clear()
        if c.latest is not None:
            await c.ws.send_text(c.latest)


@router.websocket("/ws")
async def operator_socket(ws: WebSocket) -> None:
    """Transport only: frames in, checked and parsed; what they do is the console's."""
    console: Console = ws.app.state.console
    await ws.accept()
    c = console.join(ws)
    await ws.send_text(console.hello(c).model_dump_json())
    sender = asyncio.create_task(_sender(c))
    try:
        while True:
            msg = await _receive(ws, c, console.settings.max_message_bytes)
            if msg is _CLOSED:
                return
            if isinstance(msg, InputMsg):
                console.page_input(c, msg)
            elif isinstance(msg, PingMsg):
                await ws.send_text(PongMsg(t=msg.t).model_dump_json())
            elif msg is not None:
                await console.page_command(c, msg)
    except WebSocketDisconnect:
        pass
    finally:
        sender.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await sender
        console.leave(c)


_CLOSED = object()  # _receive closed the socket


async def _receive(ws: WebSocket, c: Client, max_bytes: int) -> InputMsg | CommandMsg | object:
    """The next valid message; None for one that was dropped or refused (the page is
    told why); _CLOSED when the page went too far and its socket was closed."""
    text = await ws.receive_text()
    if len(text) > max_bytes:
        await ws.close(code=1009, reason="message too large")
        return _CLOSED
    now = time.monotonic()
    if now - c.window_start >= 1.0:
        c.window_start, c.window_count = now, 0
    c.window_count += 1
    if c.window_count > MAX_RATE:
        # Flood: dropped (the last in-rate input still holds, and goes stale).
        if c.window_count > FLOOD_CLOSE * MAX_RATE:
            await ws.close(code=1008, reason="message flood")
            return _CLOSED
        if c.window_count == MAX_RATE + 1:
            await _error(
                ws,
                f"rate limit: at most {MAX_RATE} messages per second; the extra ones are dropped",
            )
        return None
    try:
        return ClientMsg.model_validate({"msg": json.loads(text)}).msg
    except (ValueError, ValidationError) as exc:
        c.errors += 1
        await _error(ws, _short(exc))
        if c.errors >= MAX_ERRORS:
            await ws.close(code=1008, reason="too many invalid messages")
            return _CLOSED
        return None


async def _error(ws: WebSocket, message: str) -> None:
    await ws.send_text(ErrorMsg(message=message).model_dump_json())


def _short(exc: Exception) -> str:
    if isinstance(exc, ValidationError):
        return problems(exc, drop=1, most=5, whole="message")  # drop: ClientMsg's 'msg'
    return f"not JSON: {exc}"
