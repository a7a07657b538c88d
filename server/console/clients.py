"""A page connected to the console: its socket, its latest telemetry and its flood
window (the Console holds them; the broadcast and the socket's router use them)."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field

from fastapi import WebSocket


@dataclass(eq=False)
class Client:
    ws: WebSocket
    id: int
    latest: str | None = None
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    errors: int = 0
    estop_held: bool = False  # the pad's e-stop button, as last seen (a press is an edge)
    name: str | None = None  # the operator's, as the page told it
    window_start: float = 0.0
    window_count: int = 0
