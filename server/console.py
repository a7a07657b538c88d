"""The console's shared state: settings, the control process, the current modes,
the connected pages and which of them drives.  Routers get it by dependency."""

from __future__ import annotations

import asyncio
import itertools
import json
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

from fastapi import WebSocket

from server.config import apply_overrides
from server.control.loop import LoopParams
from server.control.modes import PRESETS, preset
from server.control.pipeline import ControlConfig
from server.plant.sim import SimConfig
from server.settings import Settings
from server.supervisor import ControlSupervisor

log = logging.getLogger(__name__)


@dataclass(eq=False)
class Client:
    ws: WebSocket
    id: int
    latest: str | None = None
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    errors: int = 0
    window_start: float = 0.0
    window_count: int = 0


def _finite(obj: Any) -> Any:
    """JSON has no NaN/∞: send null instead."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    return obj


class Console:
    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.preset: str | None = settings.preset
        self.config = ControlConfig(**preset(settings.preset))
        params = LoopParams(
            plant=settings.plant, sim=SimConfig(), staleness_ms=settings.staleness_ms
        )
        self.control = ControlSupervisor(params, self.config)
        self.clients: dict[int, Client] = {}
        self.driver: int | None = None
        self._ids = itertools.count(1)
        self.started = time.time()
        self.scene = None

    # -- modes ------------------------------------------------------------------------

    def modes(self) -> dict[str, Any]:
        return {
            "preset": self.preset,
            "config": self.config.model_dump(mode="json"),
            "presets": list(PRESETS),
        }

    def set_modes(self, preset_name: str | None, overrides: dict[str, Any]) -> dict[str, Any]:
        """A preset (its two arm modes; every other setting kept), then dotted
        overrides on top; validated as a whole.  Any override makes the modes custom."""
        base = self.config
        if preset_name:
            arms = {k: v.model_dump() for k, v in preset(preset_name).items()}
            base = apply_overrides(
                base, [f"{a}.{k}={json.dumps(v)}" for a, m in arms.items() for k, v in m.items()]
            )
        cfg = apply_overrides(base, [f"{k}={json.dumps(v)}" for k, v in overrides.items()])
        self.config = cfg
        self.preset = None if overrides else (preset_name or self.preset)
        self.control.set_config(cfg)
        return self.modes()

    # -- pages ------------------------------------------------------------------------

    def join(self, ws: WebSocket) -> Client:
        c = Client(ws, next(self._ids))
        self.clients[c.id] = c
        return c

    def leave(self, c: Client) -> None:
        self.clients.pop(c.id, None)
        if self.driver == c.id:
            self.driver = None
            self.control.release_input()
            log.info("driving page %d left: input released", c.id)

    def may_drive(self, c: Client) -> bool:
        """One page drives at a time: the first to send live input, until it leaves."""
        if self.driver is None or self.driver not in self.clients:
            self.driver = c.id
        return self.driver == c.id

    def telemetry(self) -> dict[str, Any] | None:
        snap = self.control.snapshot()
        if snap is None:
            return None
        snap = _finite(snap)
        snap["status"]["process_alive"] = self.control.process_alive()
        snap["type"] = "telemetry"
        snap["driver"] = self.driver
        snap["clients"] = len(self.clients)
        snap["t_server"] = time.time()
        return snap

    async def broadcast(self) -> None:
        """Latest telemetry to every page at telemetry_hz; a slow page skips values."""
        period = 1.0 / self.settings.telemetry_hz
        next_t = time.monotonic()
        while True:
            next_t += period
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            if not self.clients:
                continue
            msg = self.telemetry()
            if msg is None:
                msg = {
                    "type": "telemetry",
                    "state": None,
                    "status": {"running": False, "process_alive": self.control.process_alive()},
                }
            for c in list(self.clients.values()):
                msg["you"] = c.id
                c.latest = json.dumps(msg)
                c.wake.set()
