"""The operator websocket: pad input in; telemetry out at telemetry_hz (SPEC §5, §6)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import time

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from server.console.messages import ClientMsg, CommandMsg, InputMsg
from server.console.state import Client, Console
from server.signals import STATE_COLUMNS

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
    console: Console = ws.app.state.console
    await ws.accept()
    c = console.join(ws)
    await ws.send_text(
        json.dumps(
            {
                "type": "hello",
                "you": c.id,
                "columns": list(STATE_COLUMNS),
                "viser_port": console.settings.viser_port,
                # With a token the page may be remote: it gets the view relayed.
                "viser_path": "/viser/" if console.settings.token else None,
                "auth": console.settings.token is not None,
                "plant": console.settings.plant,
                "modes": console.modes(),
                "staleness_ms": console.settings.staleness_ms,
            }
        )
    )
    sender = asyncio.create_task(_sender(c))
    try:
        while True:
            text = await ws.receive_text()
            if len(text) > console.settings.max_message_bytes:
                await ws.close(code=1009, reason="message too large")
                return
            now = time.monotonic()
            if now - c.window_start >= 1.0:
                c.window_start, c.window_count = now, 0
            c.window_count += 1
            if c.window_count > MAX_RATE:
                # Flood: dropped (the last in-rate input still holds, and goes stale).
                if c.window_count > FLOOD_CLOSE * MAX_RATE:
                    await ws.close(code=1008, reason="message flood")
                    return
                if c.window_count == MAX_RATE + 1:
                    await _error(
                        ws,
                        f"rate limit: at most {MAX_RATE} messages per second; the extra "
                        "ones are dropped",
                    )
                continue
            try:
                msg = ClientMsg.model_validate({"msg": json.loads(text)}).msg
            except (ValueError, ValidationError) as exc:
                c.errors += 1
                await _error(ws, _short(exc))
                if c.errors >= MAX_ERRORS:
                    await ws.close(code=1008, reason="too many invalid messages")
                    return
                continue
            if isinstance(msg, InputMsg):
                deadman = msg.buttons[console.config.input.deadman_button] >= 0.5
                verdict = console.offer_input(c, msg.source != "none", deadman)
                if verdict == "drive":
                    console.control.send_input(
                        msg.seq, msg.t, msg.axes, msg.buttons, msg.source != "none"
                    )
                    console.record_input(c, msg.seq, msg.t, msg.axes, msg.buttons, msg.source)
                elif verdict == "neutral":  # a new holder with the deadman held: not yet
                    console.control.send_input(msg.seq, msg.t, [0.0] * 4, [0.0] * 17, True)
            elif isinstance(msg, CommandMsg):
                if msg.type == "estop":  # any page may stop the arms
                    console.estop(f"page {c.id}")
                elif msg.type == "take":
                    await console.take_control(c)
                else:
                    console.reset(f"page {c.id}")
    except WebSocketDisconnect:
        pass
    finally:
        sender.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await sender
        console.leave(c)


async def _error(ws: WebSocket, message: str) -> None:
    await ws.send_text(json.dumps({"type": "error", "message": message}))


def _short(exc: Exception) -> str:
    if isinstance(exc, ValidationError):
        return "; ".join(
            f"{'.'.join(str(p) for p in e['loc'][1:])}: {e['msg']}" for e in exc.errors()[:5]
        )
    return f"not JSON: {exc}"
